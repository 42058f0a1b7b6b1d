"""Batched propagation of the nominal attitude and the error state over one filter interval.

Kinematics (docs/design.md §2, diacube/streams.py sample convention): with the rate ``omega_k``
held over substep k of length ``dt_k``,
``R_nb(k+1) = Exp(-omega_ie_n dt_k) R_nb(k) Gamma_k``, ``Gamma_k = Exp(phi_k)``,
``phi_k = omega_int_k dt_k``. The Earth-rate factor is on the left and commutes with itself,
so over an interval starting at substep 0
``R_nb(k) = Exp(-omega_ie_n (t_k - t_0)) R_nb(0) dR_k``, ``dR_k = Gamma_0 ... Gamma_{k-1}``.

Integrated rate (patent claim 14 correction, fig. 6 recomposition with ``kappa = 1``):
``omega_c = (1 + s_hat) * omega_meas - b_hat``,
``omega_hc = (1 + s_h_hat) omega_h - b_h_hat``,
``omega_int = omega_c + kappa a_b (omega_hc - a_b . omega_c)``.

Error state with the right (body) attitude perturbation ``R_true = R_nom Exp(dtheta)`` and
sensor errors ``x_e = [ds (3), db (3), ds_h, db_h]`` (true minus estimated):
``omega_true - omega_int = B (D_k ds - db - n_p) + kappa a_b (omega_h ds_h - db_h - n_h)``,
``B = I - kappa a_b a_b^T``, ``D_k = diag(omega_meas_k)``; per substep
``dtheta_{k+1} = Gamma_k^T dtheta_k + Jr(phi_k) (A_k x_e + noise) dt_k``, so over the interval
(closed form, no per-sample loop)
``dtheta_K = dR_K^T (dtheta_0 + sum_k M_k (A_k x_e + noise_k) dt_k)``,
``M_k = dR_{k+1} Jr(phi_k) = dR_k Jl(phi_k)``, taken as ``(dR_k + dR_{k+1}) / 2`` (the same to
``O(phi^2)``, about 1e-6 for gyro substeps), so the primary noise covariance of the attitude
is ``sigma_p^2 T I`` up to the recomposed axis.
The delta accumulator ``y = int a_b . (omega_true - omega_c) dt = int a_b . (D ds - db - n_p) dt``
shares the primary noise ``n_p`` with the attitude error (exact cross-covariance).

``D_k = diag(omega_meas_k)`` carries the same primary noise ``n_p`` as the process noise of
that substep: the scale factors would regress on noise (errors in variables, -3.5 to -4.6
standard errors on a 40-s stare; docs/estimator_consistency.md §9, §11). Where the secondary
covers the substep the filter passes ``D_k`` from a proxy of the true raw rate instead, the
measured rate with its ``a_b`` component replaced by the secondary's,
``omega_meas + a_b (omega_hc + a_b . b_hat - a_b . omega_meas)`` (to first order in the
errors): its remaining noise, across ``a_b``, is independent of the ``a_b`` noise the delta
measures. ``(D_meas - D_proxy) ds`` is then a second-order term (noise times error) left out.
"""

from dataclasses import dataclass

import numpy as np

from diacube import so3

N_SENSOR_ERRORS = 8
"""Columns of ``x_e``: ds (3), db (3), ds_h, db_h."""


_EYE3 = np.eye(3)


@dataclass(frozen=True, eq=False)
class IntervalPropagation:
    """Nominal attitude increments and the error-state transition over one interval.

    Attributes:
        omega_int_b_radps: integrated (corrected or recomposed) rate per substep, (K, 3).
        omega_c_b_radps: corrected primary rate per substep, (K, 3).
        dR: body rotation from the interval start to each substep boundary, (K + 1, 3, 3)
            (``dR[0] = I``).
        Phi_att: ``dR_K^T``, (3, 3).
        Phi_att_e: attitude error w.r.t. ``x_e``, (3, 8).
        Phi_y_e: delta accumulator w.r.t. ``x_e``, (8,).
        Q_att_y: noise covariance of ``[dtheta_K, y_K]``, (4, 4).
    """

    omega_int_b_radps: np.ndarray
    omega_c_b_radps: np.ndarray
    dR: np.ndarray
    Phi_att: np.ndarray
    Phi_att_e: np.ndarray
    Phi_y_e: np.ndarray
    Q_att_y: np.ndarray


