"""The benchmark suite compares estimates with the simulator's truth as drawn: the
time-varying drift at the keyframes, the per-seed focal error (docs/estimator_consistency.md)."""

import numpy as np
from numpy.testing import assert_allclose

from diacube.app.config import RunConfig
from diacube.app.pipeline import run_estimator
from diacube.benchmarks.suite import Case, run_trial, true_drift_at_keyframes
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DPH

SEED = 4
EXACT_DPH = 1e-9
"""The row's drift error against the same computation: rounding only, deg/h."""
WANDER_MIN_DPH = 0.05
"""The truth's drift at the end must differ from the constant by at least this (the
bias-instability wander: about 1 deg/h RMS per axis on the default data sheet)."""


def test_true_drift_is_the_mean_over_each_keyframe_interval():
    truth = simulate_log("survey", 5.0, SEED, images=False, progress=False).truth
    t_kf = np.array([0.0, 0.1, 0.35, 2.0, 4.5])
    b = true_drift_at_keyframes(truth, t_kf)
    for k in range(len(t_kf) - 1):
        inside = (truth.t_s >= t_kf[k] - 1e-9) & (truth.t_s < t_kf[k + 1] - 1e-9)
        assert_allclose(b[k], truth.b_g_radps[inside].mean(axis=0), rtol=1e-12, atol=0)
    assert_allclose(b[-1], b[-2], rtol=0, atol=0)


def test_suite_drift_error_is_against_the_time_varying_truth():
    case = Case("survey", 10.0, estimators=("batch",))
    (row,) = run_trial(case, SEED)
    log = simulate_log("survey", 10.0, SEED, images=False, progress=False)
    result = run_estimator("batch", log, truth_fed_rotations(log, SEED), RunConfig())
    kf = result.keyframes
    b_true = true_drift_at_keyframes(log.truth, kf.t_s)[-1]
    for i, axis in enumerate("xyz"):
        expected = (kf.b_g_radps[-1, i] - b_true[i]) / DPH
        assert abs(row[f"bg_err_{axis}_dph"] - expected) < EXACT_DPH, axis
    wander = np.abs(b_true / DPH - log.truth.errors.drift_dph)
    assert wander.max() > WANDER_MIN_DPH, wander
