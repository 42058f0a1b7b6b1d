"""Pure rotation: no bias about the optical axis, honest model selection, honest sigmas.

Two sources of frames: the simulator's `survey` scenario (diacube.sim) and a log written
here by an independent renderer (its own analytic scene, its own pinhole model with the
principal point at (W/2, H/2), its own attitude integration), stored in the documented log
format with `diacube.logs.writer` and read back with `diacube.logs.reader`.
"""

import functools
import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import stats

from diacube import metrics, so3
from diacube.app import frontend_evaluation as evaluation
from diacube.frames import rotation_interpolator
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import for_estimators, run_frontend
from diacube.logs.reader import read_log
from diacube.logs.writer import write_log
from diacube.sensors import SensorSpec
from diacube.sim.simulate import simulate_log
from diacube.streams import CameraFrames, CameraInfo, Log
from diacube.units import DEG

AXIAL_MEAN_TOL_DEG = 0.0003
"""|mean axial error| allowed in every rotation-size bin with MIN_BIN_SAMPLES or more, or
MEAN_SE_FACTOR standard errors of that mean if larger: measurements against one reference
share its error (about 0.0009 deg about the axis), so the standard error is taken over the
per-reference means of the bin, not over its measurements (:func:`_bin_mean_se`)."""
MEAN_SE_FACTOR = 3.0
AXIAL_SD_TOL_DEG = 0.002
"""Spread (standard deviation) of the axial error allowed in every such bin."""
ROTATION_BINS_DEG = (0.0, 1.0, 3.0, 5.0, 8.0, 12.0, 20.0)
"""Bins of the rotation perpendicular to the optical axis, deg."""
MIN_BIN_SAMPLES = 40
MAX_SIGMA = 4.0
"""No accepted measurement beyond this many sigma (NEES beyond the chi2(3) quantile of the
two-sided normal tail probability of MAX_SIGMA), against the covariance of its whole error:
its own ``C`` plus its reference's shared error ``S`` (``pipeline.for_estimators``), which
``C`` leaves out by design (docs/frontend.md, "Shared reference error")."""
MAX_TWO_VIEW_FRACTION = 0.001
"""Frames of a pure-rotation log sent to the two-view test, at most."""
SURVEY_S = 87.0
"""One period of the `survey` profile (every rotation it makes)."""

_NEES_MAX = float(stats.chi2.isf(2.0 * stats.norm.sf(MAX_SIGMA), 3))


def _bin_mean_se(errors: np.ndarray, t_ref_s: np.ndarray) -> float:
    """Standard error of ``errors.mean()`` when the errors against one reference share its
    error: the mean is ``sum_r w_r m_r`` over the per-reference means ``m_r`` with weights
    ``w_r = n_r / n``, so ``SE = sd(m_r) sqrt(sum_r w_r^2)`` (``sd / sqrt(R)`` for equal
    counts). A bin is often dominated by a few references (the holds at a turn's end: in
    the survey's 8-12 deg bin 2 of 28 references hold half the measurements, ``1 /
    sum w^2`` = 7.6), which ``sd / sqrt(R)`` ignores (docs/frontend.md, "Pure rotation")."""
    refs, counts = np.unique(t_ref_s, return_counts=True)
    if len(refs) < 2:
        return float("inf")
    per_ref = np.array([errors[t_ref_s == r].mean() for r in refs])
    w = counts / counts.sum()
    return float(per_ref.std(ddof=1) * np.sqrt(np.sum(w**2)))


def _axial_by_bin(errors_rad: np.ndarray, expected_rad: np.ndarray, t_ref_s: np.ndarray):
    """Per populated bin of perpendicular rotation: (lo, hi, n, mean, sd, tolerance), deg."""
    perp_deg = np.linalg.norm(expected_rad[:, :2], axis=1) / DEG
    out = []
    for lo, hi in itertools.pairwise(ROTATION_BINS_DEG):
        m = (perp_deg >= lo) & (perp_deg < hi)
        if m.sum() >= MIN_BIN_SAMPLES:
            e = errors_rad[m, 2] / DEG
            tol = max(AXIAL_MEAN_TOL_DEG, MEAN_SE_FACTOR * _bin_mean_se(e, t_ref_s[m]))
            out.append((lo, hi, int(m.sum()), float(e.mean()), float(e.std()), tol))
    return out


