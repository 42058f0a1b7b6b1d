"""MCAP write/read round trips: stamps exact to the ns, values bitwise, decoders agree."""

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
from numpy.testing import assert_allclose, assert_array_equal

from diacube import so3
from diacube.logs import cdr_fast, ros2_schemas
from diacube.logs.estimates import read_estimates, write_estimates
from diacube.logs.mcap_writer import Ros2McapWriter, header
from diacube.logs.reader import read_log
from diacube.logs.topics import TopicMap
from diacube.logs.writer import write_log
from diacube.results import CameraStats, EstimationResult, KeyframeStates
from diacube.sensors import GyroSpec, SensorErrors, SensorSpec
from diacube.streams import CameraFrames, CameraInfo, Log, PrimaryGyro, SecondaryGyro, Truth
from diacube.units import stamps_ns

ROTATION_TOL = 1e-15
"""Matrix -> quaternion -> matrix round trip, per element (float64 rounding)."""


def _log(rng: np.random.Generator, n: int = 2000, t0_ns: int = 0, rate_hz: float = 200.0) -> Log:
    t = np.arange(n) / rate_hz
    omega = rng.normal(scale=0.3, size=(n, 3))
    frames = []
    for _ in range(3):
        img = (rng.random((48, 64)) * 255).astype(np.uint8)
        frames.append(cv2.imencode(".png", img)[1].tobytes())
    K = np.array([[50.5, 0.0, 32.25], [0.0, 50.75, 24.125], [0.0, 0.0, 1.0]])
    info = CameraInfo(64, 48, K, np.array([-0.28, 0.07, 1.9e-4, 1.8e-5, 0.0]))
    camera = CameraFrames(np.array([0.0, 0.1, 0.2]), tuple(frames), ("png",) * 3, info)
    errors = SensorErrors(
        scale_factor_ppm=np.array([4000.0, -3000.0, 5000.0]),
        drift_dph=np.array([15.0, -10.0, 20.0]),
        secondary_scale_factor_ppm=7.0,
        secondary_drift_dph=0.01,
        focal_error_ppm=5000.0,
    )
    truth = Truth(
        t,
        so3.exp(rng.normal(size=(n, 3))),
        omega * 0.99,
        errors,
        rng.normal(scale=1e-3, size=(n, 3)),
    )
    spec = SensorSpec(primary=GyroSpec(arw_dprh=0.3), latitude_deg=12.5)
    return Log(
        sensors=spec,
        primary=PrimaryGyro(t, omega),
        secondary=SecondaryGyro(t, rng.normal(size=n)),
        camera=camera,
        truth=truth,
        t0_ns=t0_ns,
    )


@pytest.mark.parametrize("t0_ns", [0, 1_403_715_273_262_142_976])
def test_log_round_trip_is_exact(tmp_path, t0_ns):
    rng = np.random.default_rng(1)
    log = _log(rng, t0_ns=t0_ns)
    path = tmp_path / "log.mcap"
    write_log(path, log)
    back = read_log(path)
    assert back.t0_ns == t0_ns
    assert_array_equal(back.primary.t_s, log.primary.t_s)
    assert_array_equal(back.primary.omega_b_radps, log.primary.omega_b_radps)
    assert_array_equal(back.secondary.t_s, log.secondary.t_s)
    assert_array_equal(back.secondary.omega_h_radps, log.secondary.omega_h_radps)
    assert back.camera.data == log.camera.data
    assert back.camera.format == ("png",) * 3
    assert_array_equal(back.camera.info.K, log.camera.info.K)
    assert_array_equal(back.camera.info.D, log.camera.info.D)
    assert (back.camera.info.width_px, back.camera.info.height_px) == (64, 48)
    assert_array_equal(back.truth.omega_b_radps, log.truth.omega_b_radps)
    assert_array_equal(back.truth.b_g_radps, log.truth.b_g_radps)
    assert_allclose(back.truth.R_nb, log.truth.R_nb, rtol=0, atol=ROTATION_TOL * 10)
    assert_array_equal(back.truth.errors.scale_factor_ppm, log.truth.errors.scale_factor_ppm)
    assert back.truth.errors.focal_error_ppm == log.truth.errors.focal_error_ppm
    assert back.sensors.primary == log.sensors.primary
    assert back.sensors.latitude_deg == 12.5
    assert_array_equal(back.sensors.R_bc, log.sensors.R_bc)
    assert back.skipped == {} and back.warnings == ()
    # Stamps in the file are exactly t0 + rint(t * 1e9).
    with open(path, "rb") as f:
        stamps = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/imu/primary"])]
    assert_array_equal(np.array(stamps), stamps_ns(log.primary.t_s, t0_ns))


