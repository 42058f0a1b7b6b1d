"""Gyro factor: preintegrated corrected primary rates between two attitude keyframes.

docs/design.md §3 (Forster et al. 2017 on-manifold preintegration, extended to the scale factor and
misalignment). Corrected rate (patent eq. 2):
``omega_i = (I + diag(s) + M) omega_meas_i - b_g = omega_meas_i + G(omega_meas_i) p - b_g``,
with ``p = [s (3), m (6)]`` and ``m = [M01, M02, M10, M12, M20, M21]``. Over one interval
``dR = prod_i Exp(omega_i dt_i)``; to first order around the preintegration point
``dR(p + dp, b + db) = dR Exp(J_p dp + J_b db)`` with the recursions, per sample,

``J_b <- E_i^T J_b - Jr_i dt_i``,  ``J_p <- E_i^T J_p + Jr_i G_i dt_i``,
``Sigma <- E_i^T Sigma E_i + Jr_i Jr_i^T sigma^2 dt_i`` (ARW density sigma, rad/sqrt(s)),
``c <- E_i^T c + Jr_i a sigma^2 dt_i`` (covariance with the delta residual, axis a),

``E_i = Exp(omega_i dt_i)``, ``Jr_i = Jr(omega_i dt_i)``: ``d/ds`` accumulates like ``d/db``
weighted by ``diag(omega_meas)``. Earth rate (docs/design.md §2): ``R_{k+1} = Exp(-w_ie dT) R_k dR``,
so the residual is ``r = Log(dR(p, b)^T R_k^T Exp(w_ie dT) R_{k+1})`` with right-perturbation
Jacobians ``dr/dth_{k+1} = Jr^-1(r)``, ``dr/dth_k = -Jr^-1(r) D^T`` (``D = R_k^T E R_{k+1}``),
``dr/du = -Jr^-1(r) Exp(r)^T Jr(u)`` for ``u = J_p dp + J_b db``.
"""

from dataclasses import dataclass

import numpy as np

from diacube import so3
from diacube.factors.rows import B_G, THETA_A, THETA_B, P, Rows

N_PRIMARY_PARAMS = 9
"""Length of p = [s (3), m (6)]."""
COV_FLOOR_RAD2 = 1e-20
"""Added to the gyro and delta covariances so a zero-ARW data sheet stays solvable."""
_M_INDEX = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def correction_matrix(p: np.ndarray) -> np.ndarray:
    """``I + diag(s) + M`` from ``p = [s, m]``: (..., 9) -> (..., 3, 3)."""
    p = np.asarray(p, dtype=float)
    C = np.zeros((*p.shape[:-1], 3, 3))
    C[..., [0, 1, 2], [0, 1, 2]] = 1.0 + p[..., :3]
    for j, (r, c) in enumerate(_M_INDEX):
        C[..., r, c] = p[..., 3 + j]
    return C


def rate_jacobian(omega_meas_b: np.ndarray) -> np.ndarray:
    """``G(omega)`` with ``C(p) omega = omega + G(omega) p``: (..., 3) -> (..., 3, 9)."""
    w = np.asarray(omega_meas_b, dtype=float)
    G = np.zeros((*w.shape[:-1], 3, N_PRIMARY_PARAMS))
    for i in range(3):
        G[..., i, i] = w[..., i]
    for j, (r, c) in enumerate(_M_INDEX):
        G[..., r, 3 + j] = w[..., c]
    return G


@dataclass(frozen=True, eq=False)
class Preintegrated:
    """Preintegrated primaries over n intervals (all arrays stacked on the first axis).

    Attributes:
        dR: (n, 3, 3) preintegrated rotation at the preintegration point.
        J_b: (n, 3, 3) d Log / d b_g.
        J_p: (n, 3, 9) d Log / d p.
        cov: (n, 3, 3) ARW covariance of the rotation error, rad^2.
        cross_h: (n, 3) covariance of the rotation error with the delta residual, rad^2.
        dT: (n,) interval lengths, s.
    """

    dR: np.ndarray
    J_b: np.ndarray
    J_p: np.ndarray
    cov: np.ndarray
    cross_h: np.ndarray
    dT: np.ndarray