def _assert_axial_unbiased(rot, expected: np.ndarray, err: np.ndarray) -> None:
    acc = rot.accepted
    bins = _axial_by_bin(err[acc], expected[acc], rot.t_ref_s[acc])
    assert len(bins) >= 4, f"too few populated bins: {bins}"
    for lo, hi, n, mean, sd, tol in bins:
        where = f"perpendicular rotation [{lo}, {hi}) deg, {n} measurements"
        assert abs(mean) < tol, f"{where}: mean axial error {mean:+.5f} deg (tol {tol:.5f})"
        assert sd < AXIAL_SD_TOL_DEG, f"{where}: axial spread {sd:.5f} deg"


FALSE_BIAS_RATE_MAX = 0.01
"""Fraction of unbiased draws that a bin's tolerance may call biased (3 standard errors:
0.27 % for a normal mean)."""
SHARED_AXIAL_SD_DEG = 0.00076
"""Per-reference axial error of the survey (seed 2718, sd of its 28 references' means)."""
OWN_AXIAL_SD_DEG = 0.00087
"""Axial error of one measurement about its reference's mean (the same run)."""
SURVEY_BIN_COUNTS = (38, 27, 4, 4, 4, 4, *(3,) * 9, *(2,) * 13)
"""Measurements per reference in the survey's 8-12 deg bin (seed 2718)."""


def test_bin_tolerance_holds_its_false_bias_rate_with_unequal_references() -> None:
    """Unbiased errors (a shared error per reference plus each measurement's own) with the
    survey bin's unequal counts per reference: 3 standard errors of :func:`_bin_mean_se`
    exceed the bin's mean in at most FALSE_BIAS_RATE_MAX of the draws (``sd / sqrt(R)``
    over the references: 7 %)."""
    rng = np.random.default_rng(11)
    counts = np.array(SURVEY_BIN_COUNTS)
    t_ref = np.repeat(np.arange(len(counts), dtype=float), counts)
    draws = 2000
    flagged = 0
    for _ in range(draws):
        shared = rng.normal(0.0, SHARED_AXIAL_SD_DEG, len(counts))[t_ref.astype(int)]
        e = shared + rng.normal(0.0, OWN_AXIAL_SD_DEG, len(t_ref))
        flagged += abs(e.mean()) >= MEAN_SE_FACTOR * _bin_mean_se(e, t_ref)
    assert flagged / draws <= FALSE_BIAS_RATE_MAX, f"{flagged} of {draws} unbiased bins flagged"


@pytest.fixture(scope="module")
def survey_run():
    log = simulate_log("survey", SURVEY_S, seed=2718, progress=False)
    rot = run_frontend(log.camera, FrontendConfig(), progress=False)
    expected = evaluation.expected_from_truth(rot, log)
    return rot, expected, evaluation.rotation_errors(rot, expected)


@pytest.mark.slow
def test_survey_axial_error_unbiased_at_every_rotation_size(survey_run) -> None:
    rot, expected, err = survey_run
    assert rot.accepted.all(), f"rejected: {set(rot.reason)}"
    _assert_axial_unbiased(rot, expected, err)


@pytest.mark.slow
def test_survey_model_selection_and_tails(survey_run) -> None:
    rot, _, err = survey_run
    _assert_pure_rotation_honest(rot, err)


