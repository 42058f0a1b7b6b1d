"""Registered tracking and the predicted rotation (frontend/warp.py, "Registration grid";
docs/frontend.md): on the reference's own grid (``register_zoom = 0``) KLT pulls the measured
rotation towards the prediction; on the zoomed grid (``register_zoom = 0.01``, the default) it
does not.

Rendered pairs (real renderer, JPEG, sensor noise) 5-8 deg apart, so the test image is
registered with the prediction before KLT. The same pair is measured with the prediction
off by +delta and -delta about each camera axis; the measured rotation moves by
``pull * 2 delta``. On the reference's own grid the pull was 2.5-3 % (0.025-0.030), and on
the vehicle's sway the constant-rate prediction is off in proportion to the sway angle, which
made a +170 ppm scale-factor error (docs/estimator_consistency.md §19). Sub-pixel rotations
(a staring carrier) tracked on the raw image read short for the same reason (every track
pulled towards a whole-pixel displacement together).
"""

import cv2
import numpy as np
import pytest

from diacube import so3
from diacube.frontend.bearings import CameraModel
from diacube.frontend.config import FrontendConfig
from diacube.frontend.photometry import normalize_image
from diacube.frontend.pipeline import Frontend, decode
from diacube.frontend.tracking import detect_corners, track, window_moments
from diacube.sensors import SensorSpec
from diacube.sim.camera import render_camera
from diacube.units import DEG

PULL_TOL = 0.01
"""Largest mean pull of the measured rotation towards the prediction (fraction of the
prediction's error), per axis: measured 0.001 / 0.000 / -0.006 on the zoomed grid, against
0.027 / 0.030 / 0.035 on the reference's own grid."""
PULL_ZERO_GRID_MIN = 0.015
"""On the reference's own grid (``register_zoom = 0``) the pull is at least this: the check
can tell the two apart."""
DELTA_DEG = 0.03
"""Prediction error, deg (about 0.3 px at the 550 px focal)."""
FOCAL_ERROR = 0.005
ROTATIONS_C_DEG = (
    (5.0, 1.0, 0.5),
    (-1.5, 6.0, -1.0),
    (3.0, -4.0, 2.0),
    (-4.5, -3.0, -3.0),
    (0.5, 2.0, 7.0),
    (-6.0, 1.0, 2.5),
)
"""Test-camera rotations from the reference, camera axes, deg (all beyond the 4 deg of
``REFERENCE_GRID``'s ``register_angle_deg``)."""


OFF_PREDICTION_DEG = 0.3
"""A prediction this far off (about 3 px, below the 0.5 deg of ``refine_angle_deg``):
the registration-pull term of the reference's own grid, ``registration_pull`` times it,
0.0015 deg per axis, is several times the least-squares sigma (0.0005-0.001 deg)."""
COV_RATIO_TOL = 0.25
"""On the zoomed grid, a registered frame's covariance with the prediction
OFF_PREDICTION_DEG off is that with the exact prediction within this (trace ratio - 1): the
pull is gone, and so is the term that covered it."""

SCALE_MISMATCH = 0.02
"""Scale of the pattern KLT tracks against the reference's (both signs are checked)."""
MOMENT_RESIDUAL_FRACTION = 0.5
"""KLT's track error on a pattern scaled by ``1 + SCALE_MISMATCH`` (RMS over the reference's
corners), less the predicted ``-SCALE_MISMATCH m`` (tracking.window_moments), is at most
this fraction of the error itself (measured 0.37 at +-0.02, 0.58 at 0.01)."""


SMALL_ROTATIONS_C_DEG = (
    (0.03, 0.01, 0.0),
    (-0.01, 0.04, 0.0),
    (0.02, -0.03, 0.01),
    (0.04, 0.02, -0.02),
    (-0.03, -0.02, 0.03),
    (0.01, -0.04, 0.0),
)
"""Sub-pixel rotations of a staring carrier (0.1-0.4 px perpendicular to the axis)."""
SMALL_SCALE_TOL = 0.01
"""Largest relative error of the measured perpendicular rotation on those, registered on the
zoomed grid (measured +0.2 %; on the raw image, ``REFERENCE_GRID`` below its
``register_angle_deg``, -2.3 % here and -3 to -5 % on the rendered stare logs)."""
SMALL_SCALE_RAW_MIN = 0.015
"""On the raw image the sub-pixel rotations read at least this much short."""


