"""The benchmark suite compares drift estimates with the simulator's time-varying drift,
averaged over the data each estimate uses (docs/estimator_consistency.md §8)."""

import numpy as np
from numpy.testing import assert_allclose

from diacube.app.config import RunConfig
from diacube.app.pipeline import run_estimator
from diacube.benchmarks.suite import Case, run_trial, true_drift_at_keyframes
from diacube.sensors import SensorSpec
from diacube.sim.scenarios import get_scenario
from diacube.sim.simulate import simulate_log
from diacube.testing import OUTAGE_REASON, truth_fed_rotations
from diacube.units import DPH

SEED = 4
EXACT_DPH = 1e-9
"""The row's drift error against the same computation: rounding only, deg/h."""
WANDER_MIN_DPH = 0.05
"""The truth's drift at the end must differ from the constant by at least this (the
bias-instability wander: about 1 deg/h RMS per axis on the default data sheet)."""


def test_true_drift_is_the_mean_over_the_data_the_estimate_uses():
    truth = simulate_log("survey", 5.0, SEED, images=False, progress=False).truth
    t_kf = np.array([0.1, 0.35, 2.0, 4.5])
    causal = true_drift_at_keyframes(truth, t_kf, causal=True)
    smoothed = true_drift_at_keyframes(truth, t_kf, causal=False)
    for k, t in enumerate(t_kf):
        inside = (truth.t_s >= t_kf[0] - 1e-9) & (truth.t_s <= t + 1e-9)
        assert_allclose(causal[k], truth.b_g_radps[inside].mean(axis=0), rtol=1e-9, atol=0)
        assert_allclose(smoothed[k], causal[-1], rtol=0, atol=0)


def test_suite_drift_error_is_against_the_time_varying_truth():
    case = Case("survey", 10.0, estimators=("batch",))
    (row,) = run_trial(case, SEED)
    log = simulate_log("survey", 10.0, SEED, images=False, progress=False)
    result = run_estimator("batch", log, truth_fed_rotations(log, SEED), RunConfig())
    kf = result.keyframes
    b_true = true_drift_at_keyframes(log.truth, kf.t_s, causal=False)[-1]
    for i, axis in enumerate("xyz"):
        expected = (kf.b_g_radps[-1, i] - b_true[i]) / DPH
        assert abs(row[f"bg_err_{axis}_dph"] - expected) < EXACT_DPH, axis
    wander = np.abs(b_true / DPH - log.truth.errors.drift_dph)
    assert wander.max() > WANDER_MIN_DPH, wander


def test_bound_of_a_term_held_at_its_prior_is_the_prior():
    """`ekf` holds f_e at its prior: its f_e bound is the prior, not the bound of the
    smoothers that estimate it (which made its f_e / CRLB ratio read about 100)."""
    case = Case("survey", 10.0, estimators=("batch", "ekf"))
    rows = {r["estimator"]: r for r in run_trial(case, SEED)}
    prior_ppm = SensorSpec().camera.focal_error_sigma_ppm
    assert rows["ekf"]["crlb_f_e_ppm"] == prior_ppm
    assert rows["batch"]["crlb_f_e_ppm"] < 0.5 * prior_ppm


OUTAGE_CASE_S = 60.0
"""Degraded log length: fog, low texture and lens cap (3 outages, 30 s of 60 s)."""


def test_truth_fed_degraded_rejects_the_frames_of_the_camera_outages():
    """Truth-fed ``degraded`` was ``survey`` to the digit: the camera stand-in ignored the
    outages. Now every frame exposed in an outage window is a rejected measurement, counted
    in the suite's row, and no accepted measurement has a frame inside one."""
    outages = get_scenario("degraded").outage_windows_s(OUTAGE_CASE_S)
    assert len(outages) == 3
    (degraded,) = run_trial(Case("degraded", OUTAGE_CASE_S, estimators=("batch",)), SEED)
    (survey,) = run_trial(Case("survey", OUTAGE_CASE_S, estimators=("batch",)), SEED)
    log = simulate_log("degraded", OUTAGE_CASE_S, SEED, images=False, progress=False)
    rot = truth_fed_rotations(log, SEED, outages_s=outages)
    tau_c = log.truth.errors.camera_time_offset_ms * 1e-3

    def inside(t_s):
        return np.any([(t_s - tau_c >= a) & (t_s - tau_c < b) for a, b in outages], axis=0)

    assert np.array_equal(~rot.accepted, inside(rot.t_test_s))
    assert not inside(rot.t_ref_s[rot.accepted]).any()
    assert set(np.array(rot.reason)[~rot.accepted]) == {OUTAGE_REASON}
    frames_out = int((~rot.accepted).sum())
    assert frames_out == round(sum(b - a for a, b in outages) * log.sensors.camera.rate_hz)
    assert degraded["cam_outage"] == degraded["cam_rejected"] == frames_out
    assert survey["cam_outage"] == survey["cam_rejected"] == 0
    assert degraded["s_err_x_ppm"] != survey["s_err_x_ppm"]
