"""Estimator output as ROS 2 MCAP (viewable in Foxglove), and its reader.

Topics (docs/log_format.md, "Estimates"); stamps ``t0_ns + rint(t_s * 1e9)`` with the input
log's ``t0_ns``, so they line up with the input log:

- at every primary sample: ``/estimate/attitude`` (geometry_msgs/msg/QuaternionStamped,
  R_nb, frame 'ned'), ``/estimate/angular_velocity`` (Vector3Stamped, corrected primary
  rates, rad/s, frame 'body'), ``/estimate/angular_velocity_fused`` (Vector3Stamped);
- at every keyframe, in data-sheet units for plotting: ``/estimate/scale_factor_ppm``,
  ``/estimate/scale_factor_sigma_ppm``, ``/estimate/drift_dph``, ``/estimate/drift_sigma_dph``
  (Vector3Stamped, per axis, sigma = sqrt of the covariance diagonal) and
  ``/estimate/scalar_errors`` (diacube_msgs/msg/ScalarErrors: secondary s_h and b_h, focal
  error f_e, each with its sigma);
- at every keyframe, lossless: ``/estimate/keyframes`` (diacube_msgs/msg/KeyframeState:
  attitude, full covariances, SI);
- at every keyframe, when the estimator estimates the misalignment or a time offset:
  ``/estimate/calibration`` (diacube_msgs/msg/Calibration: misalignment m and its 6x6
  covariance, camera and secondary time offsets with variances, SI, NaN where not estimated)
  and ``/estimate/time_offset_ms`` (diacube_msgs/msg/TimeOffsets, ms with 1-sigma);
- causal (filtered) estimates when the estimator provides them: the same keyframe topics
  under ``/estimate/causal/`` (``/estimate/causal/scale_factor_ppm``, ...).

Metadata records: ``diacube.log`` (t0_ns), ``diacube.sensors`` (of the input log) and
``diacube.estimation`` (estimator, runtime_s, camera counts, unobservable terms, warnings;
JSON values).
"""

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from diacube.errors import LogFormatError
from diacube.frames import matrix_from_quat_wxyz, quat_wxyz_from_matrix
from diacube.logs import cdr_fast, ros2_schemas
from diacube.logs.mcap_scan import scan
from diacube.logs.mcap_writer import Ros2McapWriter
from diacube.logs.spill import evict, evict_fields
from diacube.logs.writer import FORMAT_VERSION, FRAME_BODY, FRAME_NED
from diacube.results import CameraStats, EstimationResult, KeyframeStates
from diacube.streams import Log
from diacube.units import DPH, PPM, seconds_from_ns, stamps_ns

ATTITUDE = "/estimate/attitude"
ANGULAR_VELOCITY = "/estimate/angular_velocity"
ANGULAR_VELOCITY_FUSED = "/estimate/angular_velocity_fused"
KEYFRAME_PREFIX = "/estimate/"
CAUSAL_PREFIX = "/estimate/causal/"
WRITE_CHUNK = 20000
"""Full-rate samples encoded per block (100 s at 200 Hz): the writer's temporaries stay
bounded whatever the log's length; the topics are interleaved block by block."""
KEYFRAME_CHUNK = 4096
"""Keyframes encoded per block of each keyframe topic (the topics are not interleaved): the
43-double states with their encoding and records, a few MiB."""

_FULL_RATE = ("t_gyro_s", "omega_corrected_b_radps", "omega_fused_b_radps", "R_nb_gyro")
"""Full-rate arrays of the result, whose pages are dropped once written (a long log's are
kept in unlinked files, :mod:`diacube.logs.spill`)."""


def _sigma_diag(P: np.ndarray) -> np.ndarray:
    return np.sqrt(np.clip(np.diagonal(P, axis1=1, axis2=2), 0.0, None))


