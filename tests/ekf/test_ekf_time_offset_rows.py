"""EKF camera rows at the exposure times (time-offset state): against central differences."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.ekf.state import ATT, N_BASE, TAU, initial_state
from diacube.ekf.updates import camera_rows
from diacube.frames import default_R_bc
from diacube.sensors import SensorSpec
from diacube.testing import numerical_jacobian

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


@pytest.mark.parametrize("seed", range(3))
def test_camera_rows_with_latency_match_numerical_derivatives(seed):
    """Camera rows at the exposure times: residual ``-innovation`` against right perturbations
    of the current attitude and the clone, and against the latency (constant rates over it,
    so ``phi = omega tau`` exactly)."""
    rng = np.random.default_rng(seed)
    R_bc, R_ref, R_test, f_e, theta = _camera_case(rng, 15.0)
    w_ref, w_test = 0.3 * rng.standard_normal(3), 0.3 * rng.standard_normal(3)
    tau0 = 0.02
    cov = np.diag([1e-8, 2e-8, 5e-8])

    def rows(R_ref_, R_test_, tau):
        st = initial_state(SensorSpec(), R_test_, time_offset=True)
        st.f_e = f_e
        st.add_clone(0.0, np.zeros((3, 3)))
        return camera_rows(
            st, N_BASE, theta, cov, R_bc, R_ref_, (w_ref * tau, w_test * tau, w_ref, w_test)
        )

    H = rows(R_ref, R_test, tau0)[0]

    def resid(R_ref_, R_test_, tau):
        return -rows(R_ref_, R_test_, tau)[1]

    N_att = numerical_jacobian(lambda d: resid(R_ref, R_test @ so3.exp(d), tau0), np.zeros(3))
    N_clone = numerical_jacobian(lambda d: resid(R_ref @ so3.exp(d), R_test, tau0), np.zeros(3))
    N_tau = numerical_jacobian(lambda t: resid(R_ref, R_test, t[0]), np.array([tau0]))
    assert_allclose(H[:, ATT], N_att, rtol=0, atol=JAC_TOL)
    assert_allclose(H[:, N_BASE : N_BASE + 3], N_clone, rtol=0, atol=JAC_TOL)
    assert_allclose(H[:, TAU], N_tau[:, 0], rtol=0, atol=JAC_TOL)
