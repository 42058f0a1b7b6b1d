"""A staring carrier leaves the focal error at its prior: the smoother must neither move it
nor claim information on it (docs/design.md §3, docs/estimator_consistency.md §6)."""

import numpy as np

from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import PPM

SEEDS = (0, 1, 2)
DURATION_S = 40.0
N_SIGMA = 3.0
"""Focal error within this many reported sigmas of the truth."""
PRIOR_FRACTION = 0.95
"""The reported focal sigma stays above this fraction of its prior (sway below 0.1 deg)."""


def test_stare_focal_error_stays_at_its_prior():
    """The residual that scaled the noisy measurement moved f_e by -8 % here (sigma 0.96 %)."""
    for seed in SEEDS:
        log = simulate_log("stare", DURATION_S, seed, images=False, progress=False)
        kf = run_batch(log, truth_fed_rotations(log, seed), SmootherConfig()).keyframes
        prior = log.sensors.camera.focal_error_sigma_ppm * PPM
        sigma = np.sqrt(kf.var_f_e[-1])
        moved = kf.f_e[-1]
        error = kf.f_e[-1] - log.truth.errors.focal_error_ppm * PPM
        assert sigma > PRIOR_FRACTION * prior, (seed, sigma / PPM)
        assert abs(moved) < N_SIGMA * np.sqrt(prior**2 - sigma**2), (seed, moved / PPM)
        assert abs(error) < N_SIGMA * sigma, (seed, error / PPM, sigma / PPM)
