"""Acceptance tests on the real third-party recordings in ../shared/data/real:
EuRoC import round trip, robot_localization rosbag2 MCAP via a topic mapping, CSV units."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation

from diacube.app.cli import main
from diacube.logs.reader import read_log
from diacube.logs.topics import TopicMap
from diacube.units import DEG, DPH

REAL = Path(__file__).parents[2].parent / "shared" / "data" / "real"
pytestmark = pytest.mark.skipif(not REAL.is_dir(), reason=f"real data folder {REAL} absent")

EUROC = REAL / "euroc_mh01_kimera"
MICRO = EUROC / "MicroEurocDataset"
ONLINE = EUROC / "ForOnlineAlignment_real_data"
BAGS = REAL / "robot_localization_bags"
XIO = REAL / "xio_fusion" / "sensor_data.csv"
XSENS = REAL / "imutk_xsens_multipos" / "xsens_gyro.mat"

ROBOT_LOCALIZATION_IMU_COUNTS = {"test1_mcap": 11865, "test2_mcap": 3061}
"""Imu messages per recording (README.txt of robot_localization_bags)."""
GENERIC_CHECK_MESSAGES = 1500
"""Messages compared with the (slow, ~100 µs/msg) generic decoder."""
XIO_PEAK_DPS = 365.0
XIO_PEAK_TOL_DPS = 1.0
XSENS_SCALE_RADPS_PER_COUNT = 1.0 / 6258.0
XSENS_ZERO_COUNT = 32768.0
ROTATION_TOL = 1e-12
EUROC_RATE_RMS_TOL_RADPS = 0.02
"""Ground-truth body rate vs bias-corrected gyro, rms per axis (README measured 0.010-0.013)."""


def _stamps(log, stream) -> np.ndarray:
    return log.t0_ns + np.rint(stream.t_s * 1e9).astype(np.int64)


def _euroc_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    t_ns = np.loadtxt(path, delimiter=",", comments="#", usecols=0, dtype=np.int64)
    return t_ns, np.loadtxt(path, delimiter=",", comments="#")[:, 1:]


def test_euroc_import_round_trip(tmp_path, capsys):
    out = tmp_path / "micro.mcap"
    assert main(["import", "euroc", str(MICRO), "-o", str(out), "--quiet"]) == 0
    log = read_log(out)
    t_imu, imu = _euroc_csv(MICRO / "mav0" / "imu0" / "data.csv")
    assert len(log.primary.t_s) == len(t_imu) == 29120
    assert_array_equal(_stamps(log, log.primary), t_imu)
    assert_array_equal(log.primary.omega_b_radps, imu[:, :3])
    cam_rows = [
        line.split(",")
        for line in (MICRO / "mav0" / "cam0" / "data.csv").read_text().splitlines()
        if not line.startswith("#")
    ]
    assert len(log.camera.t_s) == len(cam_rows) == 10
    assert_array_equal(_stamps(log, log.camera), [int(r[0]) for r in cam_rows])
    info = log.camera.info
    assert (info.width_px, info.height_px) == (752, 480)
    assert_array_equal(info.K, [[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]])
    assert_array_equal(info.D, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0])
    assert info.distortion_model == "plumb_bob"
    T_BS = np.array(
        [
            [0.0148655429818, -0.999880929698, 0.00414029679422],
            [0.999557249008, 0.0149672133247, 0.025715529948],
            [-0.0257744366974, 0.00375618835797, 0.999660727178],
        ]
    )
    assert_allclose(log.sensors.R_bc, T_BS, rtol=0, atol=1e-9)
    img = cv2.imdecode(np.frombuffer(log.camera.data[0], np.uint8), cv2.IMREAD_UNCHANGED)
    ref = cv2.imread(str(MICRO / "mav0" / "cam0" / "data" / cam_rows[0][1].strip()), -1)
    assert_array_equal(img, ref)
    assert log.sensors.primary.arw_dprh == pytest.approx(1.6968e-4 * 60 / DEG)
    assert log.truth is None and log.secondary is None


def test_euroc_missing_frames_are_counted(tmp_path, capsys):
    mav0 = tmp_path / "euroc" / "mav0"
    (mav0 / "cam0" / "data").mkdir(parents=True)
    (mav0 / "imu0").symlink_to(MICRO / "mav0" / "imu0")
    for name in ("data.csv", "sensor.yaml"):
        (mav0 / "cam0" / name).symlink_to(MICRO / "mav0" / "cam0" / name)
    pngs = sorted((MICRO / "mav0" / "cam0" / "data").glob("*.png"))
    for png in pngs[:-3]:
        (mav0 / "cam0" / "data" / png.name).symlink_to(png)
    out = tmp_path / "o.mcap"
    assert main(["import", "euroc", str(tmp_path / "euroc"), "-o", str(out)]) == 0
    assert "cam0: frame missing on disk: 3" in capsys.readouterr().err
    log = read_log(out)
    assert len(log.camera.t_s) == 7
    assert log.skipped == {"cam0: frame missing on disk": 3}
    assert main(["inspect", str(out)]) == 0
    assert "cam0: frame missing on disk: 3" in capsys.readouterr().out


def test_euroc_ground_truth_as_truth(tmp_path):
    out = tmp_path / "online.mcap"
    assert main(["import", "euroc", str(ONLINE), "-o", str(out)]) == 0
    log = read_log(out)
    t_gt, gt = _euroc_csv(ONLINE / "mav0" / "gt0" / "data.csv")
    assert len(log.truth.t_s) == len(t_gt) == 3340
    assert_array_equal(_stamps(log, log.truth), t_gt)
    assert_array_equal(log.truth.b_g_radps, gt[:, 10:13])
    R_RS = Rotation.from_quat(gt[:, 3:7], scalar_first=True).as_matrix()
    assert_allclose(log.truth.R_nb, np.diag([1.0, -1.0, -1.0]) @ R_RS, rtol=0, atol=ROTATION_TOL)
    assert_allclose(log.truth.errors.drift_dph, gt[:, 10:13].mean(axis=0) / DPH, rtol=1e-12)
    assert np.isnan(log.truth.errors.scale_factor_ppm).all()
    # true rate from attitude differences vs the bias-corrected gyro averaged over each
    # ground-truth interval (README: rms residual 0.010-0.013 rad/s)
    t_gt_s = log.truth.t_s
    inside = np.flatnonzero(t_gt_s < log.primary.t_s[-1])[:-1]
    edges = np.searchsorted(log.primary.t_s, t_gt_s[inside[0] : inside[-1] + 2])
    gyro = np.add.reduceat(log.primary.omega_b_radps, edges[:-1], axis=0)[:-1]
    gyro = gyro / np.diff(edges)[:-1, None] - log.truth.b_g_radps[inside[:-1]]
    rms = np.sqrt(np.mean((gyro - log.truth.omega_b_radps[inside[:-1]]) ** 2, axis=0))
    assert (rms < EUROC_RATE_RMS_TOL_RADPS).all(), rms


@pytest.mark.parametrize("name", sorted(ROBOT_LOCALIZATION_IMU_COUNTS))
def test_robot_localization_bags_read_through_mapping(name, capsys):
    folder = BAGS / name
    tm = TopicMap(primary="/imu/data")
    for path in (folder, folder / f"{name}.mcap"):
        log = read_log(path, tm)
        assert len(log.primary.t_s) == ROBOT_LOCALIZATION_IMU_COUNTS[name]
        assert log.secondary is None and log.camera is None and log.truth is None
        assert any("no diacube.sensors metadata" in w for w in log.warnings)
    # the fast decoder agrees with mcap-ros2's generic decoder on real messages (file order;
    # these recordings have no skipped sample)
    assert log.skipped == {}
    with open(folder / f"{name}.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        ref = []
        for _, _, _, m in reader.iter_decoded_messages(topics=["/imu/data"], log_time_order=False):
            v = m.angular_velocity
            ref.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, [v.x, v.y, v.z]))
            if len(ref) == GENERIC_CHECK_MESSAGES:
                break
    k = len(ref)
    assert_array_equal(_stamps(log, log.primary)[:k], [r[0] for r in ref])
    assert_array_equal(log.primary.omega_b_radps[:k], [r[1] for r in ref])
    assert main(["inspect", str(folder), "--topic", "primary=/imu/data"]) == 0
    out = capsys.readouterr().out
    assert f"{ROBOT_LOCALIZATION_IMU_COUNTS[name]} samples" in out
    assert "sensor_msgs/msg/Imu" in out and "nav_msgs/msg/Odometry" in out


def test_xio_fusion_csv_deg_per_s(tmp_path):
    out = tmp_path / "xio.mcap"
    args = ["import", "csv", str(XIO), "-o", str(out), "--time-column", "Time (s)"]
    args += ["--gyro", "Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s)"]
    assert main([*args, "--gyro-unit", "deg/s"]) == 0
    log = read_log(out)
    src = np.loadtxt(XIO, delimiter=",", skiprows=1)
    assert len(log.primary.t_s) == len(src) == 13514
    assert_array_equal(_stamps(log, log.primary), np.rint(src[:, 0] * 1e9).astype(np.int64))
    assert_allclose(log.primary.omega_b_radps, src[:, 1:4] * np.pi / 180.0, rtol=1e-15, atol=0)
    peak_dps = np.abs(log.primary.omega_b_radps).max() / DEG
    assert abs(peak_dps - XIO_PEAK_DPS) < XIO_PEAK_TOL_DPS, peak_dps
    dt = np.diff(log.primary.t_s)
    assert dt.max() > 2 * dt.min()  # irregular sampling kept as recorded


def test_xsens_raw_counts(tmp_path):
    out = tmp_path / "xsens.mcap"
    args = ["import", "csv", str(XSENS), "-o", str(out), "--delimiter", "whitespace"]
    args += ["--gyro-unit", "counts", "--scale", repr(XSENS_SCALE_RADPS_PER_COUNT)]
    assert main([*args, "--offset", "32768"]) == 0
    log = read_log(out)
    src = np.loadtxt(XSENS)
    assert len(log.primary.t_s) == len(src) == 51175
    want = (src[:, 1:4] - XSENS_ZERO_COUNT) * XSENS_SCALE_RADPS_PER_COUNT
    assert_allclose(log.primary.omega_b_radps, want, rtol=0, atol=1e-15)
    assert_array_equal(_stamps(log, log.primary), np.rint(src[:, 0] * 1e9).astype(np.int64))
