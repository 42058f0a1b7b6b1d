"""Estimators on the real third-party recordings in ../shared/data/real.

- Logs that lack sensors (robot_localization rosbag2 MCAPs, x-io and Xsens CSVs: primaries
  only) run through ``diacube smooth`` and the estimators: they name the unobservable terms,
  keep those terms at their priors (mean and sigma) and still write corrected rates and
  attitude at every primary sample.
- EuRoC MH_01 (MicroEurocDataset): the primary gyro bias over the static start, estimated
  from the 10 static camera frames (epsilon), against the in-log static-window mean and the
  ground-truth bias b_w of the ForOnlineAlignment excerpt.
- EuRoC ForOnlineAlignment (imu0 + gt0): the imported truth streams are usable (attitude
  errors of primaries-only integration vs ground truth).
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.app.cli import main
from diacube.app.config import RunConfig
from diacube.app.pipeline import prepare_log
from diacube.app.registry import get_estimator
from diacube.app.summary import summarize
from diacube.frames import quat_wxyz_from_matrix
from diacube.logs.estimates import read_estimates
from diacube.logs.reader import read_log
from diacube.logs.topics import TopicMap
from diacube.results import EstimationResult
from diacube.sensors import SensorSpec
from diacube.streams import Log, PrimaryGyro, to_hold_convention
from diacube.units import DEG, DPH, PPM

REAL = Path(__file__).parents[2].parent / "shared" / "data" / "real"
pytestmark = pytest.mark.skipif(not REAL.is_dir(), reason=f"real data folder {REAL} absent")

BAGS = REAL / "robot_localization_bags"
MICRO = REAL / "euroc_mh01_kimera" / "MicroEurocDataset"
ONLINE = REAL / "euroc_mh01_kimera" / "ForOnlineAlignment_real_data"
GT_CSV = ONLINE / "mav0" / "gt0" / "data.csv"
XIO = REAL / "xio_fusion" / "sensor_data.csv"
XSENS = REAL / "imutk_xsens_multipos" / "xsens_gyro.mat"

IMU_COUNTS = {"test1_mcap": 11865, "test2_mcap": 3061}
"""Imu messages per robot_localization recording (its README.txt)."""
IMU_TOPIC = "/imu/data"
ROBOT_SEGMENT_S = 20.0
"""Segment of test2 for the incremental smoothers (their cost grows faster than linearly)."""
XSENS_SCALE_RADPS_PER_COUNT = 1.0 / 6258.0
"""IMU-TK demo's initial gyro scale (imutk_xsens_multipos/README.txt)."""
XSENS_ZERO_COUNT = 32768

PRIOR_SIGMA_REL_TOL = 0.03
"""Sigma of an unobservable term vs its data-sheet prior, relative (a drift random walk
would grow the drift sigma: q = K = 0 on the default MEMS spec)."""
PRIOR_MEAN_TOL_PPM = 1e-6
PRIOR_MEAN_TOL_DPH = 1e-6
"""Unobservable terms keep their zero prior mean (the solvers leave ~1e-24 residue)."""
RATE_TOL_RADPS = 1e-12
"""Corrected rate vs raw rate when every error stays at its zero prior mean."""
ATT_TOL_DEG = 1e-6
"""Smoother vs primaries-only attitude without any observation: both integrate the raw
rates (measured 2.5e-13 deg over 512 s of Xsens)."""
ORTHO_TOL = 1e-9

EUROC_STATIC_S = 4.5
"""The MAV rests on the ground for the first ~4.8 s of MicroEuroc imu0 (README.txt)."""
BIAS_TOL_RADPS = 0.002
"""Target: estimated static bias vs the ground-truth b_w, per axis."""
STATIC_MEAN_TOL_RADPS = 0.0015
"""Camera-based bias (0.45 s of frames) vs the mean gyro rate over the whole 4.5 s static
window of the same log: the window mean itself moves by up to 1e-3 rad/s with the window
length (y: 0.0201 over 0.5 s, 0.0209 over 4.5 s; gyro std up to 0.04 rad/s at rest)."""
CAMERA_MEASUREMENTS = 9
"""10 static frames -> 9 relative rotations, all accepted (frontend test on the same data)."""
GT_BIAS_CORRECTED_ATT_TOL_DEG = 3.0
"""ForOnlineAlignment, 39 s: primaries-only integration of imu0 minus the ground-truth b_w,
started at the ground-truth attitude, vs ground truth, max per axis (measured 1.6 deg: the
uncorrected scale factors, up to 6400 ppm per the data README, on rates up to 1 rad/s)."""
RAW_ATT_MIN_ERROR_DEG = 30.0
"""The same without the bias correction: the 0.076 rad/s z bias turns 170 deg in 39 s."""


