"""The drift sigmas are those of the drift errors on logs longer than the bias instability's
correlation time (docs/estimator_consistency.md §22).

The simulator's drift wander is stationary (a flicker bank whose longest correlation time is
T_c = 100 s); a random walk of its short-term density ``sqrt(2 B^2 / T_c)`` made the batch
smoother's end-of-log drift sigma about 1.3x its error on logs longer than a few T_c.
"""

import numpy as np
import pytest

from diacube.app.config import RunConfig
from diacube.app.pipeline import run_estimator
from diacube.benchmarks.suite import true_drift_at_keyframes
from diacube.metrics import average_nees_interval, nees
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

SEEDS = range(16)
LOG_S = 300.0
"""Three bias correlation times: the end-of-log estimate averages over about 170 s with the
former random walk, beyond T_c."""
SIGMA_RATIO_TOL = 0.2
"""RMS drift error over RMS drift sigma (48 axis-trials) within 1 +- this, 2 standard errors
of the ratio (``1 / sqrt(2 n)``). Measured on these seeds: 0.977 (ANEES 2.94) with q = K,
0.752 (ANEES 1.70, outside [1.92, 4.31]) with the former density."""


@pytest.mark.slow
def test_batch_drift_sigma_is_its_error_over_seeds():
    config = RunConfig()
    errors, sigmas, nees_end = [], [], []
    for seed in SEEDS:
        log = simulate_log("vehicle", LOG_S, seed, images=False, progress=False)
        result = run_estimator("batch", log, truth_fed_rotations(log, seed), config)
        k = result.keyframes
        b_true = true_drift_at_keyframes(log.truth, k.t_s, causal=False)[-1]
        error = k.b_g_radps[-1] - b_true
        errors.append(error)
        sigmas.append(np.sqrt(np.diag(k.P_bg[-1])))
        nees_end.append(nees(error, k.P_bg[-1]))
    ratio = np.sqrt(np.mean(np.square(errors))) / np.sqrt(np.mean(np.square(sigmas)))
    lo, hi = average_nees_interval(len(SEEDS), 3)
    anees = float(np.mean(nees_end))
    assert abs(ratio - 1.0) < SIGMA_RATIO_TOL, ratio
    assert lo <= anees <= hi, (anees, lo, hi)
