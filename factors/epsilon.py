"""Epsilon factor: camera relative rotation vs the attitude keyframes (patent eq. 7-8, docs/design.md §3).

The camera measures, with its nominal focal, the rotation between its reference and test
images scaled by ``F(f_e)^-1``, ``F(f_e) = diag(1 + f_e, 1 + f_e, 1)`` (patent claim 12:
focal error), plus noise of covariance C (camera frame, from the frontend, grows as
confidence falls): ``theta_meas = F^-1 Log(D) + n``, ``D = R_bc^T R_i^T R_j R_bc``. The
residual is that model's prediction minus the measurement,

``r = F(f_e)^-1 phi - theta_meas``, ``phi = Log(D)``, covariance C,

so the noise enters additively and the focal error scales the predicted rotation, not the
noisy measurement: a residual that scales the measurement (``Log(Exp(F theta_meas)^T D)``)
makes ``f_e`` a regressor on noise (errors-in-variables) and biases it by about
``-sigma^2 / (theta^2 + sigma^2)``, -8 % on a staring camera (docs/estimator_consistency.md
§6). With right perturbations ``R_i Exp(a)``, ``R_j Exp(b)``:
``dr/db = F^-1 Jr^-1(phi) R_bc^T``, ``dr/da = -F^-1 Jr^-1(phi) D^T R_bc^T``,
``dr/df_e = -diag(1, 1, 0) phi / (1 + f_e)^2``, zero where the camera does not rotate.
"""

import numpy as np

from diacube import so3
from diacube.factors.rows import F_E, THETA_A, THETA_B, Rows

_PERP = np.array([1.0, 1.0, 0.0])


def focal_scaling(f_e: float) -> np.ndarray:
    """``diag(F(f_e))`` as a vector (3,)."""
    return np.array([1.0 + f_e, 1.0 + f_e, 1.0])


def epsilon_residual(
    R_i: np.ndarray,
    R_j: np.ndarray,
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    f_e: float,
    R_bc: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Residuals ``r = F(f_e)^-1 Log(R_bc^T R_i^T R_j R_bc) - theta_meas`` of n camera
    measurements (module docstring).

    Args:
        R_i, R_j: ``R_nb`` at the reference and test times, (n, 3, 3).
        theta_meas_c: measured rotation vectors (nominal focal), rad, (n, 3).
        cov_c_rad2: their covariances, rad^2, (n, 3, 3).
        f_e: focal error (fraction).
        R_bc: camera-to-body rotation, (3, 3).

    Returns:
        r (n, 3); d r / d th_i, d r / d th_j (n, 3, 3); d r / d f_e (n, 3);
        residual covariance (n, 3, 3), the measurement's.
    """
    D = R_bc.T @ np.swapaxes(R_i, -1, -2) @ R_j @ R_bc
    phi = so3.log(D)
    unscale = 1.0 / focal_scaling(f_e)
    r = unscale * phi - theta_meas_c
    A = unscale[:, None] * so3.right_jacobian_inv(phi)
    J_j = A @ R_bc.T
    J_i = -A @ np.swapaxes(D, -1, -2) @ R_bc.T
    J_f = -(phi * _PERP) / (1.0 + f_e) ** 2
    return r, J_i, J_j, J_f, np.array(cov_c_rad2, dtype=float, copy=True)


def focal_jacobian(r: np.ndarray, theta_meas_c: np.ndarray, f_e: np.ndarray) -> np.ndarray:
    """``dr/df_e = -diag(1, 1, 0) phi / (1 + f_e)^2`` (n, 3) from residuals ``r`` (n, 3) of
    the form ``F(f_e)^-1 phi - theta_meas`` (this module's and the exposure-time one's,
    :mod:`diacube.factors.time_offset`), ``phi = F (r + theta_meas)``: the column wherever the
    residual is known, e.g. at a point moved from the linearisation point to first order.

    Args:
        r: residuals (n, 3); theta_meas_c: the measurements (n, 3), rad; f_e: (n,).
    """
    return -(r + theta_meas_c) * _PERP / (1.0 + np.asarray(f_e, dtype=float))[:, None]


def epsilon_rows(
    R_i: np.ndarray,
    R_j: np.ndarray,
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    f_e: float,
    R_bc: np.ndarray,
) -> Rows:
    """The 3 rows of n camera measurements (arguments of :func:`epsilon_residual`).

    Returns:
        Rows on ``theta_a`` (reference, t_i), ``theta_b`` (test, t_j) and ``f_e``, with the
        measurement covariance as the residual's.
    """
    r, J_i, J_j, J_f, cov = epsilon_residual(R_i, R_j, theta_meas_c, cov_c_rad2, f_e, R_bc)
    return Rows(r, {THETA_A: J_i, THETA_B: J_j, F_E: J_f[:, :, None]}, cov)