def _smooth(log_path: Path, estimator: str, out_dir: Path, *extra: str) -> tuple[Path, Path]:
    out = out_dir / f"{log_path.stem}_{estimator}.mcap"
    summary = out_dir / f"{log_path.stem}_{estimator}.json"
    args = ["smooth", str(log_path), "-e", estimator, "-o", str(out)]
    assert main([*args, "--summary-json", str(summary), "--quiet", *extra]) == 0
    return out, summary


def _terms(result: EstimationResult) -> set[str]:
    """Unobservable term names (one vocabulary for all estimators: results.UNOBSERVABLE_TERMS)."""
    return set(result.unobservable)


def _sigmas(P: np.ndarray) -> np.ndarray:
    return np.sqrt(np.diagonal(P, axis1=1, axis2=2))


def _assert_priors_kept(result: EstimationResult, spec: SensorSpec, where: str) -> None:
    """Every keyframe holds the zero prior mean and the data-sheet sigma of every term."""
    kf = result.keyframes
    priors = {
        "s": (_sigmas(kf.P_s), spec.primary.scale_factor_sigma_ppm * PPM),
        "b_g": (_sigmas(kf.P_bg), spec.primary.bias_sigma_dph * DPH),
        "s_h": (np.sqrt(kf.var_s_h), spec.secondary.scale_factor_sigma_ppm * PPM),
        "b_h": (np.sqrt(kf.var_b_h), spec.secondary.bias_sigma_dph * DPH),
        "f_e": (np.sqrt(kf.var_f_e), spec.camera.focal_error_sigma_ppm * PPM),
    }
    for term, (sigma, prior) in priors.items():
        assert_allclose(
            sigma / prior,
            1.0,
            rtol=0,
            atol=PRIOR_SIGMA_REL_TOL,
            err_msg=f"{where}: {term} sigma / prior sigma",
        )
    assert_allclose(kf.s / PPM, 0.0, rtol=0, atol=PRIOR_MEAN_TOL_PPM, err_msg=f"{where}: s ppm")
    assert_allclose(
        kf.b_g_radps / DPH, 0.0, rtol=0, atol=PRIOR_MEAN_TOL_DPH, err_msg=f"{where}: b_g deg/h"
    )


def _assert_outputs(result: EstimationResult, log: Log, where: str) -> None:
    """Corrected rates (= raw in the hold convention, errors at zero) and attitude at every
    primary sample."""
    primary = to_hold_convention(log).primary
    n = len(primary.t_s)
    assert len(result.t_gyro_s) == n, where
    assert_allclose(result.t_gyro_s, primary.t_s, rtol=0, atol=1e-9, err_msg=where)
    for name in ("omega_corrected_b_radps", "omega_fused_b_radps", "R_nb_gyro"):
        assert np.isfinite(getattr(result, name)).all(), f"{where}: {name} not finite"
    assert_allclose(
        result.omega_corrected_b_radps,
        primary.omega_b_radps,
        rtol=0,
        atol=RATE_TOL_RADPS,
        err_msg=f"{where}: corrected vs raw rates (rad/s)",
    )
    R = result.R_nb_gyro
    assert_allclose(
        R @ np.swapaxes(R, 1, 2),
        np.broadcast_to(np.eye(3), R.shape),
        rtol=0,
        atol=ORTHO_TOL,
        err_msg=f"{where}: attitude not orthonormal",
    )


def _angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(so3.log(np.swapaxes(R_a, 1, 2) @ R_b), axis=1) / DEG


# --- robot_localization: rosbag2 MCAP, /imu/data only ---------------------------------------