def propagate_interval(
    dt_s: np.ndarray,
    omega_meas_b_radps: np.ndarray,
    omega_h_radps: np.ndarray,
    kappa: np.ndarray,
    s: np.ndarray,
    b_g_radps: np.ndarray,
    s_h: float,
    b_h_radps: float,
    axis_b: np.ndarray,
    sigma_p_rad_rts: float,
    sigma_h_rad_rts: float,
    omega_regressor_b_radps: np.ndarray | None = None,
) -> IntervalPropagation:
    """Propagate nominal attitude and error state over K substeps in closed form (module doc).

    Args:
        dt_s: substep lengths, s, (K,).
        omega_meas_b_radps: raw primary rate held over each substep, rad/s, (K, 3).
        omega_h_radps: raw secondary rate averaged over each substep, rad/s, (K,)
            (zeros where there is no secondary).
        kappa: 1 where the recomposed triad is integrated (fig. 6), else 0, (K,).
        s, b_g_radps: current primary scale-factor (fraction) and drift (rad/s) estimates, (3,).
        s_h, b_h_radps: current secondary scale-factor and drift estimates.
        axis_b: secondary axis ``a_b`` (unit, b frame), (3,).
        sigma_p_rad_rts: primary angle random walk, rad/sqrt(s).
        sigma_h_rad_rts: secondary angle random walk, rad/sqrt(s).
        omega_regressor_b_radps: the rates ``D_k`` of the scale-factor columns, (K, 3); None:
            the measured ones (the exact derivative of the nominal integration). A noise-free
            proxy keeps the primaries' noise out of the regressor (module doc).
    """
    a = axis_b
    omega_c = (1.0 + s) * omega_meas_b_radps - b_g_radps
    recompose = bool(kappa.any())
    if recompose:
        omega_hc = (1.0 + s_h) * omega_h_radps - b_h_radps
        omega_int = omega_c + (kappa * (omega_hc - omega_c @ a))[:, None] * a
    else:
        omega_int = omega_c
    P = so3.cumulative_products(so3.exp(omega_int * dt_s[:, None]))
    n = len(dt_s)
    dR = np.empty((n + 1, 3, 3))
    dR[0] = _EYE3
    dR[1:] = P
    M = 0.5 * (dR[:-1] + P)  # dR_k Jl(phi_k) to O(phi^2)
    RT = P[-1].T
    T = dt_s.sum()
    Mdt_sum = (dt_s @ M.reshape(n, 9)).reshape(3, 3)
    Phi_att_e = np.zeros((3, N_SENSOR_ERRORS))
    D = omega_meas_b_radps if omega_regressor_b_radps is None else omega_regressor_b_radps
    Phi_att_e[:, 0:3] = _sum_columns_scaled(M, dt_s[:, None] * D)
    Phi_att_e[:, 3:6] = -Mdt_sum
    sp2, sh2 = sigma_p_rad_rts**2, sigma_h_rad_rts**2
    Q_int = sp2 * T * _EYE3
    cross = sp2 * (Mdt_sum @ a)
    if recompose:
        Ma = M @ a
        kMa = Ma * (kappa * dt_s)[:, None]
        Phi_att_e[:, 0:3] -= kMa.T @ (a * D)
        Phi_att_e[:, 3:6] += np.outer(kMa.sum(axis=0), a)
        Phi_att_e[:, 6] = kMa.T @ omega_h_radps
        Phi_att_e[:, 7] = -kMa.sum(axis=0)
        kMaMa = kMa.T @ Ma
        Q_int += (sh2 - sp2) * kMaMa
        cross -= sp2 * kMa.sum(axis=0)
    Phi_att_e = RT @ Phi_att_e
    Phi_y_e = np.zeros(N_SENSOR_ERRORS)
    Phi_y_e[0:3] = a * (dt_s @ D)
    Phi_y_e[3:6] = -a * T
    Q = np.empty((4, 4))
    Q[:3, :3] = RT @ Q_int @ RT.T if recompose else Q_int  # RT Q_int RT^T = Q_int for sp2 T I
    Q[:3, 3] = Q[3, :3] = RT @ cross
    Q[3, 3] = sp2 * T
    return IntervalPropagation(
        omega_int_b_radps=omega_int,
        omega_c_b_radps=omega_c,
        dR=dR,
        Phi_att=RT,
        Phi_att_e=Phi_att_e,
        Phi_y_e=Phi_y_e,
        Q_att_y=Q,
    )


def _sum_columns_scaled(M: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``sum_k M_k diag(w_k)``: (K, 3, 3), (K, 3) -> (3, 3)."""
    return np.einsum("kij,kj->ij", M, w)
