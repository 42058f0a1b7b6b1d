"""The estimator contract (diacube.estimator_base): all nine registered estimators, one log.

Every estimator returns the same result fields with the same shapes, counts its camera
measurements with the same reason names, and names its unobservable terms by the same rule
(:func:`diacube.results.unobservable_terms` of what it estimates and the sensors it used).
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from diacube.app.config import RunConfig
from diacube.app.registry import ESTIMATORS, get_estimator
from diacube.estimator_base import (
    CAMERA_NOT_USED,
    FRONTEND_REJECTED,
    OUTSIDE_PRIMARY_SPAN,
    REFERENCE_NOT_BEFORE_TEST,
    REJECTION_REASONS,
)
from diacube.relative_rotations import RelativeRotations
from diacube.results import ESTIMABLE_TERMS, EstimationResult, KeyframeStates, unobservable_terms
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

DURATION_S = 8.0
"""Simulated log length, s (short: nine estimators run on it)."""
SEED = 3
IDENTITY_TOL = 1e-12
"""Start attitude vs identity when the log states none (dimensionless, rounding only)."""
FRONTEND_REASON = "low_confidence"
"""A rejection reason of the frontend's own vocabulary, passed through unchanged."""
NO_SECONDARY = frozenset({"primaries-only", "camera-primaries"})
"""Estimators that never apply the delta constraint."""
NO_CAMERA = frozenset({"primaries-only", "diacube-only"})
"""Estimators that never use the camera."""


def _with_bad_measurements(rot: RelativeRotations, t_end_s: float) -> RelativeRotations:
    """``rot`` plus one of each kind of bad measurement, at the end."""
    n = 4
    t_ref = np.array([1.0, 2.0, t_end_s - 0.5, 3.0])
    t_test = np.array([1.5, 2.5, t_end_s + 1.0, 3.0])
    accepted = np.array([False, False, True, True])
    return RelativeRotations(
        t_ref_s=np.concatenate([rot.t_ref_s, t_ref]),
        t_test_s=np.concatenate([rot.t_test_s, t_test]),
        theta_meas_c=np.concatenate([rot.theta_meas_c, np.zeros((n, 3))]),
        cov_c_rad2=np.concatenate([rot.cov_c_rad2, rot.cov_c_rad2[:n]]),
        confidence=np.concatenate([rot.confidence, np.zeros(n)]),
        accepted=np.concatenate([rot.accepted, accepted]),
        reason=rot.reason + (FRONTEND_REASON, "", "", ""),
    )


@pytest.fixture(scope="module")
def case():
    log = simulate_log("survey", DURATION_S, SEED, images=False, progress=False)
    good = truth_fed_rotations(log, SEED)
    rotations = _with_bad_measurements(good, float(log.primary.t_s[-1]))
    results = {name: get_estimator(name)(log, rotations, RunConfig()) for name in ESTIMATORS}
    return log, good, rotations, results


def test_every_estimator_returns_the_same_fields(case):
    log, _, _, results = case
    n = len(log.primary.t_s)
    for name, result in results.items():
        assert isinstance(result, EstimationResult) and result.estimator == name
        assert isinstance(result.keyframes, KeyframeStates), name
        assert result.causal is None or isinstance(result.causal, KeyframeStates), name
        assert_array_equal(result.t_gyro_s, log.primary.t_s, err_msg=name)
        assert result.omega_corrected_b_radps.shape == (n, 3), name
        assert result.omega_fused_b_radps.shape == (n, 3), name
        assert result.R_nb_gyro.shape == (n, 3, 3), name
        assert result.runtime_s > 0.0, name
        k = result.keyframes
        assert k.t_s[0] == log.primary.t_s[0] and k.t_s[-1] == log.primary.t_s[-1], name
        assert np.all(np.isfinite(k.P_att_rad2)), name
    assert results["batch"].causal is None
    assert all(results[name].causal is not None for name in ESTIMATORS if name != "batch")


def test_every_estimator_counts_camera_measurements_with_the_same_reasons(case):
    _, good, rotations, results = case
    for name, result in results.items():
        cam = result.camera
        assert cam.measurements == len(rotations), name
        assert cam.accepted + cam.rejected == cam.measurements, name
        assert sum(cam.rejected_by_reason.values()) == cam.rejected, name
        assert set(cam.rejected_by_reason) <= set(REJECTION_REASONS) | {FRONTEND_REASON}, name
        if name in NO_CAMERA:
            assert cam.rejected_by_reason == {CAMERA_NOT_USED: len(rotations)}, name
            continue
        assert cam.rejected_by_reason[FRONTEND_REASON] == 1, name
        assert cam.rejected_by_reason[FRONTEND_REJECTED] == 1, name
        assert cam.rejected_by_reason[OUTSIDE_PRIMARY_SPAN] == 1, name
        assert cam.rejected_by_reason[REFERENCE_NOT_BEFORE_TEST] == 1, name
        assert 0 < cam.accepted <= len(good), name
        assert any(f"{cam.rejected} of {cam.measurements}" in w for w in result.warnings), name


FILTERS_WITHOUT_SECONDARY_AND_FOCAL = ("ekf", "camera-primaries", "primaries-only", "diacube-only")
"""Filters that estimate only s and b_g: s_h, b_h and f_e stay at their priors."""


def test_every_estimator_names_unobservable_terms_by_the_same_rule(case):
    _, _, _, results = case
    for name, result in results.items():
        secondary = name not in NO_SECONDARY
        camera = name not in NO_CAMERA
        estimated = ("s", "b_g") if name in FILTERS_WITHOUT_SECONDARY_AND_FOCAL else ESTIMABLE_TERMS
        assert result.unobservable == unobservable_terms(secondary, camera, estimated), name


def test_without_camera_secondary_or_initial_attitude_all_say_the_same(case):
    log = case[0]
    spec = dataclasses.replace(log.sensors, initial_q_nb_wxyz=None)
    bare = dataclasses.replace(log, sensors=spec, secondary=None)
    expected = unobservable_terms(False, False)
    first_warnings = None
    for name in ESTIMATORS:
        result = get_estimator(name)(bare, None, RunConfig())
        assert result.unobservable == expected, name
        assert result.camera.measurements == 0 and result.camera.rejected_by_reason == {}
        assert_allclose(result.R_nb_gyro[0], np.eye(3), rtol=0, atol=IDENTITY_TOL, err_msg=name)
        attitude = [w for w in result.warnings if "no initial attitude" in w]
        assert len(attitude) == 1, (name, result.warnings)
        if first_warnings is None:
            first_warnings = attitude
        assert attitude == first_warnings, name


def test_every_rejection_reason_is_documented_in_the_summary_keys():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "summary_json.md").read_text()
    for reason in REJECTION_REASONS:
        assert f"| `{reason}` |" in doc, reason