@pytest.mark.parametrize("estimator", ["primaries-only", "batch"])
@pytest.mark.parametrize("name", sorted(IMU_COUNTS))
def test_robot_localization_smooth(name, estimator, tmp_path, capsys):
    mcap = BAGS / name / f"{name}.mcap"
    out, _ = _smooth(mcap, estimator, tmp_path, "--topic", f"primary={IMU_TOPIC}")
    stdout = capsys.readouterr().out
    assert stdout.count("unobservable here (priors kept):") == 1, stdout
    log = read_log(BAGS / name, TopicMap(primary=IMU_TOPIC))
    assert len(log.primary.t_s) == IMU_COUNTS[name]
    result = read_estimates(out)
    assert result.estimator == estimator
    assert {"s", "b_g", "s_h", "b_h", "f_e"} <= _terms(result), result.unobservable
    assert result.warnings, "a log without secondary gyro and camera must warn"
    _assert_priors_kept(result, log.sensors, f"{name} {estimator}")
    _assert_outputs(result, log, f"{name} {estimator}")


def test_robot_localization_smooth_rosbag2_folder(tmp_path):
    out, _ = _smooth(
        BAGS / "test2_mcap", "primaries-only", tmp_path, "--topic", "primary=/imu/data"
    )
    assert len(read_estimates(out).t_gyro_s) == IMU_COUNTS["test2_mcap"]


@pytest.mark.parametrize("estimator", ["ekf", "isam2", "fixed-lag"])
def test_robot_localization_other_estimators(estimator):
    full = read_log(BAGS / "test2_mcap", TopicMap(primary=IMU_TOPIC))
    keep = full.primary.t_s < full.primary.t_s[0] + ROBOT_SEGMENT_S
    log = dataclasses.replace(
        full, primary=PrimaryGyro(full.primary.t_s[keep], full.primary.omega_b_radps[keep])
    )
    result = get_estimator(estimator)(log, None, RunConfig())
    assert {"s", "b_g", "s_h", "b_h", "f_e"} <= _terms(result), result.unobservable
    _assert_priors_kept(result, log.sensors, f"test2 {estimator}")
    _assert_outputs(result, log, f"test2 {estimator}")
    reference = get_estimator("primaries-only")(log, None, RunConfig())
    diff = _angle_deg(reference.R_nb_gyro, result.R_nb_gyro)
    assert diff.max() < ATT_TOL_DEG, f"{estimator} vs primaries-only: {diff.max():.3g} deg"


# --- x-io (deg/s, irregular) and Xsens (raw counts) CSVs -------------------------------------


def _import_csv(which: str, out: Path) -> None:
    if which == "xio":
        args = ["import", "csv", str(XIO), "-o", str(out), "--time-column", "Time (s)"]
        args += ["--gyro", "Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s)"]
        args += ["--gyro-unit", "deg/s"]
    else:
        args = ["import", "csv", str(XSENS), "-o", str(out), "--delimiter", "whitespace"]
        args += ["--gyro-unit", "counts", "--scale", repr(XSENS_SCALE_RADPS_PER_COUNT)]
        args += ["--offset", str(XSENS_ZERO_COUNT)]
    assert main([*args, "--quiet"]) == 0


@pytest.mark.parametrize("which", ["xio", "xsens"])
def test_csv_recordings_smooth(which, tmp_path):
    log_path = tmp_path / f"{which}.mcap"
    _import_csv(which, log_path)
    log = read_log(log_path)
    results = {}
    for estimator in ("primaries-only", "batch"):
        out, summary = _smooth(log_path, estimator, tmp_path)
        result = read_estimates(out)
        assert {"s", "b_g", "s_h", "b_h", "f_e"} <= _terms(result), result.unobservable
        _assert_priors_kept(result, log.sensors, f"{which} {estimator}")
        _assert_outputs(result, log, f"{which} {estimator}")
        assert summary.is_file()
        results[estimator] = result
    diff = _angle_deg(results["primaries-only"].R_nb_gyro, results["batch"].R_nb_gyro)
    assert diff.max() < ATT_TOL_DEG, f"{which}: batch vs primaries-only {diff.max():.3g} deg"


