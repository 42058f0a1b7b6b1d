"""Epsilon factor: camera relative rotation vs the attitude keyframes (patent eq. 7-8, docs/design.md §3).

``r = F^-1 e``, ``e = Log(Exp(F(f_e) theta_meas)^T R_bc^T R_nb_i^T R_nb_j R_bc)``,
``F(f_e) = diag(1 + f_e, 1 + f_e, 1)`` (patent claim 12: focal error). With ``Z = Exp(F theta)``,
``D = R_bc^T R_i^T R_j R_bc`` and right perturbations ``R_i Exp(a)``, ``R_j Exp(b)``:
``de/db = Jr^-1(e) R_bc^T``, ``de/da = -Jr^-1(e) D^T R_bc^T``,
``de/df_e = -Jr^-1(e) Exp(e)^T Jr(F theta) diag(1, 1, 0) theta``; ``dr/df_e = F^-1 de/df_e
- diag(1, 1, 0) e / (1 + f_e)^2``. The measurement covariance C (camera frame, from the
frontend, grows as confidence falls) maps to ``e`` through
``B = Jr^-1(e) Exp(e)^T Jr(F theta) F``, so ``Sigma_r = F^-1 B C B^T F^-1``.

Why ``F^-1``: the noise is in ``theta_meas``, so ``e`` at the truth is about ``F n`` and its
covariance grows with ``(1 + f_e)^2``. A least-squares cost on ``e`` with that covariance
held at the linearisation point pays less for noise the smaller ``1 + f_e`` is and pulls
``f_e`` negative by about ``-sigma^2 / theta^2`` (errors in variables; on the ``stare``
scenario, whose relative rotations are a few noise sigmas, -12 % in 60 s against a 0.94 %
sigma). ``r = F^-1 e`` is about ``n`` at the truth: a residual in measurement space whose
covariance is, to first order, free of ``f_e`` (docs/estimator_consistency.md).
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
    """Residuals of n camera measurements.

    Args:
        R_i, R_j: ``R_nb`` at the reference and test times, (n, 3, 3).
        theta_meas_c: measured rotation vectors (nominal focal), rad, (n, 3).
        cov_c_rad2: their covariances, rad^2, (n, 3, 3).
        f_e: focal error (fraction).
        R_bc: camera-to-body rotation, (3, 3).

    Returns:
        r (n, 3); d r / d th_i, d r / d th_j (n, 3, 3); d r / d f_e (n, 3);
        residual covariance (n, 3, 3) (module docstring).
    """
    phi = theta_meas_c * focal_scaling(f_e)
    Z, Jr_phi = so3.exp_and_right_jacobian(phi)
    D = R_bc.T @ np.swapaxes(R_i, -1, -2) @ R_j @ R_bc
    rot = np.swapaxes(Z, -1, -2) @ D
    e = so3.log(rot)
    Jri = so3.right_jacobian_inv(e)
    inv = 1.0 / focal_scaling(f_e)
    J_j = inv[:, None] * (Jri @ R_bc.T)
    J_i = -inv[:, None] * (Jri @ np.swapaxes(D, -1, -2) @ R_bc.T)
    B = Jri @ np.swapaxes(rot, -1, -2) @ Jr_phi
    J_f = -inv * (B @ (theta_meas_c * _PERP)[..., None])[..., 0] - _PERP * e / (1.0 + f_e) ** 2
    Bf = inv[:, None] * B * focal_scaling(f_e)[None, None, :]
    cov = Bf @ cov_c_rad2 @ np.swapaxes(Bf, -1, -2)
    return e * inv, J_i, J_j, J_f, cov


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
        measurement covariance mapped to the residual.
    """
    r, J_i, J_j, J_f, cov = epsilon_residual(R_i, R_j, theta_meas_c, cov_c_rad2, f_e, R_bc)
    return Rows(r, {THETA_A: J_i, THETA_B: J_j, F_E: J_f[:, :, None]}, cov)
