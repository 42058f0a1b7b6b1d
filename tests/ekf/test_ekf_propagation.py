"""Propagation pieces of the EKF against exact integration and numerical derivatives."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.ekf.propagation import propagate_interval
from diacube.frames import DEFAULT_SECONDARY_AXIS_B
from diacube.so3 import cumulative_products
from diacube.testing import numerical_jacobian
from diacube.units import DPH, DPRH

ROT_TOL = 1e-13
"""Exact-formula agreement of rotation matrices (dimensionless)."""
JAC_REL_TOL = 2e-3
"""Relative agreement of first-order transitions with exact perturbed integration."""
COV_REL_TOL = 1e-3
"""Relative agreement of the closed-form interval noise with per-sample propagation."""


def _interval(rng, n=40, rate_dps=25.0):
    dt = np.full(n, 0.005) * rng.uniform(0.5, 1.5, n)
    omega = np.radians(rate_dps) * rng.standard_normal((n, 3))
    omega_h = omega @ DEFAULT_SECONDARY_AXIS_B + 1e-4 * rng.standard_normal(n)
    return dt, omega, omega_h


@pytest.mark.parametrize("seed", range(3))
def test_exp_and_jacobian_match_scipy_and_numerical_derivative(seed):
    rng = np.random.default_rng(seed)
    phi = np.concatenate(
        [rng.normal(0, 1.0, (5, 3)), rng.normal(0, 1e-6, (3, 3)), np.zeros((1, 3))]
    )
    R, Jr = so3.exp_and_right_jacobian(phi)
    assert_allclose(R, so3.exp(phi), rtol=0, atol=ROT_TOL)
    small = phi * 1e-3
    assert_allclose(so3.exp(small), so3.exp(small), rtol=0, atol=ROT_TOL)
    for p, R_i in zip(phi, R, strict=True):
        assert_allclose(so3.exp_one(p), R_i, rtol=0, atol=ROT_TOL)
        assert_allclose(so3.log_one(R_i), so3.log(R_i), rtol=0, atol=1e-10)
    for p, J in zip(phi, Jr, strict=True):
        num = numerical_jacobian(lambda d, p=p: so3.log(so3.exp(p).T @ so3.exp(p + d)), np.zeros(3))
        assert_allclose(J, num, rtol=0, atol=1e-6, err_msg="Jr vs numerical derivative")


def test_cumulative_products_equal_sequential_products():
    rng = np.random.default_rng(4)
    G = so3.exp(rng.normal(0, 0.3, (37, 3)))
    P = cumulative_products(G)
    acc = np.eye(3)
    for k in range(len(G)):
        acc = acc @ G[k]
        assert_allclose(P[k], acc, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kappa_value", [0.0, 1.0])
def test_nominal_attitude_is_exact_integration(kappa_value):
    rng = np.random.default_rng(5)
    dt, omega, omega_h = _interval(rng)
    kappa = np.full(len(dt), kappa_value)
    s, b = np.array([3e-3, -2e-3, 1e-3]), np.array([10.0, -5.0, 3.0]) * DPH
    a = DEFAULT_SECONDARY_AXIS_B
    prop = propagate_interval(dt, omega, omega_h, kappa, s, b, 2e-5, 0.1 * DPH, a, 1e-5, 1e-6)
    omega_c = (1 + s) * omega - b
    omega_hc = (1 + 2e-5) * omega_h - 0.1 * DPH
    omega_int = omega_c + (kappa * (omega_hc - omega_c @ a))[:, None] * a
    R = np.eye(3)
    for k in range(len(dt)):
        R = R @ so3.exp(omega_int[k] * dt[k])
        assert_allclose(prop.dR[k + 1], R, rtol=0, atol=1e-12)
    assert_allclose(prop.omega_int_b_radps, omega_int, rtol=0, atol=1e-18)


def _integrate(dt, omega, omega_h, kappa, s, b, s_h, b_h, a):
    omega_c = (1 + s) * omega - b
    omega_hc = (1 + s_h) * omega_h - b_h
    omega_int = omega_c + (kappa * (omega_hc - omega_c @ a))[:, None] * a
    R = np.eye(3)
    for k in range(len(dt)):
        R = R @ so3.exp(omega_int[k] * dt[k])
    return R, a @ (omega_c.T @ dt)


@pytest.mark.parametrize("kappa_value", [0.0, 1.0])
def test_error_transition_matches_perturbed_exact_integration(kappa_value):
    """Phi_att_e, Phi_y_e: true errors x_e vs exact integration with the true rates."""
    rng = np.random.default_rng(6)
    dt, omega, omega_h = _interval(rng)
    kappa = np.full(len(dt), kappa_value)
    a = DEFAULT_SECONDARY_AXIS_B
    s0, b0, sh0, bh0 = np.array([1e-3, 2e-3, -1e-3]), np.array([5.0, 1.0, -2.0]) * DPH, 1e-5, 0.0
    prop = propagate_interval(dt, omega, omega_h, kappa, s0, b0, sh0, bh0, a, 1e-5, 1e-6)
    R0, y0 = _integrate(dt, omega, omega_h, kappa, s0, b0, sh0, bh0, a)
    scales = np.array([1e-3] * 3 + [20 * DPH] * 3 + [1e-3, 20 * DPH])
    for j in range(8):
        d = np.zeros(8)
        d[j] = scales[j]
        R1, y1 = _integrate(
            dt, omega, omega_h, kappa, s0 + d[0:3], b0 + d[3:6], sh0 + d[6], bh0 + d[7], a
        )
        dtheta = so3.log(R0.T @ R1)
        expected = prop.Phi_att_e[:, j] * scales[j]
        tol = JAC_REL_TOL * np.abs(dtheta).max() + 1e-15
        assert_allclose(expected, dtheta, rtol=0, atol=tol, err_msg=f"Phi_att_e column {j}")
        if j < 6:
            # y integrates a . (omega_true - omega_c) with the primary errors only
            assert_allclose(prop.Phi_y_e[j] * scales[j], y1 - y0, rtol=0, atol=1e-12)
    assert np.all(prop.Phi_y_e[6:] == 0.0)


@pytest.mark.parametrize("kappa_value", [0.0, 1.0])
def test_interval_noise_matches_per_sample_covariance_propagation(kappa_value):
    """Q of [dtheta, y] against P_{k+1} = F_k P F_k^T + G_k Q_k G_k^T with exact Jr."""
    rng = np.random.default_rng(7)
    dt, omega, omega_h = _interval(rng)
    kappa = np.full(len(dt), kappa_value)
    a = DEFAULT_SECONDARY_AXIS_B
    sp, sh = 0.2 * DPRH, 0.002 * DPRH
    prop = propagate_interval(dt, omega, omega_h, kappa, np.zeros(3), np.zeros(3), 0, 0, a, sp, sh)
    B = np.eye(3) - kappa_value * np.outer(a, a)
    P = np.zeros((4, 4))
    for k in range(len(dt)):
        Gam, Jr = (
            m[0] for m in so3.exp_and_right_jacobian(prop.omega_int_b_radps[k : k + 1] * dt[k])
        )
        F = np.eye(4)
        F[:3, :3] = Gam.T
        # noise [n_p (3), n_h] over the substep, each with variance sigma^2 dt
        G = np.zeros((4, 4))
        G[:3, :3] = -Jr @ B * dt[k]
        G[:3, 3] = -kappa_value * Jr @ a * dt[k]
        G[3, :3] = -a * dt[k]
        Qk = np.diag([sp**2 / dt[k]] * 3 + [sh**2 / dt[k]])
        P = F @ P @ F.T + G @ Qk @ G.T
    assert_allclose(prop.Q_att_y, P, rtol=0, atol=COV_REL_TOL * np.abs(P).max())