def _keyframe_rows(kf: KeyframeStates, a: int, b: int) -> KeyframeStates:
    """Keyframes ``a..b-1`` of ``kf`` (views)."""
    rows = {f.name: getattr(kf, f.name) for f in dataclasses.fields(kf)}
    return KeyframeStates(**{k: None if v is None else v[a:b] for k, v in rows.items()})


def _scalar_values(kf: KeyframeStates) -> np.ndarray:
    sd = np.sqrt(np.clip(np.column_stack([kf.var_s_h, kf.var_b_h, kf.var_f_e]), 0.0, None))
    return np.column_stack(
        [
            kf.s_h / PPM,
            sd[:, 0] / PPM,
            kf.b_h_radps / DPH,
            sd[:, 1] / DPH,
            kf.f_e / PPM,
            sd[:, 2] / PPM,
        ]
    )


def _time_offset_values(kf: KeyframeStates) -> np.ndarray:
    calibration = _calibration_values(kf)
    ms = np.column_stack(
        [
            calibration[:, 42],
            np.sqrt(calibration[:, 43]),
            calibration[:, 44],
            np.sqrt(calibration[:, 45]),
        ]
    )
    return ms * 1e3


def _write_keyframes(w: Ros2McapWriter, prefix: str, kf: KeyframeStates, t0_ns: int) -> None:
    """Each keyframe topic in turn, :data:`KEYFRAME_CHUNK` keyframes at a time (the messages
    and their order are those of one write per topic: the same file, with temporaries
    bounded whatever the log's length, docs/design.md §9)."""
    v3 = ros2_schemas.VECTOR3_STAMPED
    topics = [
        ("scale_factor_ppm", v3, lambda k: k.s / PPM),
        ("scale_factor_sigma_ppm", v3, lambda k: _sigma_diag(k.P_s) / PPM),
        ("drift_dph", v3, lambda k: k.b_g_radps / DPH),
        ("drift_sigma_dph", v3, lambda k: _sigma_diag(k.P_bg) / DPH),
        ("scalar_errors", ros2_schemas.SCALAR_ERRORS, _scalar_values),
        ("keyframes", ros2_schemas.KEYFRAME_STATE, _state_values),
    ]
    if kf.m_rad is not None or kf.tau_c_s is not None or kf.tau_h_s is not None:
        topics += [
            ("calibration", ros2_schemas.CALIBRATION, _calibration_values),
            ("time_offset_ms", ros2_schemas.TIME_OFFSETS, _time_offset_values),
        ]
    for topic, schema, values in topics:
        for a in range(0, len(kf.t_s), KEYFRAME_CHUNK):
            rows = _keyframe_rows(kf, a, a + KEYFRAME_CHUNK)
            t = stamps_ns(rows.t_s, t0_ns)
            w.write_stamped(f"{prefix}{topic}", schema, t, FRAME_BODY, values(rows))
            evict_fields(kf)  # whole arrays: a read maps the cached pages beyond the block


def _calibration_values(kf: KeyframeStates) -> np.ndarray | None:
    """(K, 46) Calibration fields in definition order (NaN where not estimated), or None
    when none of them is estimated."""
    if kf.m_rad is None and kf.tau_c_s is None and kf.tau_h_s is None:
        return None
    k = len(kf.t_s)

    def col(value, shape):
        return np.full((k, *shape), np.nan) if value is None else value

    return np.column_stack(
        [
            col(kf.m_rad, (6,)),
            col(kf.P_m, (6, 6)).reshape(k, 36),
            col(kf.tau_c_s, ()),
            col(kf.var_tau_c, ()),
            col(kf.tau_h_s, ()),
            col(kf.var_tau_h, ()),
        ]
    )


def _state_values(kf: KeyframeStates) -> np.ndarray:
    """(K, 43) KeyframeState fields in definition order."""
    k = len(kf.t_s)
    return np.column_stack(
        [
            quat_wxyz_from_matrix(kf.R_nb),
            kf.P_att_rad2.reshape(k, 9),
            kf.s,
            kf.P_s.reshape(k, 9),
            kf.b_g_radps,
            kf.P_bg.reshape(k, 9),
            kf.s_h,
            kf.var_s_h,
            kf.b_h_radps,
            kf.var_b_h,
            kf.f_e,
            kf.var_f_e,
        ]
    )