@pytest.mark.parametrize("seed", range(3))
def test_ns_seconds_ns_is_exact(seed):
    rng = np.random.default_rng(seed)
    t0 = int(rng.integers(0, 2**62))
    rel = np.sort(rng.integers(0, 10 * 86400 * 10**9, size=10_000))
    t_s = rel / 1e9
    assert_array_equal(stamps_ns(t_s, t0), t0 + rel)


def test_fast_decoder_matches_generic_decoder(tmp_path):
    """Struct/numpy decoder vs mcap-ros2's generic CDR decoder on the same files."""
    rng = np.random.default_rng(2)
    n = 500
    t_ns = np.sort(rng.integers(0, 10**12, size=n))
    for schema, m in cdr_fast.N_DOUBLES.items():
        values = rng.normal(size=(n, m))
        for frame in ("", "b", "body", "imu_link_long_name"):
            fast_bytes = cdr_fast.encode_stamped(t_ns, frame, values)
            decode = generate_dynamic(schema, ros2_schemas.msgdef(schema))[schema]
            encode = serialize_dynamic(schema, ros2_schemas.msgdef(schema))[schema]
            msg0 = decode(fast_bytes[0])
            assert msg0.header.frame_id == frame
            assert msg0.header.stamp.sec * 10**9 + msg0.header.stamp.nanosec == t_ns[0]
            t_back, v_back = cdr_fast.decode_stamped(fast_bytes, m)
            assert_array_equal(t_back, t_ns)
            assert_array_equal(v_back, values)
            generic = [_generic_fields(schema, decode(b)) for b in fast_bytes[:50]]
            assert_array_equal(np.array(generic), values[:50])
            # the generic encoder produces the same bytes
            assert encode(_as_dict(schema, decode(fast_bytes[3]))) == fast_bytes[3]


def _generic_fields(schema: str, msg) -> list[float]:
    if schema == ros2_schemas.IMU:
        q, av, la = msg.orientation, msg.angular_velocity, msg.linear_acceleration
        return [
            q.x, q.y, q.z, q.w, *msg.orientation_covariance,
            av.x, av.y, av.z, *msg.angular_velocity_covariance,
            la.x, la.y, la.z, *msg.linear_acceleration_covariance,
        ]  # fmt: skip
    if schema == ros2_schemas.QUATERNION_STAMPED:
        q = msg.quaternion
        return [q.x, q.y, q.z, q.w]
    if schema == ros2_schemas.VECTOR3_STAMPED:
        return [msg.vector.x, msg.vector.y, msg.vector.z]
    out = []
    for name, size in _float_fields(schema):
        value = getattr(msg, name)
        out.extend(value if size else [value])
    return out


def _float_fields(schema: str) -> list[tuple[str, int]]:
    """(name, array size or 0) of the float64 fields of a diacube_msgs definition."""
    fields = []
    for line in ros2_schemas.msgdef(schema).split("=" * 80)[0].splitlines():
        if line.startswith("float64"):
            kind, name = line.split()
            fields.append((name, int(kind[8:-1]) if "[" in kind else 0))
    return fields