def _assert_pure_rotation_honest(rot, err: np.ndarray) -> None:
    tested = rot.components["two_view_tested"]
    assert tested.mean() < MAX_TWO_VIEW_FRACTION, (
        f"{int(tested.sum())} of {len(rot)} pure-rotation frames sent to the two-view test"
    )
    acc = rot.accepted
    handed = for_estimators(rot, FrontendConfig())
    cov = handed.own_cov_c_rad2 + handed.shared_cov_c_rad2
    nees = metrics.nees(err[acc], cov[acc])
    assert nees.max() <= _NEES_MAX, (
        f"accepted measurement at NEES {nees.max():.1f} (> {_NEES_MAX:.1f}, {MAX_SIGMA} sigma)"
    )


# --- an independent writer of the documented format -------------------------------------

_W, _H, _F = 640, 480, 500.0
_FOCAL_ERROR = 0.003
_RATE_HZ = 10.0


def _scene(directions: np.ndarray, seed: int) -> np.ndarray:
    """Grey level of unit directions (..., 3): a sum of sharpened plane waves over the
    sphere (periods 0.6 to 20 deg), independent of the simulator's panorama."""
    rng = np.random.default_rng(seed)
    n = 48
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    periods_rad = np.radians(np.exp(rng.uniform(np.log(0.6), np.log(20.0), n)))
    phases = rng.uniform(0, 2 * np.pi, n)
    amps = (periods_rad / periods_rad.max()) ** 0.3
    s = np.zeros(directions.shape[:-1], np.float32)
    for a, p, ph, g in zip(axes, periods_rad, phases, amps, strict=True):
        s += np.float32(g) * np.cos(directions @ a.astype(np.float32) * (2 * np.pi / p) + ph)
    s /= s.std()
    return np.clip(128.0 + 45.0 * np.tanh(1.5 * s), 0, 255).astype(np.float32)


@functools.lru_cache(maxsize=2)
def _cube_faces(seed: int, size: int = 512) -> np.ndarray:
    """The scene on the 6 faces of a cube map (6, size, size): face k looks along
    +-x, +-y, +-z; pixel centres at (i + 0.5) / size."""
    t = (np.arange(size, dtype=np.float32) + 0.5) / size * 2 - 1
    a, b = np.meshgrid(t, t)
    one = np.ones_like(a)
    faces = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            d = np.empty((size, size, 3), np.float32)
            u, v = (axis + 1) % 3, (axis + 2) % 3
            d[..., axis], d[..., u], d[..., v] = sign * one, a, b
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            faces.append(_scene(d, seed))
    return np.stack(faces)