# --- EuRoC MH_01: static gyro bias from the static camera frames -----------------------------


def _gt_bias_radps() -> np.ndarray:
    """Mean ground-truth gyro bias b_w of the gt0 excerpt (columns 11-13 of
    state_groundtruth_estimate0), read independently of the importer."""
    return np.loadtxt(GT_CSV, delimiter=",", comments="#")[:, 11:14].mean(axis=0)


@pytest.fixture(scope="module")
def euroc(tmp_path_factory):
    """MicroEuroc imported with the CLI, prepared (frontend run once, cached beside it)."""
    folder = tmp_path_factory.mktemp("euroc")
    log_path = folder / "micro.mcap"
    assert main(["import", "euroc", str(MICRO), "-o", str(log_path), "--quiet"]) == 0
    return log_path, prepare_log(log_path, progress=False)


def _static_start(log: Log) -> Log:
    """The log trimmed to its static start (primaries before EUROC_STATIC_S; the 10 camera
    frames all lie in the first 0.45 s)."""
    keep = log.primary.t_s < EUROC_STATIC_S
    assert log.camera.t_s[-1] < EUROC_STATIC_S
    return dataclasses.replace(
        log, primary=PrimaryGyro(log.primary.t_s[keep], log.primary.omega_b_radps[keep])
    )


def _static_mean_radps(log: Log) -> np.ndarray:
    return log.primary.omega_b_radps[log.primary.t_s < EUROC_STATIC_S].mean(axis=0)


ESTIMATORS_WITH_CAMERA = ["camera-primaries", "ekf", "batch", "isam2", "fixed-lag"]


@pytest.fixture(scope="module")
def euroc_bias(euroc) -> dict[str, EstimationResult]:
    _, prepared = euroc
    short = _static_start(prepared.log)
    return {
        name: get_estimator(name)(short, prepared.rotations, prepared.config)
        for name in ESTIMATORS_WITH_CAMERA
    }


@pytest.mark.parametrize("estimator", ESTIMATORS_WITH_CAMERA)
def test_euroc_static_bias_vs_static_mean(estimator, euroc, euroc_bias):
    _, prepared = euroc
    result = euroc_bias[estimator]
    assert result.camera.accepted == CAMERA_MEASUREMENTS, result.camera
    assert {"s_h", "b_h"} <= _terms(result) and "b_g" not in _terms(result), result.unobservable
    b_est = result.keyframes.b_g_radps[-1]
    sigma = np.sqrt(np.diag(result.keyframes.P_bg[-1]))
    prior = prepared.log.sensors.primary.bias_sigma_dph * DPH
    assert (sigma < 0.01 * prior).all(), f"bias sigma {sigma} rad/s vs prior {prior}"
    assert_allclose(
        b_est,
        _static_mean_radps(prepared.log),
        rtol=0,
        atol=STATIC_MEAN_TOL_RADPS,
        err_msg=f"{estimator}: camera-based bias vs static-window gyro mean (rad/s)",
    )


@pytest.mark.parametrize(
    "axis",
    [
        0,
        1,
        pytest.param(
            2,
            marks=pytest.mark.xfail(
                strict=True,
                raises=AssertionError,
                reason="physical: the z bias at the start of MH_01 (static-window gyro mean "
                "0.0781, camera-based estimates 0.0779-0.0781 +- 0.0005 rad/s) differs from "
                "the gt0 b_w 0.0758 rad/s, recorded 250 s later, by 2.1-2.4e-3 rad/s",
            ),
        ),
    ],
    ids=["x", "y", "z"],
)
@pytest.mark.parametrize("estimator", ESTIMATORS_WITH_CAMERA)
def test_euroc_static_bias_vs_ground_truth(estimator, axis, euroc_bias):
    b_est = euroc_bias[estimator].keyframes.b_g_radps[-1, axis]
    b_gt = _gt_bias_radps()[axis]
    assert abs(b_est - b_gt) <= BIAS_TOL_RADPS, (
        f"{estimator} axis {axis}: estimate {b_est:.5f} vs ground truth {b_gt:.5f} rad/s, "
        f"tolerance {BIAS_TOL_RADPS}"
    )


