"""The ``diacube frontend`` output: relative rotations as ROS 2 MCAP, written and read back.

Topic ``/frontend/relative_rotation``, type ``diacube_msgs/msg/RelativeRotation``
(docs/log_format.md, docs/frontend.md): one message per test image, ``header.stamp`` =
test image time and ``t_ref`` = reference image time (both ``t0_ns + rint(t_s 1e9)`` with the
input log's ``t0_ns``), ``header.frame_id`` 'camera', ``theta_meas_c`` rad,
``cov_c_rad2`` row-major, ``confidence``, ``accepted``, ``reason`` ('' when accepted) and the
components (:data:`diacube.frontend.pipeline.COMPONENTS`) as parallel name/value arrays.
Metadata record ``diacube.frontend``: the FrontendConfig (JSON values), counts of accepted
and rejected measurements per reason, and the input log's ``t0_ns``.
"""

import json
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from diacube.logs import ros2_schemas
from diacube.logs.mcap_writer import Ros2McapWriter, header, stamp
from diacube.relative_rotations import RelativeRotations
from diacube.units import NS_PER_S, seconds_from_ns, stamps_ns

TOPIC = "/frontend/relative_rotation"
FRAME_CAMERA = "camera"


def write_rotations_mcap(
    path: Path, rotations: RelativeRotations, config: Mapping[str, object], t0_ns: int = 0
) -> None:
    """Write the rotations (module docstring), atomically."""
    t_test = stamps_ns(rotations.t_test_s, t0_ns).tolist()
    t_ref = stamps_ns(rotations.t_ref_s, t0_ns).tolist()
    names = list(rotations.components)
    counts = Counter(r or "accepted" for r in rotations.reason)
    with Ros2McapWriter(path) as w:
        for i in range(len(rotations)):
            msg = {
                "header": header(t_test[i], FRAME_CAMERA),
                "t_ref": stamp(t_ref[i]),
                "theta_meas_c": rotations.theta_meas_c[i].tolist(),
                "cov_c_rad2": rotations.cov_c_rad2[i].ravel().tolist(),
                "confidence": float(rotations.confidence[i]),
                "accepted": bool(rotations.accepted[i]),
                "reason": rotations.reason[i],
                "component_names": names,
                "component_values": [float(rotations.components[k][i]) for k in names],
            }
            w.write(TOPIC, ros2_schemas.RELATIVE_ROTATION, msg, t_test[i])
        w.metadata(
            "diacube.frontend",
            {
                "config": json.dumps(dict(config)),
                "counts": json.dumps(dict(counts)),
                "t0_ns": json.dumps(int(t0_ns)),
            },
        )


def read_rotations_mcap(path: Path) -> RelativeRotations:
    """Read a file written by :func:`write_rotations_mcap` (t0_ns = 0 assumed for times
    relative to the log start; add the metadata t0_ns otherwise)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rows = []
    t0 = 0
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for rec in reader.iter_metadata():
            if rec.name == "diacube.frontend":
                t0 = int(json.loads(rec.metadata["t0_ns"]))
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, m in reader.iter_decoded_messages(topics=[TOPIC]):
            rows.append(m)

    def sec(t) -> float:
        return float(seconds_from_ns(t.sec * NS_PER_S + t.nanosec, t0))

    names = list(rows[0].component_names) if rows else []
    return RelativeRotations(
        t_ref_s=np.array([sec(m.t_ref) for m in rows]),
        t_test_s=np.array([sec(m.header.stamp) for m in rows]),
        theta_meas_c=np.array([list(m.theta_meas_c) for m in rows]).reshape(-1, 3),
        cov_c_rad2=np.array([list(m.cov_c_rad2) for m in rows]).reshape(-1, 3, 3),
        confidence=np.array([m.confidence for m in rows]),
        accepted=np.array([m.accepted for m in rows], dtype=bool),
        reason=tuple(m.reason for m in rows),
        components={
            k: np.array([m.component_values[j] for m in rows]) for j, k in enumerate(names)
        },
    )
