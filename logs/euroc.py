"""Import an EuRoC / ASL dataset folder as a diacube log.

Layout read (``DIR`` or ``DIR/mav0``)::

    imu0/data.csv     #timestamp [ns], w_RS_S_x,y,z [rad/s], a_RS_S_x,y,z [m/s^2]
    imu0/sensor.yaml  T_BS, rate_hz, gyroscope_noise_density, gyroscope_random_walk
    cam0/data.csv     #timestamp [ns], filename   (frames in cam0/data/)
    cam0/sensor.yaml  T_BS, rate_hz, resolution, intrinsics [fu fv cu cv],
                      distortion_model, distortion_coefficients
    state_groundtruth_estimate0/data.csv or gt0/data.csv
                      #timestamp, p_RS_R (3), q_RS_wxyz (4), v_RS_R (3), b_w_RS_S (3), b_a (3)

Mapping:

- body frame b = the imu0 sensor frame S (so the primaries are imu0's gyro samples as
  recorded); ``R_bc = R_BS_imu^T R_BS_cam`` from the two T_BS (rotation parts; EuRoC's imu0
  T_BS is the identity, so R_bc is cam0's T_BS rotation);
- camera: the PNG files as CompressedImage ('png'), CameraInfo K from ``intrinsics``,
  radial-tangential ``[k1, k2, p1, p2]`` becomes plumb_bob ``D = [k1, k2, p1, p2, 0]``;
  frames listed in data.csv but missing on disk are counted in
  ``Log.skipped['cam0: frame missing on disk']``, not fatal;
- sensor record: primary ``rate_hz``, ARW from the gyro noise density
  (rad/s/sqrt(Hz) = rad/sqrt(s) -> deg/sqrt(h)), rate random walk from
  ``gyroscope_random_walk`` (rad/s^2/sqrt(Hz) -> deg/h/sqrt(h)), sample convention
  ``instant`` (imu0 samples are instantaneous rates, as Kalibr models them), camera rate, resolution
  and nominal focal ``fu``; drift prior EUROC_BIAS_SIGMA_DPH; latitude of ETH Zurich; no secondary gyro (the log lacks it);
- truth (ground truth present): ``R_nb = diag(1, -1, -1) R_RS`` (the EuRoC world frame R
  is z-up; n is its z-down local-level twin, heading referenced to R's x axis, not north);
  true body rate from consecutive ground-truth attitudes, ``omega[k] = Log(R_k^T R_k+1) /
  dt`` (the sample convention of diacube.streams; Earth rate not included); the
  per-sample gyro bias ``b_w`` as ``Truth.b_g_radps`` (EuRoC's ``w_true = w_meas - b_w`` is
  the diacube correction convention) and ``SensorErrors.drift_dph`` = its mean. EuRoC gives
  no scale factor, misalignment, secondary or focal truth: those fields are NaN (unknown).
- initial attitude (ground truth present): the truth attitude at the first imu0 sample,
  slerped when the truth covers it; when the truth starts later, its first pose carried
  back over the gap with the bias-corrected gyro,
  ``R_nb(t_0) = R_nb(t_gt) (prod_k Exp((omega_k - b_w) dt_k))^T`` over the imu0 samples
  before ``t_gt`` (Earth rate neglected over the gap), with a warning naming the gap.
"""

from pathlib import Path

import numpy as np

from diacube import so3
from diacube.errors import LogFormatError
from diacube.frames import matrix_from_quat_wxyz, quat_wxyz_from_matrix, rotation_interpolator
from diacube.logs.reader import choose_t0_ns
from diacube.sensors import CameraSpec, GyroSpec, SensorErrors, SensorSpec
from diacube.streams import CameraFrames, CameraInfo, Log, PrimaryGyro, Truth
from diacube.units import DPH, DPH_PER_RTH, DPRH, seconds_from_ns

EUROC_LATITUDE_DEG = 47.378
"""ETH Zurich (machine hall of the EuRoC MAV recordings), deg north."""

R_NED_FROM_EUROC_WORLD = np.diag([1.0, -1.0, -1.0])
"""EuRoC world frame R (z up) to the z-down local-level frame n."""

EUROC_BIAS_SIGMA_DPH = 0.1 / DPH
"""Drift prior, 0.1 rad/s (about 20,600 deg/h): EuRoC's uncalibrated ADIS16448 shows biases
near 0.08 rad/s, far beyond the MEMS default prior of the sensor record."""

_GT_FOLDERS = ("state_groundtruth_estimate0", "gt0")


def _read_yaml(path: Path) -> dict:
    import yaml

    text = path.read_text()
    if text.startswith("%YAML:"):  # OpenCV-style directive PyYAML does not accept
        text = text.split("\n", 1)[1]
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise LogFormatError(f"invalid YAML ({exc})".replace("\n", " "), str(path)) from exc
    if not isinstance(data, dict):
        raise LogFormatError("expected a YAML mapping", str(path))
    return data