def _as_dict(schema: str, msg) -> dict:
    hdr = {
        "stamp": {"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec},
        "frame_id": msg.header.frame_id,
    }
    v = _generic_fields(schema, msg)
    if schema == ros2_schemas.IMU:
        xyz = ("x", "y", "z")
        return {
            "header": hdr,
            "orientation": dict(zip(("x", "y", "z", "w"), v[0:4], strict=True)),
            "orientation_covariance": v[4:13],
            "angular_velocity": dict(zip(xyz, v[13:16], strict=True)),
            "angular_velocity_covariance": v[16:25],
            "linear_acceleration": dict(zip(xyz, v[25:28], strict=True)),
            "linear_acceleration_covariance": v[28:37],
        }
    if schema == ros2_schemas.QUATERNION_STAMPED:
        return {"header": hdr, "quaternion": dict(zip(("x", "y", "z", "w"), v, strict=True))}
    if schema == ros2_schemas.VECTOR3_STAMPED:
        return {"header": hdr, "vector": dict(zip(("x", "y", "z"), v, strict=True))}
    out, i = {"header": hdr}, 0
    for name, size in _float_fields(schema):
        out[name] = v[i : i + size] if size else v[i]
        i += max(size, 1)
    return out


def test_big_endian_cdr_falls_back_to_generic_decoder():
    """A message the fast path does not handle (big-endian CDR) is refused, not misread."""
    data = cdr_fast.encode_stamped(np.array([5]), "b", np.zeros((1, 3)))
    be = bytes([0, 0]) + data[0][2:]
    assert cdr_fast.decode_stamped([be], 3) is None


def test_files_are_valid_indexed_mcap(tmp_path):
    """mcap's own indexed reader (summary, chunk indexes, CRCs) reads our writer's files."""
    rng = np.random.default_rng(3)
    log = _log(rng, n=30_000)  # several 4 MiB chunks
    path = tmp_path / "log.mcap"
    write_log(path, log)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        counts = {
            summary.channels[cid].topic: count
            for cid, count in summary.statistics.channel_message_counts.items()
        }
        assert counts["/imu/primary"] == 30_000
        assert counts["/camera/image/compressed"] == 3
        assert len(summary.chunk_indexes) > 1
        stamps = [m.log_time for _, _, m in reader.iter_messages(topics=["/imu/primary"])]
        assert_array_equal(np.array(stamps), stamps_ns(log.primary.t_s))
        omega = []
        for _, _, _, m in reader.iter_decoded_messages(topics=["/imu/primary"], reverse=True):
            omega.append([m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z])
            if len(omega) == 1000:  # the generic decoder is slow: check the last chunk's end
                break
        assert_array_equal(np.array(omega), log.primary.omega_b_radps[::-1][:1000])
        names = {m.name for m in reader.iter_metadata()}
        assert {"diacube.log", "diacube.sensors", "diacube.truth"} <= names


def test_custom_topic_names_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    log = _log(rng, n=100)
    tm = TopicMap(primary="/imu/data", secondary="/hrg/rate", truth_gyro_bias="")
    write_log(tmp_path / "l.mcap", log, tm)
    back = read_log(tmp_path / "l.mcap", tm)
    assert_array_equal(back.primary.omega_b_radps, log.primary.omega_b_radps)
    assert_array_equal(back.secondary.omega_h_radps, log.secondary.omega_h_radps)
    assert back.truth.b_g_radps is None
    assert read_log(tmp_path / "l.mcap").primary is None


def test_writer_leaves_nothing_on_failure(tmp_path):
    path = tmp_path / "out.mcap"
    with pytest.raises(ValueError), Ros2McapWriter(path) as w:
        w.write("/x", ros2_schemas.VECTOR3_STAMPED, {"header": header(0, "b"), "vector": {}}, 0)
        w.write_stamped("/x", ros2_schemas.QUATERNION_STAMPED, [1], "b", np.zeros((1, 4)))
    assert list(tmp_path.iterdir()) == []


def _keyframes(rng, k: int) -> KeyframeStates:
    def cov(scale):
        a = rng.normal(scale=scale, size=(k, 3, 3))
        return a @ np.swapaxes(a, 1, 2)

    return KeyframeStates(
        t_s=np.arange(k) * 0.1,
        R_nb=so3.exp(rng.normal(size=(k, 3))),
        P_att_rad2=cov(1e-3),
        s=rng.normal(scale=1e-3, size=(k, 3)),
        P_s=cov(1e-4),
        b_g_radps=rng.normal(scale=1e-4, size=(k, 3)),
        P_bg=cov(1e-5),
        s_h=rng.normal(size=k) * 1e-5,
        var_s_h=rng.random(k) * 1e-10,
        b_h_radps=rng.normal(size=k) * 1e-7,
        var_b_h=rng.random(k) * 1e-14,
        f_e=rng.normal(size=k) * 1e-3,
        var_f_e=rng.random(k) * 1e-6,
    )


def test_estimates_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    log = _log(rng, n=400, t0_ns=1_432_235_497_988_949_113)
    n = len(log.primary.t_s)
    result = EstimationResult(
        estimator="batch",
        keyframes=_keyframes(rng, 20),
        t_gyro_s=log.primary.t_s,
        omega_corrected_b_radps=rng.normal(size=(n, 3)),
        omega_fused_b_radps=rng.normal(size=(n, 3)),
        R_nb_gyro=so3.exp(rng.normal(size=(n, 3))),
        causal=_keyframes(rng, 20),
        camera=CameraStats(10, 8, 2, {"low confidence": 2}),
        unobservable=("secondary scale factor",),
        warnings=("no secondary gyro",),
        runtime_s=1.25,
    )
    path = tmp_path / "est.mcap"
    write_estimates(path, result, log)
    back = read_estimates(path)
    assert back.estimator == "batch" and back.runtime_s == 1.25
    assert back.camera == result.camera
    assert back.unobservable == result.unobservable and back.warnings == result.warnings
    assert_array_equal(back.t_gyro_s, result.t_gyro_s)
    assert_array_equal(back.omega_corrected_b_radps, result.omega_corrected_b_radps)
    assert_array_equal(back.omega_fused_b_radps, result.omega_fused_b_radps)
    assert_allclose(back.R_nb_gyro, result.R_nb_gyro, rtol=0, atol=ROTATION_TOL * 10)
    for mine, theirs in ((back.keyframes, result.keyframes), (back.causal, result.causal)):
        # t = k * 0.1 is off the ns grid: the stamps (ns) are exact, seconds within 0.5 ns
        assert_array_equal(stamps_ns(mine.t_s), stamps_ns(theirs.t_s))
        assert_allclose(mine.t_s, theirs.t_s, rtol=0, atol=0.5e-9)
        assert_allclose(mine.R_nb, theirs.R_nb, rtol=0, atol=ROTATION_TOL * 10)
        for name in ("P_att_rad2", "s", "P_s", "b_g_radps", "P_bg", "s_h", "var_f_e"):
            assert_array_equal(getattr(mine, name), getattr(theirs, name), err_msg=name)
    # the display topics carry data-sheet units
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        first = next(reader.iter_decoded_messages(topics=["/estimate/scale_factor_ppm"]))
        assert_allclose(first.decoded_message.vector.x, result.keyframes.s[0, 0] * 1e6, rtol=1e-12)
        topics = {c.topic for c in reader.get_summary().channels.values()}
    assert "/estimate/causal/drift_sigma_dph" in topics
    assert "/estimate/attitude" in topics and "/estimate/angular_velocity_fused" in topics


def test_interleaved_equal_size_messages_of_two_topics(tmp_path):
    """A run of equal-size records spanning two channels is split per channel, in order."""
    path = tmp_path / "mix.mcap"
    rng = np.random.default_rng(6)
    n = 300
    a, b = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    with Ros2McapWriter(path) as w:
        for k in range(n):
            t = k * 5_000_000
            for topic, v in (("/gyro/secondary", a[k]), ("/other", b[k])):
                msg = {
                    "header": header(t, "f"),
                    "vector": dict(zip("xyz", v.tolist(), strict=True)),
                }
                w.write(topic, ros2_schemas.VECTOR3_STAMPED, msg, t)
    log = read_log(path, TopicMap(truth_angular_velocity="/other", truth_attitude=""))
    assert_array_equal(log.secondary.omega_h_radps, a[:, 0])
    assert_array_equal(log.secondary.t_s, np.arange(n) / 200.0)
    assert log.truth is None  # rate without attitude: ignored with a warning
    assert any("truth needs both" in w for w in log.warnings)


@pytest.mark.parametrize("schema", ros2_schemas.SCHEMA_NAMES)
def test_every_embedded_definition_parses(schema):
    """Each embedded definition is complete (all dependencies) for mcap-ros2's parser."""
    text = ros2_schemas.msgdef(schema)
    assert schema in generate_dynamic(schema, text)
    assert schema in serialize_dynamic(schema, text)


def test_relative_rotation_message_round_trip(tmp_path):
    path = tmp_path / "rr.mcap"
    msg = {
        "header": header(2_500_000_000, "camera"),
        "t_ref": {"sec": 1, "nanosec": 5},
        "theta_meas_c": [1e-3, -2e-3, 3e-4],
        "cov_c_rad2": [1e-8, 0, 0, 0, 1e-8, 0, 0, 0, 4e-8],
        "confidence": 0.9,
        "accepted": True,
        "reason": "",
        "component_names": ["texture", "residual"],
        "component_values": [0.8, 0.95],
    }
    with Ros2McapWriter(path) as w:
        w.write("/frontend/relative_rotation", ros2_schemas.RELATIVE_ROTATION, msg, 2_500_000_000)
    with open(path, "rb") as f:
        ((_, _, _, back),) = make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages()
    assert back.t_ref.nanosec == 5 and back.accepted is True
    assert list(back.theta_meas_c) == msg["theta_meas_c"]
    assert list(back.component_names) == ["texture", "residual"]


def test_log_written_by_mcap_ros2_writer_is_read(tmp_path):
    """The docs/log_format.md recipe: a third-party writer (mcap-ros2's own) works."""
    from mcap_ros2.writer import Writer

    rng = np.random.default_rng(7)
    t_ns = np.cumsum(rng.integers(4_000_000, 6_000_000, size=200)) + 1_600_000_000 * 10**9
    omega = rng.normal(size=(200, 3))
    path = tmp_path / "third_party.mcap"
    with open(path, "wb") as f, Writer(f) as w:
        imu = w.register_msgdef(ros2_schemas.IMU, ros2_schemas.msgdef(ros2_schemas.IMU))
        for t, (wx, wy, wz) in zip(t_ns.tolist(), omega.tolist(), strict=True):
            msg = {
                "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "b"},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,
                "angular_velocity": {"x": wx, "y": wy, "z": wz},
                "angular_velocity_covariance": [0.0] * 9,
                "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 0.0},
                "linear_acceleration_covariance": [-1.0] + [0.0] * 8,
            }
            w.write_message("/imu/primary", imu, msg, log_time=t)
        w.add_metadata("diacube.sensors", {"latitude_deg": "47.4"})
    log = read_log(path)
    assert log.t0_ns == t_ns[0]
    assert_array_equal(log.t0_ns + np.rint(log.primary.t_s * 1e9).astype(np.int64), t_ns)
    assert_array_equal(log.primary.omega_b_radps, omega)
    assert log.sensors.latitude_deg == 47.4