@pytest.fixture(scope="module")
def pairs():
    """The rendered frames (reference first) and the rotations the nominal camera sees."""
    sensors = SensorSpec()
    R_bc = np.asarray(sensors.R_bc)
    R_nc0 = so3.exp(np.array([0.2, -0.4, 0.9])) @ R_bc
    theta_c = np.radians(np.vstack([np.zeros(3), ROTATIONS_C_DEG, SMALL_ROTATIONS_C_DEG]))

    def attitude_at(t_s):
        k = np.rint(np.asarray(t_s)).astype(int).clip(0, len(theta_c) - 1)
        return R_nc0 @ so3.exp(theta_c[k]) @ R_bc.T

    frames = render_camera(
        np.arange(len(theta_c), dtype=float), attitude_at, sensors, FOCAL_ERROR, (), seed=3,
        exposure_s=0.0, jobs=1,
    )  # fmt: skip
    scale = np.array([1.0 + FOCAL_ERROR, 1.0 + FOCAL_ERROR, 1.0])
    return frames, [so3.exp(th / scale) for th in theta_c[1:]]


def _measure(pairs, config: FrontendConfig, frames_k, offset_rad: np.ndarray) -> list:
    """theta_meas of frames ``frames_k`` against frame 0, the prediction off by
    ``offset_rad`` (camera axes) from the true rotation."""
    cv2.setNumThreads(1)
    frames, expected = pairs
    fe = Frontend(CameraModel.from_info(frames.info), config)
    fe.process(0, 0.0, decode(frames.data[0]))
    out = []
    for k in frames_k:
        img = decode(frames.data[k])
        R_pred = expected[k - 1] @ so3.exp_one(offset_rad)
        fe.rng = np.random.default_rng(k)
        norm = fe.grid.match(fe.reference.grid_values, img, R_pred)
        fit, b_ref, b_test, _ = fe._track_and_fit(norm, R_pred)
        out.append(fe._select_model(fit, b_ref, b_test)[1])
    return out


def _pull(pairs, config: FrontendConfig) -> np.ndarray:
    """Mean pull per camera axis over the large rotations (module docstring)."""
    ks = range(1, 1 + len(ROTATIONS_C_DEG))
    pull = []
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = DELTA_DEG * DEG
        plus, minus = _measure(pairs, config, ks, d), _measure(pairs, config, ks, -d)
        diff = np.array(plus)[:, axis] - np.array(minus)[:, axis]
        pull.append(diff.mean() / (2 * d[axis]))
    return np.array(pull)


def _small_scale(pairs, config: FrontendConfig) -> float:
    """Relative error of the measured perpendicular rotation over the sub-pixel rotations,
    ``sum theta_meas . theta_true / sum |theta_true|^2 - 1`` (x, y)."""
    n = len(ROTATIONS_C_DEG)
    ks = range(1 + n, 1 + n + len(SMALL_ROTATIONS_C_DEG))
    meas = np.array(_measure(pairs, config, ks, np.zeros(3)))[:, :2]
    true = np.array([so3.log_one(pairs[1][k - 1]) for k in ks])[:, :2]
    return float(np.sum(meas * true) / np.sum(true * true) - 1.0)


ZOOMED = FrontendConfig()
"""The zoomed registration grid on every frame (the default, docs/frontend.md)."""
REFERENCE_GRID = FrontendConfig(register_zoom=0.0, register_angle_deg=4.0)
"""The reference's own grid beyond 4 deg, the raw image below (the defaults before the
zoom)."""


def test_zoomed_grid_tracks_not_pulled_towards_prediction(pairs) -> None:
    pull = _pull(pairs, ZOOMED)
    assert np.all(np.abs(pull) <= PULL_TOL), f"pull towards the prediction {pull} > {PULL_TOL}"


def test_reference_grid_registration_is_pulled(pairs) -> None:
    """The reference's own grid: the same pairs show the pull (the cause of the vehicle s_x
    bias)."""
    pull = _pull(pairs, REFERENCE_GRID)
    assert np.all(pull >= PULL_ZERO_GRID_MIN), f"pull {pull} < {PULL_ZERO_GRID_MIN}"


def test_zoomed_grid_reads_sub_pixel_rotations_full_size(pairs) -> None:
    scale = _small_scale(pairs, ZOOMED)
    assert abs(scale) <= SMALL_SCALE_TOL, f"sub-pixel rotations read {scale:+.4f} off"


def test_raw_image_reads_sub_pixel_rotations_short(pairs) -> None:
    """Tracked on the raw image (``REFERENCE_GRID`` below 4 deg), the same rotations read
    short."""
    scale = _small_scale(pairs, REFERENCE_GRID)
    assert scale <= -SMALL_SCALE_RAW_MIN, f"raw image reads {scale:+.4f}"