def _rotation(yaml_data: dict, path: Path) -> np.ndarray:
    try:
        T = np.asarray(yaml_data["T_BS"]["data"], dtype=float).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as exc:
        raise LogFormatError("missing or malformed 4x4 T_BS", str(path), "T_BS") from exc
    u, _, vt = np.linalg.svd(T[:3, :3])
    R = u @ vt
    if np.linalg.det(R) < 0 or np.abs(R - T[:3, :3]).max() > 1e-6:
        raise LogFormatError("T_BS rotation part is not a rotation", str(path), "T_BS")
    return R


def _read_csv(path: Path, min_cols: int) -> tuple[np.ndarray, np.ndarray]:
    """(ns stamps int64, remaining columns float) of an EuRoC CSV (``#`` header line)."""
    try:
        t_ns = np.loadtxt(path, delimiter=",", comments="#", usecols=0, dtype=np.int64, ndmin=1)
        values = np.loadtxt(path, delimiter=",", comments="#", dtype=float, ndmin=2)
    except (OSError, ValueError) as exc:
        raise LogFormatError(f"unreadable EuRoC CSV ({exc})", str(path)) from exc
    if values.shape[1] < min_cols:
        raise LogFormatError(
            f"expected at least {min_cols} columns, got {values.shape[1]}", str(path)
        )
    return t_ns, values[:, 1:]


def _mav0(folder: Path) -> Path:
    if not folder.is_dir():
        raise LogFormatError("no such folder", str(folder))
    mav0 = folder / "mav0"
    root = mav0 if mav0.is_dir() else folder
    if not (root / "imu0" / "data.csv").is_file():
        raise LogFormatError("not an EuRoC folder (no imu0/data.csv)", str(folder))
    return root


def import_euroc(folder: str | Path) -> Log:
    """Read an EuRoC/ASL folder into a :class:`Log` (see the module docstring).

    Raises:
        LogFormatError: not an EuRoC folder, malformed CSV or YAML (naming the file).
    """
    root = _mav0(Path(folder))
    skipped: dict[str, int] = {}
    warnings: list[str] = []

    imu_csv = root / "imu0" / "data.csv"
    t_imu, imu = _read_csv(imu_csv, 4)
    gyro = imu[:, :3]
    imu_yaml_path = root / "imu0" / "sensor.yaml"
    imu_yaml = _read_yaml(imu_yaml_path) if imu_yaml_path.is_file() else {}
    R_b_imu = _rotation(imu_yaml, imu_yaml_path) if "T_BS" in imu_yaml else np.eye(3)
    primary_spec = GyroSpec(
        bias_sigma_dph=EUROC_BIAS_SIGMA_DPH,
        rate_hz=float(imu_yaml.get("rate_hz", GyroSpec.rate_hz)),
        arw_dprh=float(imu_yaml.get("gyroscope_noise_density", GyroSpec.arw_dprh * DPRH)) / DPRH,
        rate_rw_dph_per_rth=float(imu_yaml.get("gyroscope_random_walk", 0.0)) / DPH_PER_RTH,
        sample_convention="instant",
    )

    cam = _read_camera(root, skipped, warnings)
    truth_raw = _read_truth(root)
    firsts = [t_imu[0]] + ([cam[0][0]] if cam and len(cam[0]) else [])
    if truth_raw is not None:
        firsts.append(truth_raw[0][0])
    t0 = choose_t0_ns(min(int(t) for t in firsts))

    camera_spec = CameraSpec()
    R_bc = SensorSpec().R_bc
    camera = None
    if cam is not None:
        t_cam, blobs, info, cam_rate, R_b_cam = cam
        camera_spec = CameraSpec(
            rate_hz=cam_rate,
            width_px=info.width_px,
            height_px=info.height_px,
            focal_nominal_px=float(info.K[0, 0]),
        )
        R_bc = R_b_imu.T @ R_b_cam
        if len(t_cam):
            camera = CameraFrames(
                seconds_from_ns(t_cam, t0), tuple(blobs), tuple(["png"] * len(blobs)), info
            )
    truth = None
    q0_nb = None
    if truth_raw is not None:
        truth = _truth(truth_raw, t0)
        t_imu_s = (t_imu - t0) / 1e9
        q0_nb = quat_wxyz_from_matrix(_initial_attitude(truth, t_imu_s, gyro, warnings))
    spec = SensorSpec(
        primary=primary_spec,
        camera=camera_spec,
        R_bc=R_bc,
        latitude_deg=EUROC_LATITUDE_DEG,
        initial_q_nb_wxyz=q0_nb,
    )
    return Log(
        sensors=spec,
        primary=PrimaryGyro(seconds_from_ns(t_imu, t0), gyro),
        camera=camera,
        truth=truth,
        source=str(Path(folder)),
        skipped=skipped,
        t0_ns=t0,
        warnings=tuple(warnings),
    )


