"""Textured scene at infinity: accuracy and covariance consistency."""

import numpy as np

from diacube.app import frontend_evaluation as evaluation
from diacube.app.frontend_evaluation import RenderedRun
from diacube.units import DEG

PERP_TOL_DEG = 0.01
"""Median error about the two axes perpendicular to the optical axis."""
AXIAL_TOL_DEG = 0.03
"""Median error about the optical axis."""
MAX_REJECTED_FRACTION = 0.05
"""Good frames rejected at most."""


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
