"""Error metrics: attitude error as a NED rotation vector, relative-to-start error, NEES."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import stats

from diacube import so3
from diacube.metrics import (
    attitude_error_n,
    average_nees_interval,
    earth_axis_n,
    mean_in_standard_errors,
    nees,
    relative_attitude_covariance,
    relative_attitude_error,
)

REL_COV_TOL = 0.05
"""Monte Carlo covariance against the formula, in correlation units (20,000 draws: the
sampling spread is about 0.01)."""


@pytest.mark.parametrize("seed", range(3))
def test_attitude_error_is_the_applied_ned_rotation(seed):
    rng = np.random.default_rng(seed)
    R_true = so3.exp(rng.normal(size=(50, 3)))
    e_n = rng.normal(scale=0.01, size=(50, 3))
    R_est = np.einsum("nij,njk->nik", so3.exp(e_n), R_true)
    assert_allclose(attitude_error_n(R_est, R_true), e_n, rtol=0, atol=1e-12)


def test_attitude_error_stays_small_at_90_deg_pitch():
    R_true = so3.exp(np.array([[0.0, np.pi / 2, 0.0]]))
    R_est = so3.exp(np.array([[0.0, 0.0, 1e-3]])) @ R_true
    assert_allclose(np.linalg.norm(attitude_error_n(R_est, R_true)), 1e-3, rtol=1e-9)


def test_relative_error_ignores_a_constant_initial_offset():
    rng = np.random.default_rng(1)
    R_true = so3.exp(rng.normal(size=(20, 3)))
    R_est = np.einsum("ij,njk->nik", so3.exp(np.array([0.1, -0.2, 0.3])), R_true)
    assert_allclose(relative_attitude_error(R_est, R_true), 0.0, rtol=0, atol=1e-12)


def test_relative_covariance_is_that_of_the_relative_error_of_correlated_perturbations():
    rng = np.random.default_rng(7)
    R_true0, R_true = so3.exp(rng.normal(size=(2, 3)))
    L = rng.normal(scale=1e-3, size=(6, 6))
    P_joint = L @ L.T
    d = rng.multivariate_normal(np.zeros(6), P_joint, size=20_000)
    R_est0 = np.einsum("ij,njk->nik", R_true0, so3.exp(-d[:, :3]))
    R_est = np.einsum("ij,njk->nik", R_true, so3.exp(-d[:, 3:]))
    e = np.array(
        [
            relative_attitude_error(
                R_est[i : i + 1], R_true[None], R_nb_est0=R_est0[i], R_nb_true0=R_true0
            )[0]
            for i in range(len(d))
        ]
    )
    want = relative_attitude_covariance(R_true0, R_true, P_joint)
    scale = np.sqrt(np.outer(np.diag(want), np.diag(want)))
    assert_allclose(np.cov(e.T) / scale, want / scale, rtol=0, atol=REL_COV_TOL)


def test_earth_axis_is_the_direction_of_earth_rate():
    lat = np.radians(45.0)
    assert_allclose(earth_axis_n(lat), [np.sqrt(0.5), 0.0, -np.sqrt(0.5)], atol=1e-15)


def test_average_nees_interval_covers_honest_trials():
    rng = np.random.default_rng(0)
    cov = np.diag([1.0, 4.0, 9.0])
    lo, hi = average_nees_interval(12, 3)
    assert_allclose([lo * 12, hi * 12], stats.chi2.ppf([0.025, 0.975], 36), rtol=1e-12)
    inside = 0
    for _ in range(400):
        e = rng.multivariate_normal(np.zeros(3), cov, size=12)
        inside += lo <= nees(e, cov).mean() <= hi
    assert 0.92 <= inside / 400 <= 0.98, inside / 400


def test_mean_in_standard_errors_flags_a_bias():
    rng = np.random.default_rng(2)
    e = rng.normal(size=(400, 2)) + [0.0, 0.5]
    z = mean_in_standard_errors(e)
    assert abs(z[0]) < 3.5 and z[1] > 5.0, z