def _read_camera(root: Path, skipped: dict, warnings: list):
    csv = root / "cam0" / "data.csv"
    yaml_path = root / "cam0" / "sensor.yaml"
    if not csv.is_file():
        return None
    if not yaml_path.is_file():
        raise LogFormatError("cam0 has frames but no sensor.yaml (intrinsics)", str(yaml_path))
    y = _read_yaml(yaml_path)
    try:
        fu, fv, cu, cv = (float(v) for v in y["intrinsics"])
        width, height = (int(v) for v in y["resolution"])
        model = str(y.get("distortion_model", "radial-tangential"))
        coeffs = [float(v) for v in y.get("distortion_coefficients", [0, 0, 0, 0])]
    except (KeyError, TypeError, ValueError) as exc:
        raise LogFormatError(f"malformed camera entry ({exc})", str(yaml_path)) from exc
    if model in ("radial-tangential", "radtan", "plumb_bob"):
        D = np.array((coeffs + [0.0] * 5)[:5])
        dist_model = "plumb_bob"
    elif model == "equidistant":
        D, dist_model = np.array(coeffs), "equidistant"
        warnings.append(f"{yaml_path}: equidistant distortion kept as is (not plumb_bob)")
    else:
        raise LogFormatError(f"unknown distortion model {model!r}", str(yaml_path))
    K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
    info = CameraInfo(width, height, K, D, dist_model)
    rows = []
    for line in csv.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        try:
            rows.append((int(parts[0]), parts[1]))
        except (ValueError, IndexError) as exc:
            raise LogFormatError(f"malformed row {line!r}", str(csv)) from exc
    t_cam, blobs = [], []
    missing = 0
    for t, name in rows:
        png = root / "cam0" / "data" / name
        if not png.is_file():
            missing += 1
            continue
        t_cam.append(t)
        blobs.append(png.read_bytes())
    if missing:
        skipped["cam0: frame missing on disk"] = missing
        warnings.append(f"cam0: {missing} of {len(rows)} frames listed in data.csv are missing")
    rate = float(y.get("rate_hz", CameraSpec.rate_hz))
    return np.array(t_cam, np.int64), blobs, info, rate, _rotation(y, yaml_path)


def _read_truth(root: Path):
    for name in _GT_FOLDERS:
        csv = root / name / "data.csv"
        if csv.is_file():
            t_ns, v = _read_csv(csv, 17)
            if np.any(np.diff(t_ns) <= 0):
                raise LogFormatError("ground-truth stamps are not increasing", str(csv))
            return t_ns, v
    return None


def _truth(raw, t0: int) -> Truth:
    t_ns, v = raw
    R_nb = R_NED_FROM_EUROC_WORLD @ matrix_from_quat_wxyz(v[:, 3:7])
    dt = seconds_from_ns(np.diff(t_ns))
    omega = np.zeros((len(t_ns), 3))
    if len(t_ns) > 1:
        omega[:-1] = so3.log(np.swapaxes(R_nb[:-1], 1, 2) @ R_nb[1:]) / dt[:, None]
        omega[-1] = omega[-2]
    b_w = v[:, 10:13]
    nan3 = np.full(3, np.nan)
    errors = SensorErrors(
        scale_factor_ppm=nan3,
        drift_dph=b_w.mean(axis=0) / DPH,
        misalignment_urad=np.full((3, 3), np.nan),
        secondary_scale_factor_ppm=float("nan"),
        secondary_drift_dph=float("nan"),
        focal_error_ppm=float("nan"),
    )
    return Truth(seconds_from_ns(t_ns, t0), R_nb, omega, errors, b_w)


def _initial_attitude(
    truth: Truth, t_imu_s: np.ndarray, gyro_radps: np.ndarray, warnings: list
) -> np.ndarray:
    """``R_nb`` at the first imu0 sample from the ground truth (module docstring)."""
    t_first = t_imu_s[0]
    if t_first >= truth.t_s[0] or len(truth.t_s) < 2:
        t_query = max(t_first, truth.t_s[0])
        return rotation_interpolator(truth.t_s, truth.R_nb)(np.array([t_query]))[0]
    before = np.flatnonzero(t_imu_s < truth.t_s[0])
    t_edges = np.append(t_imu_s[before], truth.t_s[0])
    b_w = truth.b_g_radps[0] if truth.b_g_radps is not None else np.zeros(3)
    delta = np.eye(3)
    for k, dt in zip(before, np.diff(t_edges), strict=True):
        delta = delta @ so3.exp_one((gyro_radps[k] - b_w) * dt)
    warnings.append(
        f"ground truth starts {truth.t_s[0] - t_first:.3f} s after imu0: initial attitude "
        "carried back from its first pose with the bias-corrected gyro"
    )
    return truth.R_nb[0] @ delta.T