def preintegrate(
    omega_meas_b: np.ndarray,
    dt_s: np.ndarray,
    p: np.ndarray,
    b_g: np.ndarray,
    arw_radprs: float,
    axis_b: np.ndarray,
) -> Preintegrated:
    """Preintegrate n intervals at once (zero ``dt`` pads unequal sample counts).

    Args:
        omega_meas_b: raw primary rates, rad/s, (n, L, 3).
        dt_s: segment lengths, s, (n, L); 0 marks padding.
        p: preintegration point of [s, m], (9,).
        b_g: preintegration point of the drift per interval, rad/s, (n, 3).
        arw_radprs: primary angle random walk, rad/sqrt(s).
        axis_b: secondary axis a_b (for the delta cross-covariance), (3,).
    """
    w = omega_meas_b @ correction_matrix(p).T - b_g[:, None, :]
    dt = dt_s[..., None, None]
    E, Jr = so3.exp_and_right_jacobian(w * dt_s[..., None])
    # The recursions unrolled: with the prefix products P_i = E_1 ... E_i, each
    # J <- E_i^T J + A_i sums to J = P_L^T sum_i P_i A_i (and Sigma likewise on both sides).
    P = np.swapaxes(so3.cumulative_products(np.swapaxes(E, 0, 1)), 0, 1)
    dR = P[:, -1]
    dRt = np.swapaxes(dR, 1, 2)
    q = arw_radprs**2
    PJr = P @ Jr
    J_b = dRt @ np.sum(PJr * -dt, axis=1)
    J_p = dRt @ np.sum(PJr @ rate_jacobian(omega_meas_b) * dt, axis=1)
    cov = dRt @ np.sum(PJr @ np.swapaxes(PJr, 2, 3) * (q * dt), axis=1) @ dR
    cross = np.einsum("nij,nj->ni", dRt, np.sum(PJr @ axis_b * (q * dt_s[..., None]), axis=1))
    return Preintegrated(dR, J_b, J_p, cov, cross, dt_s.sum(axis=1))


def gyro_residual(
    R_k: np.ndarray,
    R_k1: np.ndarray,
    dR: np.ndarray,
    u: np.ndarray,
    E_k: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Residual ``r = Log((dR Exp(u))^T R_k^T E_k R_k1)`` and its Jacobians (stacked, (n, ...)).

    Args:
        R_k, R_k1: attitudes ``R_nb`` at the two keyframes, (n, 3, 3).
        dR: preintegrated rotation at the preintegration point, (n, 3, 3).
        u: first-order correction ``J_p dp + J_b db``, rad, (n, 3).
        E_k: ``Exp(omega_ie_n dT)``, (n, 3, 3) or (3, 3).

    Returns:
        r (n, 3); d r / d th_k, d r / d th_k1 (right perturbations), d r / d u, each (n, 3, 3).
    """
    D = np.swapaxes(R_k, -1, -2) @ E_k @ R_k1
    Q = dR @ so3.exp(u)
    rot = np.swapaxes(Q, -1, -2) @ D
    r = so3.log(rot)
    Jri = so3.right_jacobian_inv(r)
    J_k = -Jri @ np.swapaxes(D, -1, -2)
    J_u = -Jri @ np.swapaxes(rot, -1, -2) @ so3.right_jacobian(u)
    return r, J_k, Jri, J_u


def gyro_rows(
    pre: Preintegrated,
    R_k: np.ndarray,
    R_k1: np.ndarray,
    p: np.ndarray,
    b_g: np.ndarray,
    p_pre: np.ndarray,
    b_pre: np.ndarray,
    E_k: np.ndarray,
) -> Rows:
    """The 3 rows of the gyro factors of n intervals at a linearisation point (module doc).

    ``u = J_p (p - p_pre) + J_b (b_g - b_pre)``; ``d r / d b_g = (d r / d u) J_b``,
    ``d r / d p = (d r / d u) J_p``; covariance ``Sigma + COV_FLOOR_RAD2 I``.

    Args:
        pre: preintegration of the n intervals, done at ``p_pre`` (9,) and ``b_pre`` (n, 3).
        R_k, R_k1: attitudes ``R_nb`` at the two keyframes, (n, 3, 3).
        p: [s, m] at the linearisation point, (n, 9).
        b_g: drift at ``t_k``, rad/s, (n, 3).
        E_k: ``Exp(omega_ie_n dT)``, (n, 3, 3).

    Returns:
        Rows on ``theta_a`` (t_k), ``theta_b`` (t_k+1), ``b_g`` and ``p``.
    """
    u = np.einsum("nij,nj->ni", pre.J_p, p - p_pre)
    u += np.einsum("nij,nj->ni", pre.J_b, b_g - b_pre)
    r, J_k, J_k1, J_u = gyro_residual(R_k, R_k1, pre.dR, u, E_k)
    return Rows(
        r,
        {THETA_A: J_k, THETA_B: J_k1, B_G: J_u @ pre.J_b, P: J_u @ pre.J_p},
        pre.cov + COV_FLOOR_RAD2 * np.eye(3),
    )