def _sample_cube(faces: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Bilinear samples of a cube map along unit directions d (H, W, 3)."""
    size = faces.shape[1]
    out = np.zeros(d.shape[:-1], np.float32)
    major = np.argmax(np.abs(d), axis=-1)
    for axis in range(3):
        for k, sign in enumerate((1.0, -1.0)):
            m = (major == axis) & (np.sign(d[..., axis]) == sign)
            u, v = (axis + 1) % 3, (axis + 2) % 3
            if not m.any():
                continue
            dm = d[m]
            a = dm[:, u] / np.abs(dm[:, axis])
            b = dm[:, v] / np.abs(dm[:, axis])
            # Maps as (rows, 1024) images: cv2.remap takes fewer than 32767 columns.
            n, cols = len(a), 1024
            pad = -n % cols
            x = np.pad((a + 1) / 2 * size - 0.5, (0, pad)).astype(np.float32).reshape(-1, cols)
            y = np.pad((b + 1) / 2 * size - 0.5, (0, pad)).astype(np.float32).reshape(-1, cols)
            face = faces[2 * axis + k]
            samples = cv2.remap(face, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            out[m] = samples.ravel()[:n]
    return out


def _attitudes(t_s: np.ndarray) -> np.ndarray:
    """Continuous rotation, up to about 10 deg/s about a slowly turning axis, integrated at
    1 kHz with exact exponential steps: R_nc at t_s."""
    dt = 1e-3
    t_fine = np.arange(0.0, t_s[-1] + dt, dt)
    w = (
        np.radians(10.0)
        * np.stack(
            [np.sin(0.31 * t_fine), np.cos(0.23 * t_fine), 0.6 * np.sin(0.17 * t_fine + 1.0)], 1
        )
        / np.sqrt(1.36)
    )
    R = np.empty((len(t_fine), 3, 3))
    R[0] = so3.exp_one(np.array([0.3, -0.2, 1.0]))
    for k in range(1, len(t_fine)):
        R[k] = R[k - 1] @ so3.exp_one(w[k - 1] * dt)
    return rotation_interpolator(t_fine, R)(t_s)


def _independent_log(path: Path, duration_s: float, seed: int) -> tuple[Log, np.ndarray]:
    t = np.arange(0.0, duration_s, 1.0 / _RATE_HZ)
    R_nc = _attitudes(t)
    faces = _cube_faces(seed)
    K = np.array([[_F, 0, _W / 2], [0, _F, _H / 2], [0, 0, 1.0]])
    f_true = _F / (1 + _FOCAL_ERROR)
    u, v = np.meshgrid(np.arange(_W, dtype=np.float32), np.arange(_H, dtype=np.float32))
    rays = np.stack([(u - _W / 2) / f_true, (v - _H / 2) / f_true, np.ones_like(u)], -1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rng = np.random.default_rng(seed)
    data = []
    for R in R_nc:
        img = _sample_cube(faces, rays @ R.T.astype(np.float32))
        img += rng.normal(0.0, 2.0, img.shape).astype(np.float32)
        img8 = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        data.append(cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
    camera = CameraFrames(t, tuple(data), ("jpeg",) * len(t), CameraInfo(_W, _H, K))
    write_log(path, Log(sensors=SensorSpec(), camera=camera))
    return read_log(path), R_nc


@pytest.fixture(scope="module")
def independent_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("independent") / "pure_rotation.mcap"
    log, R_nc = _independent_log(path, 100.0, seed=7)
    rot = run_frontend(log.camera, FrontendConfig(), progress=False)
    index = {round(t * _RATE_HZ): k for k, t in enumerate(log.camera.t_s)}
    i_ref = np.array([index[round(t * _RATE_HZ)] for t in rot.t_ref_s])
    i_test = np.array([index[round(t * _RATE_HZ)] for t in rot.t_test_s])
    theta = so3.log(np.swapaxes(R_nc[i_ref], -1, -2) @ R_nc[i_test])
    expected = theta / np.array([1 + _FOCAL_ERROR, 1 + _FOCAL_ERROR, 1.0])
    return rot, expected, rot.theta_meas_c - expected


@pytest.mark.slow
def test_independent_log_pure_rotation_honest(independent_run) -> None:
    rot, _expected, err = independent_run
    assert rot.accepted.mean() > 0.99, f"rejected: {set(rot.reason)}"
    _assert_pure_rotation_honest(rot, err)
    _lo, hi = evaluation.nees_interval(int(rot.accepted.sum()))
    nees = evaluation.nees(rot.subset(rot.accepted), err[rot.accepted])
    assert nees.sum() <= hi, f"NEES mean {nees.mean():.2f}: sigmas too small"


@pytest.mark.slow
def test_independent_log_axial_unbiased(independent_run) -> None:
    rot, expected, err = independent_run
    _assert_axial_unbiased(rot, expected, err)


CUBE_SAMPLE_TOL_DN = 6.0
"""RMS difference between cube-map samples and the analytic scene (bilinear interpolation
of 0.1-0.2 deg texels against 0.6 deg finest periods)."""


def test_independent_renderer_samples_its_scene() -> None:
    """The independent renderer's cube map returns its analytic scene in every direction,
    across face edges included (so its frames are views of one scene)."""
    rng = np.random.default_rng(3)
    d = rng.normal(size=(1, 4000, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    sampled = _sample_cube(_cube_faces(7), d)
    rms = float(np.sqrt(np.mean((sampled - _scene(d, 7)) ** 2)))
    assert rms < CUBE_SAMPLE_TOL_DN, f"cube map vs scene: {rms:.2f} DN rms"
