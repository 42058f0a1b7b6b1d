"""The filter's two observations: delta over a loop interval and the camera relative rotation.

Delta (patent eq. 3, fig. 4-5 steps 202-208; docs/design.md §3): over the loop interval
``[t_a, t_b]`` of length ``T`` with ``Omega = int omega_meas dt`` and ``H = int omega_h dt``,
``z = (1 + s_h_hat) H - b_h_hat T - a_b . ((1 + s_hat) * Omega - b_hat T)
= y - H ds_h + T db_h + v``, ``v ~ N(0, sigma_h^2 T)``, where ``y`` is the accumulator state
of :mod:`diacube.ekf.propagation`.

Camera (patent eq. 7-8, fig. 4-5 steps 205-206; convention of diacube/relative_rotations.py):
``Exp(F(f_e) theta_meas_c) = R_bc^T R_nb(t_ref)^T R_nb(t_test) R_bc``,
``F(f_e) = diag(1 + f_e, 1 + f_e, 1)``. With the nominal attitudes, the clone error
``c`` at ``t_ref`` and the current error ``dtheta`` (right perturbations) the residual is
``r = Log(Exp(F theta_meas)^T Exp(-R_bc^T c) R_rel Exp(R_bc^T dtheta))``,
``R_rel = R_bc^T R_ref^T R_test R_bc``; it is zero for the true state.
"""

from dataclasses import dataclass

import numpy as np

from diacube import so3

_EYE3 = np.eye(3)


@dataclass(frozen=True, eq=False)
class CameraLinearization:
    """Camera residual at the nominal state and its Jacobians.

    Attributes:
        r0: residual at zero error, rad, (3,).
        J_att: w.r.t. the current attitude error ``dtheta`` (t_test), (3, 3).
        J_clone: w.r.t. the clone error ``c`` (t_ref), (3, 3).
        J_fe: w.r.t. the focal error ``f_e``, (3,).
        R_noise: covariance of the residual from ``cov_c_rad2``, rad^2, (3, 3).
    """

    r0: np.ndarray
    J_att: np.ndarray
    J_clone: np.ndarray
    J_fe: np.ndarray
    R_noise: np.ndarray


def camera_residual(
    theta_meas_c: np.ndarray,
    R_bc: np.ndarray,
    R_nb_ref: np.ndarray,
    R_nb_test: np.ndarray,
    f_e: float,
) -> np.ndarray:
    """``Log(Exp(F(f_e) theta_meas_c)^T R_bc^T R_ref^T R_test R_bc)`` (module doc), rad, (3,)."""
    F = np.array([1.0 + f_e, 1.0 + f_e, 1.0])
    R_rel = R_bc.T @ R_nb_ref.T @ R_nb_test @ R_bc
    return so3.log_one(so3.exp_one(F * theta_meas_c).T @ R_rel)


def linearize_camera(
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    R_bc: np.ndarray,
    R_nb_ref: np.ndarray,
    R_nb_test: np.ndarray,
    f_e: float,
) -> CameraLinearization:
    """Residual and Jacobians of the camera observation (module doc).

    ``d r / d dtheta = Jr^-1(r0) R_bc^T``; ``d r / d c = -Jr^-1(r0) R_rel^T R_bc^T``;
    ``d r / d f_e = -Jr^-1(r0) Exp(r0)^T Jr(phi) u``, ``phi = F theta_meas``,
    ``u = diag(1, 1, 0) theta_meas``; the measurement noise maps through
    ``d r / d theta_meas = -Jr^-1(r0) Exp(r0)^T Jr(phi) F``.

    Args:
        theta_meas_c: measured rotation vector (reference camera frame), rad, (3,).
        cov_c_rad2: its covariance, rad^2, (3, 3).
        R_bc: camera-to-body rotation, (3, 3).
        R_nb_ref, R_nb_test: nominal attitudes at the reference and test times, (3, 3).
        f_e: current focal-error estimate (fraction).
    """
    F = np.array([1.0 + f_e, 1.0 + f_e, 1.0])
    phi = F * theta_meas_c
    E_phi, Jr_phi = so3.exp_and_right_jacobian_one(phi)
    R_rel = R_bc.T @ R_nb_ref.T @ R_nb_test @ R_bc
    E0 = E_phi.T @ R_rel
    r0 = so3.log_one(E0)
    Jinv = so3.right_jacobian_inv_one(r0)
    J_meas = -Jinv @ E0.T @ Jr_phi
    u = np.array([theta_meas_c[0], theta_meas_c[1], 0.0])
    J_theta = J_meas * F
    return CameraLinearization(
        r0=r0,
        J_att=Jinv @ R_bc.T,
        J_clone=-Jinv @ R_rel.T @ R_bc.T,
        J_fe=J_meas @ u,
        R_noise=J_theta @ cov_c_rad2 @ J_theta.T,
    )


def delta_observation(
    omega_meas_integral_b_rad: np.ndarray,
    omega_h_integral_rad: float,
    duration_s: float,
    s: np.ndarray,
    b_g_radps: np.ndarray,
    s_h: float,
    b_h_radps: float,
    axis_b: np.ndarray,
) -> tuple[float, float, float]:
    """Integrated delta of one loop interval and its coefficients on ``ds_h`` and ``db_h``.

    ``z = (1 + s_h) H - b_h T - a_b . ((1 + s) * Omega - b_g T)`` and
    ``z = y - H ds_h + T db_h + v`` (patent eq. 3 integrated, steps 204-208; module doc).

    Args:
        omega_meas_integral_b_rad: ``Omega``, integral of the raw primary rate, rad, (3,).
        omega_h_integral_rad: ``H``, integral of the raw secondary rate, rad.
        duration_s: ``T``, s.
        s, b_g_radps: primary scale-factor and drift estimates, (3,).
        s_h, b_h_radps: secondary scale-factor and drift estimates.
        axis_b: secondary axis, (3,).

    Returns:
        ``(z, dz/d ds_h, dz/d db_h)``; the coefficient of ``y`` is 1.
    """
    corrected_primary = (1.0 + s) * omega_meas_integral_b_rad - b_g_radps * duration_s
    z = (1.0 + s_h) * omega_h_integral_rad - b_h_radps * duration_s - axis_b @ corrected_primary
    return float(z), -float(omega_h_integral_rad), float(duration_s)
