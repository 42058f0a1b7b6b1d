"""Delta and camera observation models of the EKF: residuals and Jacobians vs numerical ones."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.ekf.observations import camera_residual, delta_observation, linearize_camera
from diacube.frames import DEFAULT_SECONDARY_AXIS_B, default_R_bc
from diacube.testing import numerical_jacobian
from diacube.units import DEG, DPH

JAC_TOL = 1e-6
"""Analytic vs central-difference Jacobian, absolute (rad per unit)."""


def _camera_case(rng, angle_deg):
    R_bc = default_R_bc()
    R_ref = so3.exp(rng.normal(0, 1.0, 3))
    R_test = R_ref @ so3.exp(np.radians(angle_deg) * rng.standard_normal(3))
    f_e = 0.01 * rng.standard_normal()
    theta_true = so3.log(R_bc.T @ R_ref.T @ R_test @ R_bc)
    theta_meas = theta_true / np.array([1 + f_e, 1 + f_e, 1.0]) + 1e-4 * rng.standard_normal(3)
    return R_bc, R_ref, R_test, f_e, theta_meas


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("angle_deg", [0.0, 1e-4, 15.0])
def test_camera_jacobians_match_numerical_derivatives(seed, angle_deg):
    """Near-identity and large relative rotations; right perturbations of both attitudes."""
    rng = np.random.default_rng(seed)
    R_bc, R_ref, R_test, f_e, theta = _camera_case(rng, angle_deg)
    cov = np.diag([1e-8, 2e-8, 5e-8])
    lin = linearize_camera(theta, cov, R_bc, R_ref, R_test, f_e)
    assert_allclose(lin.r0, camera_residual(theta, R_bc, R_ref, R_test, f_e), rtol=0, atol=1e-12)

    def r_att(d):
        return camera_residual(theta, R_bc, R_ref, R_test @ so3.exp(d), f_e)

    def r_clone(d):
        return camera_residual(theta, R_bc, R_ref @ so3.exp(d), R_test, f_e)

    def r_fe(d):
        return camera_residual(theta, R_bc, R_ref, R_test, f_e + d[0])

    def r_meas(d):
        return camera_residual(theta + d, R_bc, R_ref, R_test, f_e)

    z3 = np.zeros(3)
    assert_allclose(lin.J_att, numerical_jacobian(r_att, z3), rtol=0, atol=JAC_TOL, err_msg="J_att")
    assert_allclose(
        lin.J_clone, numerical_jacobian(r_clone, z3), rtol=0, atol=JAC_TOL, err_msg="J_clone"
    )
    assert_allclose(lin.J_fe, numerical_jacobian(r_fe, np.zeros(1))[:, 0], rtol=0, atol=JAC_TOL)
    J_meas = numerical_jacobian(r_meas, z3)
    assert_allclose(lin.R_noise, J_meas @ cov @ J_meas.T, rtol=0, atol=1e-13)


def test_camera_residual_is_zero_at_the_truth():
    rng = np.random.default_rng(11)
    R_bc, R_ref, R_test, f_e, _ = _camera_case(rng, 10.0)
    theta_true = so3.log(R_bc.T @ R_ref.T @ R_test @ R_bc)
    theta_meas = theta_true / np.array([1 + f_e, 1 + f_e, 1.0])
    r = camera_residual(theta_meas, R_bc, R_ref, R_test, f_e)
    assert_allclose(r, np.zeros(3), rtol=0, atol=1e-12)
    # a focal error changes only the components perpendicular to the optical axis
    r_wrong = camera_residual(theta_meas, R_bc, R_ref, R_test, 0.0)
    assert np.linalg.norm(r_wrong) > 0.5 * abs(f_e) * np.linalg.norm(theta_true[:2])


@pytest.mark.parametrize("seed", range(3))
def test_right_jacobian_inverse_is_the_inverse(seed):
    phi = np.random.default_rng(seed).normal(0, 0.7, 3)
    for p in (phi, phi * 1e-6):
        assert_allclose(
            so3.right_jacobian_inv_one(p) @ so3.right_jacobian(p), np.eye(3), rtol=0, atol=1e-12
        )


def test_delta_observation_is_linear_in_the_errors():
    """z = y - H ds_h + T db_h with y = a . int (omega_true - omega_c) (patent eq. 3 integrated)."""
    rng = np.random.default_rng(12)
    a = DEFAULT_SECONDARY_AXIS_B
    T = 0.1
    omega_true = np.radians(20.0) * rng.standard_normal(3)
    s, b = np.array([3e-3, -4e-3, 2e-3]), np.array([10.0, -20.0, 5.0]) * DPH
    s_h, b_h = 8e-6, 0.01 * DPH
    omega_meas = (omega_true + b) / (1 + s)
    omega_h = (a @ omega_true + b_h) / (1 + s_h)
    z_true, _, _ = delta_observation(omega_meas * T, omega_h * T, T, s, b, s_h, b_h, a)
    assert abs(z_true) < 1e-15
    s_hat, b_hat, sh_hat, bh_hat = s - 1e-4, b + 2 * DPH, s_h - 3e-6, b_h + 0.004 * DPH
    z, c_sh, c_bh = delta_observation(
        omega_meas * T, omega_h * T, T, s_hat, b_hat, sh_hat, bh_hat, a
    )
    omega_c = (1 + s_hat) * omega_meas - b_hat
    y = a @ (omega_true - omega_c) * T
    expected = y + c_sh * (s_h - sh_hat) + c_bh * (b_h - bh_hat)
    assert_allclose(z, expected, rtol=0, atol=1e-15)
    assert_allclose([c_sh, c_bh], [-omega_h * T, T], rtol=0, atol=1e-18)
    assert abs(c_sh * (s_h - sh_hat)) > 1e-12 * DEG