def _covariance_trace(pairs, config: FrontendConfig, offset_rad: np.ndarray) -> np.ndarray:
    """Trace (rad^2) of the rotation-model covariance of each large rotation, the tracks
    registered with a prediction ``offset_rad`` off (camera axes), as ``Frontend._measure``
    forms it before the confidence."""
    cv2.setNumThreads(1)
    frames, expected = pairs
    fe = Frontend(CameraModel.from_info(frames.info), config)
    fe.process(0, 0.0, decode(frames.data[0]))
    out = []
    for k in range(1, 1 + len(ROTATIONS_C_DEG)):
        R_pred = expected[k - 1] @ so3.exp_one(offset_rad)
        fe.rng = np.random.default_rng(k)
        norm = fe.grid.match(fe.reference.grid_values, decode(frames.data[k]), R_pred)
        fit, b_ref, b_test, _ = fe._track_and_fit(norm, R_pred)
        R, _, cov_ls, *_ = fe._select_model(fit, b_ref, b_test)
        out.append(np.trace(fe._registered_covariance(cov_ls, R_pred, R)))
    return np.array(out)


@pytest.mark.parametrize(
    ("config", "off_prediction_counts"), [(ZOOMED, False), (REFERENCE_GRID, True)]
)
def test_registered_covariance_counts_the_pull_only_where_there_is_one(
    pairs, config: FrontendConfig, off_prediction_counts: bool
) -> None:
    """The zoomed grid: the prediction's error moves neither the rotation (the tests above)
    nor its covariance. The reference's own grid: the pull term grows with it."""
    off = np.radians(OFF_PREDICTION_DEG) * np.array([0.6, -0.8, 0.0])
    ratio = _covariance_trace(pairs, config, off) / _covariance_trace(pairs, config, np.zeros(3))
    if off_prediction_counts:
        assert np.all(ratio > 1.0 + COV_RATIO_TOL), f"covariance trace ratios {ratio}"
    else:
        assert np.all(np.abs(ratio - 1.0) <= COV_RATIO_TOL), f"covariance trace ratios {ratio}"


@pytest.mark.parametrize("scale_mismatch", [SCALE_MISMATCH, -SCALE_MISMATCH])
def test_window_moments_predict_the_scale_mismatch_error(pairs, scale_mismatch: float) -> None:
    """KLT from the reference into the reference scaled by ``s = 1 + e`` about the principal
    point (what the zoomed grid does): the track mapped back is off by ``-e m``."""
    frames, _ = pairs
    cv2.setNumThreads(1)
    img = normalize_image(decode(frames.data[0]))
    config = FrontendConfig()
    pts = detect_corners(cv2.pyrDown(img), config)
    c = CameraModel.from_info(frames.info).K[:2, 2]
    s = 1.0 + scale_mismatch
    A = np.array([[s, 0.0, (1.0 - s) * c[0]], [0.0, s, (1.0 - s) * c[1]]])
    h, w = img.shape
    scaled = cv2.warpAffine(img, A, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    q, ok = track(img, scaled, pts, config, pts_init=(c + (pts - c) / s).astype(np.float32))
    assert ok.mean() > 0.9
    err = (c + s * (q - c) - pts)[ok]
    left = err + scale_mismatch * window_moments(img, pts, config.klt_window_px)[ok]
    rms, rms_left = np.sqrt(np.mean(err**2)), np.sqrt(np.mean(left**2))
    assert rms_left <= MOMENT_RESIDUAL_FRACTION * rms, f"RMS {rms:.4f} -> {rms_left:.4f} px"


MOMENT_TOL_PX = 0.3
"""Window moment of a synthetic corner against the corner's offset from the window centre."""


def test_window_moments_of_a_corner_and_a_flat_window() -> None:
    """A bright quadrant whose corner sits at (+1.5, -1.5) px from the window centre: its two
    edges carry the gradient energy, so ``m`` is about that offset; a flat window has none."""
    img = np.full((64, 64), 60, np.uint8)
    centre = np.array([[31.0, 32.0]], np.float32)
    img[31:, 33:] = 200  # edges between columns 32 | 33 and rows 30 | 31
    m = window_moments(img, centre, 11)[0]
    assert np.allclose(m, [1.5, -1.5], atol=MOMENT_TOL_PX), f"m = {m}"
    flat = np.full((64, 64), 60, np.uint8)
    assert np.all(window_moments(flat, centre, 11) == 0.0)
