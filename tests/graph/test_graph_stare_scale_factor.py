"""Scale factors and camera latency on a staring carrier: the primaries' noise must not be a
regressor (docs/design.md §3, docs/estimator_consistency.md §11 and §17).

On a staring carrier the rotation per keyframe interval is below the primaries' noise, so the
scale factors stay at their prior. With the raw primary angle as the delta factor's
regressor (errors in variables) every axis came out about -3600 ppm at a 4990 ppm sigma
(stare 40 s, seeds 0-11: -3.5 / -3.3 / -4.6 standard errors). The camera latency's column
had the same disease through the raw gyro sample at exposure: tau_c ANEES 5.16 on the same
trials.
"""

import numpy as np
import pytest

from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch, run_fixed_lag
from diacube.metrics import average_nees_interval
from diacube.sim.simulate import simulate_log
from diacube.testing import scale_factor_trial, truth_fed_rotations

SEEDS = range(12)
DURATION_S = 40.0
BIAS_SE = 3.0
"""Mean scale-factor error per axis within this many standard errors of zero."""
NEES_REL_TOL = 0.2
"""The scale factors' average NEES within 20 % of the NEES of the drawn truths against the
prior (what an estimator gets that rightly learns next to nothing about s)."""
NEES_LEVEL = 0.95
"""The camera latency's average NEES inside its two-sided chi-square interval at this level
(12 trials, 1 dof: [0.37, 1.94])."""
FIXED_LAG_DURATION_S = 50.0
FIXED_LAG_S = 20.0
"""Fixed-lag against batch: three groups of keyframes leave the window in 50 s."""
AGREE_SIGMA = 0.05
"""Fixed-lag scale factors within this many batch sigmas of batch."""
SIGMA_REL_TOL = 0.01
"""Fixed-lag scale-factor sigmas within 1 % of batch."""


def _stare(seed: int, duration_s: float):
    log = simulate_log("stare", duration_s, seed, images=False, progress=False)
    return log, truth_fed_rotations(log, seed)


@pytest.fixture(scope="module")
def stare_batch_trials() -> list[tuple[np.ndarray, float, float, float]]:
    """Per seed: s error (ppm), s NEES, the drawn s truth's NEES against the prior, and the
    camera latency's NEES at the end of the log (batch, truth-fed)."""
    trials = []
    for seed in SEEDS:
        log, rotations = _stare(seed, DURATION_S)
        kf = run_batch(log, rotations, SmootherConfig()).keyframes
        tau_err_s = kf.tau_c_s[-1] - log.truth.errors.camera_time_offset_ms * 1e-3
        trials.append((*scale_factor_trial(log, kf), tau_err_s**2 / kf.var_tau_c[-1]))
    return trials


@pytest.mark.slow
def test_stare_scale_factors_unbiased_and_consistent_over_seeds(stare_batch_trials):
    errors = np.array([t[0] for t in stare_batch_trials])
    se = errors.std(axis=0, ddof=1) / np.sqrt(len(SEEDS))
    z = errors.mean(axis=0) / se
    assert np.all(np.abs(z) < BIAS_SE), f"mean s error {errors.mean(axis=0)} ppm, {z} SE"
    anees = np.mean([t[1] for t in stare_batch_trials])
    anees_prior = np.mean([t[2] for t in stare_batch_trials])
    assert abs(anees / anees_prior - 1.0) < NEES_REL_TOL, (anees, anees_prior)


@pytest.mark.slow
def test_stare_camera_latency_consistent_over_seeds(stare_batch_trials):
    """The latency regressor is the instrument of factors/time_offset.py, not the held gyro
    sample at exposure (ANEES 5.16 here, RMS error 15.5 ms at a 7.6 ms sigma)."""
    lo, hi = average_nees_interval(len(SEEDS), 1, NEES_LEVEL)
    anees = np.mean([t[3] for t in stare_batch_trials])
    assert lo <= anees <= hi, f"tau_c ANEES {anees:.2f} outside [{lo:.2f}, {hi:.2f}]"


def test_fixed_lag_agrees_with_batch_on_stare_after_keyframes_leave():
    """The p-regressor is the rotation between two keyframes; evaluated at their
    linearisation points, a frozen key (marginalised neighbour) made it the jump between an
    old and a new point: s y came out 0.6 batch sigma off here (x, z 0.1 and 0.5)."""
    log, rotations = _stare(1, FIXED_LAG_DURATION_S)
    config = SmootherConfig(fixed_lag_s=FIXED_LAG_S)
    ref = run_batch(log, rotations, config).keyframes
    kf = run_fixed_lag(log, rotations, config).keyframes
    sigma = np.sqrt(np.diag(ref.P_s[-1]))
    off = (kf.s[-1] - ref.s[-1]) / sigma
    assert np.all(np.abs(off) < AGREE_SIGMA), f"fixed-lag - batch: {off} batch sigmas"
    ratio = np.sqrt(np.diag(kf.P_s[-1])) / sigma
    assert np.all(np.abs(ratio - 1.0) < SIGMA_REL_TOL), f"sigma ratio {ratio}"
