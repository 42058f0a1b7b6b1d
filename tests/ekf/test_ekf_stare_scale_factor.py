"""EKF scale factors on a staring carrier: the transition's scale-factor columns must not
multiply the primaries' noise (diacube.ekf.propagation, docs/estimator_consistency.md §11).

With the measured rates there, ekf-fig5 came out -3.5 / -3.3 / -4.6 standard errors and
diacube-only -3.1 / -2.9 / -4.2 (stare 40 s, seeds 0-11, mean about -3600 ppm per axis at a
4990 ppm sigma).
"""

import numpy as np
import pytest

from diacube.ekf import run as ekf_run
from diacube.ekf.config import EkfConfig
from diacube.sim.simulate import simulate_log
from diacube.testing import scale_factor_trial, truth_fed_rotations

SEEDS = range(12)
DURATION_S = 40.0
BIAS_SE = 3.0
"""Mean scale-factor error per axis within this many standard errors of zero."""
NEES_REL_TOL = 0.2
"""The scale factors' average NEES within 20 % of the NEES of the drawn truths against the
prior (s stays at its prior on a stare)."""


@pytest.mark.slow
@pytest.mark.parametrize("run", [ekf_run.run_ekf_fig5, ekf_run.run_diacube_only])
def test_ekf_stare_scale_factors_unbiased_and_consistent_over_seeds(run):
    errors, nees, nees_prior = [], [], []
    for seed in SEEDS:
        log = simulate_log("stare", DURATION_S, seed, images=False, progress=False)
        kf = run(log, truth_fed_rotations(log, seed), EkfConfig()).keyframes
        err_ppm, nees_s, nees_truth = scale_factor_trial(log, kf)
        errors.append(err_ppm)
        nees.append(nees_s)
        nees_prior.append(nees_truth)
    errors = np.array(errors)
    z = errors.mean(axis=0) / (errors.std(axis=0, ddof=1) / np.sqrt(len(SEEDS)))
    assert np.all(np.abs(z) < BIAS_SE), f"mean s error {errors.mean(axis=0)} ppm, {z} SE"
    anees, anees_prior = np.mean(nees), np.mean(nees_prior)
    assert abs(anees / anees_prior - 1.0) < NEES_REL_TOL, (anees, anees_prior)
