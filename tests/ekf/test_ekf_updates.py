"""Update rows of the EKF (diacube.ekf.updates): camera and delta rows against numerical
derivatives of the constraint residuals with respect to the filter's error state."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.ekf.state import ATT, BH, FE, SH, Y, initial_state
from diacube.ekf.updates import camera_rows, delta_rows
from diacube.factors.epsilon import epsilon_residual
from diacube.frames import DEFAULT_SECONDARY_AXIS_B, default_R_bc
from diacube.sensors import SensorSpec
from diacube.testing import numerical_jacobian
from diacube.units import DEG, DPH

JAC_TOL = 1e-6
"""Analytic vs central-difference Jacobian, absolute (rad per unit)."""
NOISE_TOL_RAD2 = 1e-13
"""Mapped measurement covariance vs its numerical mapping, rad^2."""
ZERO_TOL_RAD = 1e-12
"""Residual at the truth, rad (rounding only)."""


def _camera_case(rng, angle_deg):
    R_bc = default_R_bc()
    R_ref = so3.exp(rng.normal(0, 1.0, 3))
    R_test = R_ref @ so3.exp(np.radians(angle_deg) * rng.standard_normal(3))
    f_e = 0.01 * rng.standard_normal()
    theta_true = so3.log(R_bc.T @ R_ref.T @ R_test @ R_bc)
    theta_meas = theta_true / np.array([1 + f_e, 1 + f_e, 1.0]) + 1e-4 * rng.standard_normal(3)
    return R_bc, R_ref, R_test, f_e, theta_meas


def _residual(theta, cov, R_bc, R_ref, R_test, f_e):
    return epsilon_residual(R_ref[None], R_test[None], theta[None], cov[None], f_e, R_bc)[0][0]


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("angle_deg", [0.0, 1e-4, 15.0])
def test_camera_rows_are_the_epsilon_constraint_on_the_error_state(seed, angle_deg):
    """Near-identity and large relative rotations; the clone sits after the base state."""
    rng = np.random.default_rng(seed)
    R_bc, R_ref, R_test, f_e, theta = _camera_case(rng, angle_deg)
    cov = np.diag([1e-8, 2e-8, 5e-8])
    st = initial_state(SensorSpec(), R_test)
    st.f_e = f_e
    st.add_clone(0.0, np.zeros((3, 3)))
    slot = st.clone_slot[0.0]
    H, innovation, R = camera_rows(st, slot, theta, cov, R_bc, R_ref)
    assert H.shape == (3, len(st.x)) and innovation.shape == (3,) and R.shape == (3, 3)
    r0 = _residual(theta, cov, R_bc, R_ref, R_test, f_e)
    assert_allclose(innovation, -r0, rtol=0, atol=ZERO_TOL_RAD)

    def r_att(d):
        return _residual(theta, cov, R_bc, R_ref, R_test @ so3.exp(d), f_e)

    def r_clone(d):
        return _residual(theta, cov, R_bc, R_ref @ so3.exp(d), R_test, f_e)

    def r_fe(d):
        return _residual(theta, cov, R_bc, R_ref, R_test, f_e + d[0])

    def r_meas(d):
        return _residual(theta + d, cov, R_bc, R_ref, R_test, f_e)

    z3 = np.zeros(3)
    assert_allclose(H[:, ATT], numerical_jacobian(r_att, z3), rtol=0, atol=JAC_TOL)
    clone = H[:, slot : slot + 3]
    assert_allclose(clone, numerical_jacobian(r_clone, z3), rtol=0, atol=JAC_TOL)
    assert_allclose(H[:, FE], numerical_jacobian(r_fe, np.zeros(1))[:, 0], rtol=0, atol=JAC_TOL)
    others = np.ones(len(st.x), dtype=bool)
    others[[0, 1, 2, FE, slot, slot + 1, slot + 2]] = False
    assert not H[:, others].any()
    J_meas = numerical_jacobian(r_meas, z3)
    assert_allclose(R, J_meas @ cov @ J_meas.T, rtol=0, atol=NOISE_TOL_RAD2)


def test_camera_residual_is_zero_at_the_truth():
    rng = np.random.default_rng(11)
    R_bc, R_ref, R_test, f_e, _ = _camera_case(rng, 10.0)
    cov = np.eye(3) * 1e-8
    theta_true = so3.log(R_bc.T @ R_ref.T @ R_test @ R_bc)
    theta_meas = theta_true / np.array([1 + f_e, 1 + f_e, 1.0])
    r = _residual(theta_meas, cov, R_bc, R_ref, R_test, f_e)
    assert_allclose(r, np.zeros(3), rtol=0, atol=ZERO_TOL_RAD)
    # a focal error changes only the components perpendicular to the optical axis
    r_wrong = _residual(theta_meas, cov, R_bc, R_ref, R_test, 0.0)
    assert np.linalg.norm(r_wrong) > 0.5 * abs(f_e) * np.linalg.norm(theta_true[:2])


@pytest.mark.parametrize("seed", range(3))
def test_right_jacobian_inverse_is_the_inverse(seed):
    phi = np.random.default_rng(seed).normal(0, 0.7, 3)
    for p in (phi, phi * 1e-6):
        assert_allclose(
            so3.right_jacobian_inv_one(p) @ so3.right_jacobian(p), np.eye(3), rtol=0, atol=1e-12
        )


def test_delta_rows_are_linear_in_the_errors():
    """z = y - H ds_h + T db_h with y = a . int (omega_true - omega_c) (patent eq. 3 integrated)."""
    rng = np.random.default_rng(12)
    a = DEFAULT_SECONDARY_AXIS_B
    T = 0.1
    sigma_h = 1e-6
    omega_true = np.radians(20.0) * rng.standard_normal(3)
    s, b = np.array([3e-3, -4e-3, 2e-3]), np.array([10.0, -20.0, 5.0]) * DPH
    s_h, b_h = 8e-6, 0.01 * DPH
    omega_meas = (omega_true + b) / (1 + s)
    omega_h = (a @ omega_true + b_h) / (1 + s_h)
    st = initial_state(SensorSpec(), np.eye(3))
    st.s, st.b_g, st.s_h, st.b_h = s, b, s_h, b_h
    _, z_true, _ = delta_rows(st, omega_meas * T, omega_h * T, T, a, sigma_h)
    assert abs(z_true[0]) < 1e-15
    st.s, st.b_g, st.s_h, st.b_h = s - 1e-4, b + 2 * DPH, s_h - 3e-6, b_h + 0.004 * DPH
    H, z, R = delta_rows(st, omega_meas * T, omega_h * T, T, a, sigma_h)
    omega_c = (1 + st.s) * omega_meas - st.b_g
    y = a @ (omega_true - omega_c) * T
    c_sh, c_bh = H[0, SH], H[0, BH]
    expected = y + c_sh * (s_h - st.s_h) + c_bh * (b_h - st.b_h)
    assert_allclose(z[0], expected, rtol=0, atol=1e-15)
    assert_allclose([H[0, Y], c_sh, c_bh], [1.0, -omega_h * T, T], rtol=0, atol=1e-18)
    assert np.count_nonzero(H) == 3
    assert_allclose(R[0, 0], sigma_h**2 * T, rtol=1e-6, atol=0)
    assert abs(c_sh * (s_h - st.s_h)) > 1e-12 * DEG
