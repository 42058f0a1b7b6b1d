"""Analytic Jacobians of every factor against central numerical derivatives (STYLE §5)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.factors.delta import delta_residual
from diacube.factors.epsilon import epsilon_residual
from diacube.factors.gyro import gyro_residual, preintegrate
from diacube.factors.time_offset import cumulative_angle, latency_rotation, rate_at
from diacube.frames import default_R_bc
from diacube.testing import numerical_jacobian

REL_TOL = 1e-6
"""Relative agreement of analytic and numerical Jacobians."""


def _close(A, N, what):
    scale = max(np.abs(N).max(), 1e-12)
    assert_allclose(A, N, rtol=0, atol=REL_TOL * scale * 10, err_msg=what)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("size", [1e-7, 0.3])
def test_gyro_residual_jacobians(seed, size):
    rng = np.random.default_rng(seed)
    R_k = so3.exp(rng.standard_normal(3))
    dR = so3.exp(size * rng.standard_normal(3))
    E = so3.exp(1e-5 * rng.standard_normal(3))
    R_k1 = E.T @ R_k @ dR @ so3.exp(size * 0.1 * rng.standard_normal(3))
    u0 = size * 0.1 * rng.standard_normal(3)
    _r, J_k, J_k1, J_u = gyro_residual(R_k[None], R_k1[None], dR[None], u0[None], E)

    def f_k(d):
        return gyro_residual((R_k @ so3.exp(d))[None], R_k1[None], dR[None], u0[None], E)[0][0]

    def f_k1(d):
        return gyro_residual(R_k[None], (R_k1 @ so3.exp(d))[None], dR[None], u0[None], E)[0][0]

    def f_u(u):
        return gyro_residual(R_k[None], R_k1[None], dR[None], u[None], E)[0][0]

    _close(J_k[0], numerical_jacobian(f_k, np.zeros(3)), "d r / d theta_k")
    _close(J_k1[0], numerical_jacobian(f_k1, np.zeros(3)), "d r / d theta_k1")
    _close(J_u[0], numerical_jacobian(f_u, u0), "d r / d u")


@pytest.mark.parametrize("seed", range(3))
def test_preintegration_bias_and_scale_jacobians(seed):
    rng = np.random.default_rng(seed)
    L = 20
    omega = rng.standard_normal((1, L, 3)) * 0.5
    dt = np.full((1, L), 0.005)
    p0 = np.concatenate([rng.standard_normal(3) * 5e-3, rng.standard_normal(6) * 1e-3])
    b0 = rng.standard_normal((1, 3)) * 1e-4
    axis = np.ones(3) / np.sqrt(3)
    pre = preintegrate(omega, dt, p0, b0, 1e-4, axis)

    def log_dR_b(b):
        d = preintegrate(omega, dt, p0, b[None], 1e-4, axis).dR[0]
        return so3.log(pre.dR[0].T @ d)

    def log_dR_p(p):
        d = preintegrate(omega, dt, p, b0, 1e-4, axis).dR[0]
        return so3.log(pre.dR[0].T @ d)

    # first-order Jacobians of the preintegration: agree to the curvature of the product
    N_b = numerical_jacobian(log_dR_b, b0[0], eps=1e-7)
    N_p = numerical_jacobian(log_dR_p, p0, eps=1e-7)
    assert_allclose(pre.J_b[0], N_b, rtol=0, atol=REL_TOL * np.abs(N_b).max() * 10)
    assert_allclose(pre.J_p[0], N_p, rtol=0, atol=REL_TOL * np.abs(N_p).max() * 10)


def test_delta_is_linear_with_exact_jacobians():
    rng = np.random.default_rng(1)
    n = 4
    H, W, T = rng.standard_normal(n) * 0.1, rng.standard_normal((n, 3)) * 0.1, np.full(n, 0.1)
    axis = np.ones(3) / np.sqrt(3)
    p0 = rng.standard_normal(9) * 1e-3
    b0 = rng.standard_normal((n, 3)) * 1e-4
    d0 = delta_residual(H, W, T, p0, b0, 1e-5, 1e-7, axis, 1e-4, 1e-6)
    dp, db = rng.standard_normal(9) * 1e-3, rng.standard_normal((n, 3)) * 1e-4
    d1 = delta_residual(H, W, T, p0 + dp, b0 + db, 2e-5, 3e-7, axis, 1e-4, 1e-6)
    pred = d0.r + d0.J_p @ dp + np.sum(d0.J_b * db, axis=1) + d0.J_sh * 1e-5 + d0.J_bh * 2e-7
    assert_allclose(d1.r, pred, rtol=0, atol=1e-15, err_msg="delta must be exactly linear")


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("size", [1e-7, 0.2])
def test_epsilon_residual_jacobians(seed, size):
    rng = np.random.default_rng(seed)
    R_bc = default_R_bc()
    R_i = so3.exp(rng.standard_normal(3))
    R_j = R_i @ so3.exp(size * rng.standard_normal(3))
    f_e = 3e-3
    theta = so3.log(R_bc.T @ R_i.T @ R_j @ R_bc) / np.array([1 + f_e, 1 + f_e, 1.0])
    theta = theta + size * 0.01 * rng.standard_normal(3)
    cov = np.eye(3)[None] * 1e-8
    _r, J_i, J_j, J_f, _ = epsilon_residual(R_i[None], R_j[None], theta[None], cov, f_e, R_bc)

    def f_i(d):
        return epsilon_residual((R_i @ so3.exp(d))[None], R_j[None], theta[None], cov, f_e, R_bc)[
            0
        ][0]

    def f_j(d):
        return epsilon_residual(R_i[None], (R_j @ so3.exp(d))[None], theta[None], cov, f_e, R_bc)[
            0
        ][0]

    def f_f(x):
        return epsilon_residual(R_i[None], R_j[None], theta[None], cov, x[0], R_bc)[0][0]

    _close(J_i[0], numerical_jacobian(f_i, np.zeros(3)), "d r / d theta_i")
    _close(J_j[0], numerical_jacobian(f_j, np.zeros(3)), "d r / d theta_j")
    _close(J_f[0][:, None], numerical_jacobian(f_f, np.array([f_e])), "d r / d f_e")


def test_latency_rotation_of_held_rates():
    t = np.arange(6) * 0.01
    omega = np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0], [5.0, 0, 0], [6, 0, 0]])
    theta = cumulative_angle(t, omega)
    # over [0.025, 0.04): half of sample 2 (rate 3) and all of sample 3 (rate 4)
    phi = latency_rotation(t, theta, np.array([0.04]), 0.015)
    assert_allclose(phi[0], [3.0 * 0.005 + 4.0 * 0.01, 0, 0], rtol=0, atol=1e-15)
    assert_allclose(rate_at(t, omega, np.array([0.025]))[0], omega[2], rtol=0, atol=0)