def write_estimates(path: str | os.PathLike, result: EstimationResult, log: Log) -> None:
    """Write ``result`` (of an estimator run on ``log``) to ``path``, atomically.

    Args:
        path: output .mcap.
        result: the estimator result.
        log: the input log (for t0_ns and the sensor record).

    The full-rate topics are encoded :data:`WRITE_CHUNK` samples at a time.
    """
    t0 = log.t0_ns
    with Ros2McapWriter(path) as w:
        w.metadata("diacube.log", {"format_version": str(FORMAT_VERSION), "t0_ns": str(t0)})
        w.metadata("diacube.sensors", log.sensors.to_metadata())
        cam = result.camera
        w.metadata(
            "diacube.estimation",
            {
                "estimator": json.dumps(result.estimator),
                "runtime_s": json.dumps(float(result.runtime_s)),
                "camera": json.dumps(
                    {
                        "measurements": cam.measurements,
                        "accepted": cam.accepted,
                        "rejected": cam.rejected,
                        "rejected_by_reason": cam.rejected_by_reason,
                    }
                ),
                "unobservable": json.dumps(list(result.unobservable)),
                "warnings": json.dumps(list(result.warnings)),
                "source": json.dumps(log.source),
            },
        )
        v3 = ros2_schemas.VECTOR3_STAMPED
        for a in range(0, len(result.t_gyro_s), WRITE_CHUNK):
            b = a + WRITE_CHUNK
            t = stamps_ns(result.t_gyro_s[a:b], t0)
            q = quat_wxyz_from_matrix(result.R_nb_gyro[a:b])
            w.write_stamped(
                ATTITUDE, ros2_schemas.QUATERNION_STAMPED, t, FRAME_NED, q[:, [1, 2, 3, 0]]
            )
            w.write_stamped(
                ANGULAR_VELOCITY, v3, t, FRAME_BODY, result.omega_corrected_b_radps[a:b]
            )
            w.write_stamped(
                ANGULAR_VELOCITY_FUSED, v3, t, FRAME_BODY, result.omega_fused_b_radps[a:b]
            )
            for array in _FULL_RATE:
                evict(getattr(result, array))  # whole: a read maps pages beyond the block
        _write_keyframes(w, KEYFRAME_PREFIX, result.keyframes, t0)
        if result.causal is not None:
            _write_keyframes(w, CAUSAL_PREFIX, result.causal, t0)


def _read_keyframes(sc, topic: str, t0: int, where: str) -> KeyframeStates | None:
    data = sc.topics.get(topic)
    if data is None:
        return None
    decoded = cdr_fast.decode_blocks(data.blocks(), cdr_fast.N_DOUBLES[ros2_schemas.KEYFRAME_STATE])
    if decoded is None or not len(decoded[0]):
        raise LogFormatError("missing or undecodable keyframe states", where, topic)
    t_ns, v = decoded
    k = len(t_ns)
    extra = _read_calibration(sc, topic.removesuffix("keyframes") + "calibration", t_ns, where)
    return KeyframeStates(
        t_s=seconds_from_ns(t_ns, t0),
        R_nb=matrix_from_quat_wxyz(v[:, 0:4]),
        P_att_rad2=v[:, 4:13].reshape(k, 3, 3),
        s=v[:, 13:16],
        P_s=v[:, 16:25].reshape(k, 3, 3),
        b_g_radps=v[:, 25:28],
        P_bg=v[:, 28:37].reshape(k, 3, 3),
        s_h=v[:, 37],
        var_s_h=v[:, 38],
        b_h_radps=v[:, 39],
        var_b_h=v[:, 40],
        f_e=v[:, 41],
        var_f_e=v[:, 42],
        **extra,
    )


