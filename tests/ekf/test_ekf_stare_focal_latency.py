"""The EKF family on a staring carrier: the camera rows' f_e and tau_c columns are the
predicted rotation and the raw gyro rates, mostly noise where the carrier barely turns;
those rows now leave f_e and tau_c alone (:func:`diacube.ekf.updates.focal_observed`,
:func:`diacube.ekf.updates.latency_observed`; docs/estimator_consistency.md §14)."""

import numpy as np
import pytest

from diacube.app.config import RunConfig
from diacube.app.pipeline import run_estimator
from diacube.ekf.config import EkfConfig
from diacube.ekf.state import ATT, FE, N_BASE, TAU
from diacube.ekf.updates import focal_observed, latency_observed
from diacube.metrics import average_nees_interval
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import PPM

DURATION_S = 20.0
SEEDS = (0, 1)
MOVE_SIGMAS = 3.0
"""A Gaussian update moves the mean by at most about this many sigmas of the information it
gains, ``sqrt(P_prior - P_post)``: the old rows moved f_e by 4.1-5.2 of them on these seeds."""
MOVE_FLOOR_PPM = 5.0
"""f_e move allowed on top, ppm (rows beyond the threshold near the end)."""


@pytest.fixture(scope="module")
def stare_runs():
    out = []
    for seed in SEEDS:
        log = simulate_log("stare", DURATION_S, seed, images=False, progress=False)
        result = run_estimator("ekf-fig5", log, truth_fed_rotations(log, seed), RunConfig())
        out.append((log, result.keyframes))
    return out


def test_focal_error_moves_only_as_far_as_the_information_it_gains(stare_runs):
    for log, k in stare_runs:
        prior = log.sensors.camera.focal_error_sigma_ppm * PPM
        gained = np.sqrt(max(prior**2 - k.var_f_e[-1], 0.0))
        move = abs(k.f_e[-1])
        assert move <= MOVE_SIGMAS * gained + MOVE_FLOOR_PPM * PPM, (move / PPM, gained / PPM)


def test_camera_latency_nees_inside_its_interval(stare_runs):
    nees = [
        (k.tau_c_s[-1] - log.truth.errors.camera_time_offset_ms * 1e-3) ** 2 / k.var_tau_c[-1]
        for log, k in stare_runs
    ]
    lo, hi = average_nees_interval(len(nees), 1)
    assert lo <= np.mean(nees) <= hi, nees


def _rows(rotation_rad: float, rate_radps: float) -> np.ndarray:
    """Camera rows of a 3-state error: unit attitude and clone blocks, a rotation of
    ``rotation_rad`` perpendicular to the optical axis and a rate ``rate_radps``."""
    H = np.zeros((3, N_BASE + 3))
    H[:, ATT] = np.eye(3)
    H[:, N_BASE : N_BASE + 3] = -np.eye(3)
    H[0, FE] = -rotation_rad
    H[:, TAU] = -rate_radps * np.array([1.0, 0.0, 0.0])
    return H


def test_thresholds_in_units_of_the_regressors_sigma():
    P = np.eye(N_BASE + 3) * 1e-8  # 1e-4 rad per attitude axis: predicted rotation sigma 1.4e-4
    n = EkfConfig().focal_hold_sigma
    assert focal_observed(_rows(2.0 * n * 1.5e-4, 0.0), P, 0.0, n)
    assert not focal_observed(_rows(0.5 * n * 1.5e-4, 0.0), P, 0.0, n)
    assert focal_observed(_rows(0.0, 0.0), P, 0.0, 0.0)
    sigma_rate, n = 1e-3, EkfConfig().latency_hold_sigma
    assert latency_observed(_rows(0.0, 2.0 * n * 1.5e-3), N_BASE, sigma_rate, n)
    assert not latency_observed(_rows(0.0, 0.5 * n * 1.5e-3), N_BASE, sigma_rate, n)
