"""Degraded segments, a moving occluder and a real photograph as scene."""

import numpy as np
import pytest
from scipy import stats
from skimage import data as skdata

from diacube.app import frontend_evaluation as evaluation
from diacube.app.frontend_evaluation import render_and_run
from diacube.sim.camera_effects import CameraEffect
from diacube.sim.panorama import panorama_from_image
from diacube.units import DEG

OUTLIER_SIGMA = 5.0
"""No accepted measurement may be off by more than this many sigma."""
MAX_GOOD_REJECTED_FRACTION = 0.05
"""Good frames rejected at most."""
PERP_TOL_DEG = 0.01
AXIAL_TOL_DEG = 0.03

MAX_TWO_VIEW_FRACTION = 0.001
"""Frames of a pure-rotation log sent to the two-view test, at most."""
MAX_SIGMA = 4.0
"""No accepted measurement beyond this many sigma (NEES beyond the chi2(3) quantile of the
two-sided normal tail probability of MAX_SIGMA)."""
BLUR = (CameraEffect("motion_blur", 1.0, 14.0, 1.0),)
"""A long motion-blurred stretch (a 25 px directional blur in a random direction per
frame), as in the ``degraded`` scenario."""

DEGRADED = (
    CameraEffect("fog", 2.0, 3.5, 0.95),
    CameraEffect("lens_cap", 4.5, 6.0, 1.0),
    CameraEffect("motion_blur", 7.0, 8.5, 1.0),
    CameraEffect("low_texture", 9.5, 11.0, 0.97),
)


def _z_scores(rot, err) -> np.ndarray:
    sigma = np.sqrt(np.diagonal(rot.cov_c_rad2, axis1=1, axis2=2))
    return np.abs(err) / sigma


def _in_effect(t: np.ndarray, effects) -> np.ndarray:
    return np.any([(t >= e.t_start_s) & (t < e.t_end_s) for e in effects], axis=0)


def test_degraded_segments_gated() -> None:
    run = render_and_run(12.0, effects=DEGRADED)
    rot, err = run.rotations, run.errors_rad
    z = _z_scores(rot, err)[rot.accepted]
    assert z.max() <= OUTLIER_SIGMA, f"accepted measurement at {z.max():.1f} sigma"
    bad = _in_effect(rot.t_test_s, DEGRADED)
    good = ~bad
    rejected_good = np.mean(~rot.accepted[good])
    assert rejected_good <= MAX_GOOD_REJECTED_FRACTION, (
        f"{rejected_good:.0%} of good frames rejected: "
        f"{[r for r, g in zip(rot.reason, good, strict=True) if g and r]}"
    )
    cap = _in_effect(rot.t_test_s, DEGRADED[1:2])
    assert not rot.accepted[cap].any(), "a lens-cap frame was accepted"
    assert set(np.array(rot.reason)[cap]) <= {"few_tracks", "few_inliers", "low_confidence"}
    # The confidence of degraded frames is lower than of good frames.
    assert np.median(rot.confidence[bad]) < 0.5 * np.median(rot.confidence[good])


@pytest.mark.parametrize("fraction", [0.3])
def test_moving_occluder_keeps_accuracy(fraction: float) -> None:
    occ = (CameraEffect("occluder", 1.0, 8.0, fraction),)
    run = render_and_run(8.0, effects=occ)
    rot, err = run.rotations, run.errors_rad
    acc = rot.accepted & _in_effect(rot.t_test_s, occ)
    assert acc.sum() >= 0.5 * _in_effect(rot.t_test_s, occ).sum()
    assert np.median(np.abs(err[acc, :2])) <= PERP_TOL_DEG * DEG
    assert np.median(np.abs(err[acc, 2])) <= AXIAL_TOL_DEG * DEG
    assert _z_scores(rot, err)[acc].max() <= OUTLIER_SIGMA


def test_real_photograph_as_scene() -> None:
    photo = skdata.camera()  # 512 x 512 grey photograph shipped with scikit-image
    pano = panorama_from_image(photo, tiles_x=8, tiles_y=4)
    run = render_and_run(6.0, panorama=pano)
    rot, err = run.rotations, run.errors_rad
    acc = rot.accepted
    assert np.mean(~acc) <= MAX_GOOD_REJECTED_FRACTION, f"reasons {set(rot.reason)}"
    assert np.median(np.abs(err[acc, :2])) <= PERP_TOL_DEG * DEG
    assert np.median(np.abs(err[acc, 2])) <= AXIAL_TOL_DEG * DEG


def test_motion_blur_not_sent_to_two_view() -> None:
    """Blurred pure-rotation frames have noisy tracks, not parallax: none goes to the
    two-view test, and none is accepted beyond MAX_SIGMA."""
    run = render_and_run(15.0, effects=BLUR, seed=3)
    rot, err = run.rotations, run.errors_rad
    blurred = _in_effect(rot.t_test_s, BLUR)
    assert blurred.sum() >= 120
    tested = rot.components["two_view_tested"] > 0
    assert tested.mean() <= MAX_TWO_VIEW_FRACTION, (
        f"{tested.sum()} of {len(rot)} frames sent to the two-view test"
    )
    acc = rot.accepted
    nees = evaluation.nees(rot.subset(acc), err[acc])
    nees_max = stats.chi2.isf(2.0 * stats.norm.sf(MAX_SIGMA), 3)
    assert nees.max() <= nees_max, f"accepted measurement with NEES {nees.max():.1f}"
