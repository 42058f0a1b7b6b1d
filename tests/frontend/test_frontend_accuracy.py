"""Textured scene at infinity: accuracy and covariance consistency."""

import cv2
import numpy as np
import pytest

from diacube.app import frontend_evaluation as evaluation
from diacube.app.frontend_evaluation import RenderedRun
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import run_frontend
from diacube.sensors import SensorSpec
from diacube.units import DEG

PERP_TOL_DEG = 0.01
"""Median error about the two axes perpendicular to the optical axis."""
AXIAL_TOL_DEG = 0.03
"""Median error about the optical axis."""
MAX_REJECTED_FRACTION = 0.05
"""Good frames rejected at most."""
ZOOMED_SIGMA_GROWTH_TOL = 0.03
"""On the zoomed registration grid (``register_zoom = 0.01``, the default) the median
residual 1-sigma of the frames registered beyond REGISTERED_DEG exceeds that of the
reference's own grid by at most this fraction (measured +0.4 %; +9 % without the
window-moment correction, tracking.window_moments)."""
REGISTERED_DEG = 4.0
"""On the reference's own grid (``REFERENCE_GRID``) frames beyond this rotation are tracked
on the registered image (its ``register_angle_deg``), the others on the raw image."""
REFERENCE_GRID = FrontendConfig(register_zoom=0.0, register_angle_deg=REGISTERED_DEG)
"""The defaults before the zoom: the reference's own grid, with its registration-pull term."""


def test_textured_scene_accuracy(textured_sequence: RenderedRun) -> None:
    rot, err = textured_sequence.rotations, textured_sequence.errors_rad
    acc = rot.accepted
    assert np.mean(~acc) <= MAX_REJECTED_FRACTION, f"rejected: {set(rot.reason)}"
    perp = np.median(np.abs(err[acc, :2])) / DEG
    axial = np.median(np.abs(err[acc, 2])) / DEG
    assert perp <= PERP_TOL_DEG, f"perpendicular median {perp:.4f} deg > {PERP_TOL_DEG}"
    assert axial <= AXIAL_TOL_DEG, f"axial median {axial:.4f} deg > {AXIAL_TOL_DEG}"
    # The reference changes during the sequence (rotation beyond a quarter of the FOV) and
    # every measurement refers to an earlier frame.
    assert len(np.unique(rot.t_ref_s)) >= 3
    assert np.all(rot.t_ref_s < rot.t_test_s)
    angles = np.linalg.norm(rot.theta_meas_c, axis=1)
    hfov = 2 * np.arctan(320 / 500)
    assert angles.max() < 0.25 * hfov + 3 * DEG


def test_textured_scene_covariance_consistent(textured_sequence: RenderedRun) -> None:
    rot, err = textured_sequence.rotations, textured_sequence.errors_rad
    acc = rot.accepted
    nees = evaluation.nees(rot.subset(acc), err[acc])
    lo, hi = evaluation.nees_interval(int(acc.sum()))
    assert lo <= nees.sum() <= hi, (
        f"NEES sum {nees.sum():.0f} outside the chi2 95 % interval [{lo:.0f}, {hi:.0f}] "
        f"(mean {nees.mean():.2f})"
    )
    assert np.all(np.linalg.eigvalsh(rot.cov_c_rad2) > 0)
    assert np.all((rot.confidence >= 0) & (rot.confidence <= 1))


@pytest.fixture(scope="module")
def reference_grid_run(textured_sequence: RenderedRun):
    """The same frames on the reference's own grid, and the errors against truth."""
    cv2.setNumThreads(1)
    rot = run_frontend(textured_sequence.camera, REFERENCE_GRID, progress=False)
    expected = evaluation.expected_theta_meas(
        rot, textured_sequence.attitude_at, SensorSpec().R_bc, evaluation.RENDER_FOCAL_ERROR
    )
    return rot, evaluation.rotation_errors(rot, expected)


def _registered(rot) -> np.ndarray:
    return np.linalg.norm(rot.theta_meas_c, axis=1) >= REGISTERED_DEG * DEG


def test_reference_grid_covariance_consistent(reference_grid_run) -> None:
    """The option ``register_zoom = 0``: its registration-pull term keeps its covariance
    consistent (docs/frontend.md, "Registration pull")."""
    rot, err = reference_grid_run
    acc = rot.accepted
    assert np.mean(~acc) <= MAX_REJECTED_FRACTION, f"rejected: {set(rot.reason)}"
    assert (_registered(rot) & acc).sum() > 0.5 * acc.sum()
    nees = evaluation.nees(rot.subset(acc), err[acc])
    lo, hi = evaluation.nees_interval(int(acc.sum()))
    assert lo <= nees.sum() <= hi, (
        f"NEES sum {nees.sum():.0f} outside the chi2 95 % interval [{lo:.0f}, {hi:.0f}] "
        f"(mean {nees.mean():.2f})"
    )


def test_zoomed_grid_residuals_as_small_as_on_the_reference_grid(
    textured_sequence: RenderedRun, reference_grid_run
) -> None:
    """KLT on the zoomed grid matches a pattern scaled by 1.01: the window-moment correction
    takes out the track error that makes (it grew the residuals by 9 %)."""
    sigmas = []
    for rot in (reference_grid_run[0], textured_sequence.rotations):
        use = rot.accepted & _registered(rot)
        sigmas.append(float(np.median(rot.components["sigma_px"][use])))
    assert sigmas[1] <= (1.0 + ZOOMED_SIGMA_GROWTH_TOL) * sigmas[0], f"median sigma px {sigmas}"