def _read_calibration(sc, topic: str, t_ns: np.ndarray, where: str) -> dict:
    """Optional KeyframeStates fields from ``topic``; a field all NaN was not estimated."""
    data = sc.topics.get(topic)
    if data is None:
        return {}
    decoded = cdr_fast.decode_blocks(data.blocks(), cdr_fast.N_DOUBLES[ros2_schemas.CALIBRATION])
    if decoded is None or not np.array_equal(decoded[0], t_ns):
        raise LogFormatError("undecodable or not on the keyframe stamps", where, topic)
    v, k = decoded[1], len(t_ns)
    fields = {
        ("m_rad", "P_m"): (v[:, 0:6], v[:, 6:42].reshape(k, 6, 6)),
        ("tau_c_s", "var_tau_c"): (v[:, 42], v[:, 43]),
        ("tau_h_s", "var_tau_h"): (v[:, 44], v[:, 45]),
    }
    out = {}
    for (name, cov), (value, variance) in fields.items():
        if not np.isnan(value).all():
            out[name], out[cov] = value, variance
    return out


def read_estimates(path: str | os.PathLike) -> EstimationResult:
    """Read an estimates file written by :func:`write_estimates` back into a result.

    Attitudes and rates are float64-exact except the quaternion round trip (~1e-16).

    Raises:
        LogFormatError: not an estimates file (missing topics or metadata).
    """
    where = str(Path(path))
    sc = scan(path)
    meta = sc.metadata.get("diacube.estimation")
    if meta is None:
        raise LogFormatError("not a diacube estimates file", where, "diacube.estimation")
    t0 = int(sc.metadata.get("diacube.log", {}).get("t0_ns", 0))
    streams = {}
    for topic, schema in (
        (ATTITUDE, ros2_schemas.QUATERNION_STAMPED),
        (ANGULAR_VELOCITY, ros2_schemas.VECTOR3_STAMPED),
        (ANGULAR_VELOCITY_FUSED, ros2_schemas.VECTOR3_STAMPED),
    ):
        data = sc.topics.get(topic)
        decoded = (
            None
            if data is None
            else cdr_fast.decode_blocks(data.blocks(), cdr_fast.N_DOUBLES[schema])
        )
        if decoded is None:
            raise LogFormatError(f"missing or undecodable {schema}", where, topic)
        streams[topic] = decoded
    t_ns, q_xyzw = streams[ATTITUDE]
    keyframes = _read_keyframes(sc, f"{KEYFRAME_PREFIX}keyframes", t0, where)
    if keyframes is None:
        raise LogFormatError("missing keyframe states", where, f"{KEYFRAME_PREFIX}keyframes")
    cam = json.loads(meta["camera"])
    return EstimationResult(
        estimator=json.loads(meta["estimator"]),
        keyframes=keyframes,
        t_gyro_s=seconds_from_ns(t_ns, t0),
        omega_corrected_b_radps=streams[ANGULAR_VELOCITY][1],
        omega_fused_b_radps=streams[ANGULAR_VELOCITY_FUSED][1],
        R_nb_gyro=matrix_from_quat_wxyz(q_xyzw[:, [3, 0, 1, 2]]),
        causal=_read_keyframes(sc, f"{CAUSAL_PREFIX}keyframes", t0, where),
        camera=CameraStats(**cam),
        unobservable=tuple(json.loads(meta["unobservable"])),
        warnings=tuple(json.loads(meta["warnings"])),
        runtime_s=float(json.loads(meta["runtime_s"])),
    )


def read_estimates_t0_ns(path: str | os.PathLike) -> int:
    """``t0_ns`` of an estimates file (record ``diacube.log``; 0 when absent): absolute time
    of ``t_s = 0``."""
    return int(scan(path).metadata.get("diacube.log", {}).get("t0_ns", 0))