def test_euroc_gt_differs_from_static_mean_on_z(euroc):
    """The reason for the z xfail above, measured on the raw data: no estimator needed."""
    _, prepared = euroc
    gap = np.abs(_static_mean_radps(prepared.log) - _gt_bias_radps())
    assert gap[2] > BIAS_TOL_RADPS and (gap[:2] < BIAS_TOL_RADPS).all(), gap


@pytest.mark.parametrize("estimator", ["camera-primaries", "batch"])
def test_euroc_smooth_full_log(estimator, euroc, tmp_path):
    log_path, prepared = euroc
    out, summary_path = _smooth(log_path, estimator, tmp_path)
    result = read_estimates(out)
    assert len(result.t_gyro_s) == len(prepared.log.primary.t_s) == 29120
    assert np.isfinite(result.omega_corrected_b_radps).all() and np.isfinite(result.R_nb_gyro).all()
    assert result.camera.accepted == CAMERA_MEASUREMENTS, result.camera
    assert {"s_h", "b_h"} <= _terms(result), result.unobservable
    spec = prepared.log.sensors.secondary
    kf = result.keyframes
    for name, sigma, prior in (
        ("s_h", np.sqrt(kf.var_s_h), spec.scale_factor_sigma_ppm * PPM),
        ("b_h", np.sqrt(kf.var_b_h), spec.bias_sigma_dph * DPH),
    ):
        assert_allclose(
            sigma / prior,
            1.0,
            rtol=0,
            atol=PRIOR_SIGMA_REL_TOL,
            err_msg=f"{estimator}: {name} sigma / prior sigma (no secondary gyro)",
        )
    drift_dph = np.array(json.loads(summary_path.read_text())["drift_dph"]["estimate"])
    assert_allclose(
        drift_dph * DPH,
        _static_mean_radps(prepared.log),
        rtol=0,
        atol=STATIC_MEAN_TOL_RADPS,
        err_msg=f"{estimator}: final drift of the 145 s log vs the static-window mean (rad/s)",
    )
    # after the last camera frame the corrected rates of the static start average to ~0
    # (before it, the causal EKF still corrects with its prior bias)
    static = (result.t_gyro_s > prepared.log.camera.t_s[-1]) & (result.t_gyro_s < EUROC_STATIC_S)
    residual = result.omega_corrected_b_radps[static].mean(axis=0)
    assert_allclose(residual, 0.0, rtol=0, atol=STATIC_MEAN_TOL_RADPS, err_msg="rad/s")


# --- EuRoC ForOnlineAlignment: the ground-truth streams are usable ---------------------------


def test_euroc_ground_truth_attitude_usable(tmp_path):
    log_path = tmp_path / "online.mcap"
    assert main(["import", "euroc", str(ONLINE), "-o", str(log_path), "--quiet"]) == 0
    log = read_log(log_path)
    truth = log.truth
    # start at the first ground-truth sample, from the ground-truth attitude
    keep = log.primary.t_s >= truth.t_s[0]
    t_s = log.primary.t_s[keep]
    spec = dataclasses.replace(log.sensors, initial_q_nb_wxyz=quat_wxyz_from_matrix(truth.R_nb[0]))
    raw = dataclasses.replace(
        log, sensors=spec, primary=PrimaryGyro(t_s, log.primary.omega_b_radps[keep])
    )
    b_w = np.column_stack([np.interp(t_s, truth.t_s, truth.b_g_radps[:, i]) for i in range(3)])
    corrected = dataclasses.replace(raw, primary=PrimaryGyro(t_s, raw.primary.omega_b_radps - b_w))
    run = get_estimator("primaries-only")
    errors = {}
    for label, data in (("raw", raw), ("b_w corrected", corrected)):
        summary = summarize(run(data, None, RunConfig()), data, str(log_path))
        att = summary["attitude_error_deg"]
        assert att is not None, "no attitude error against ground truth"
        errors[label] = np.array([att[a]["max"] for a in ("north", "east", "down")])
    assert (errors["b_w corrected"] < GT_BIAS_CORRECTED_ATT_TOL_DEG).all(), errors
    assert errors["raw"].max() > RAW_ATT_MIN_ERROR_DEG, errors
