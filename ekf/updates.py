"""Update rows of the filter's two observations (claims 8-12): delta and camera.

Each function returns ``(H, innovation, R)`` for the current state size: the observation
matrix on the error state of :mod:`diacube.ekf.state`, the innovation at zero error and the
noise covariance. The residuals, Jacobians and covariances are those of the constraint
modules the factor graphs use (:func:`diacube.factors.delta.delta_rows`,
:func:`diacube.factors.epsilon.epsilon_rows`), mapped onto the error state: a residual
``r(x_hat)`` with Jacobian ``J`` on true-minus-estimated errors is the observation
``-r = J dx + noise``.

- Delta (patent eq. 3, fig. 4-5 steps 202-208; docs/design.md §3): over the loop interval
  with ``Omega = int omega_meas dt`` and ``H = int omega_h dt`` the residual is
  ``r = (1 + s_h) H - b_h T - a_b . ((1 + s) * Omega - b_g T)``; its dependence on the
  primary errors and noise is the accumulator ``y`` (:mod:`diacube.ekf.propagation`), so
  ``r = y - H ds_h + T db_h + v`` with the secondary noise only, ``v ~ N(0, sigma_h^2 T)``.
- Camera (patent eq. 7-8, fig. 4-5 steps 205-206): the epsilon residual between the clone
  at ``t_ref`` (``theta_a``) and the current attitude (``theta_b``), and the focal error.

Independent observations of one instant are stacked (:func:`stack_rows`) and applied in one
update.

The camera's focal-error column ``-diag(1, 1, 0) Log(D_pred) / (1 + f_e)^2`` is the rotation
PREDICTED from the clone to the current state, never relinearised: where the true rotation
is below that prediction's own error (a staring carrier: sway below 0.1 deg against a
relative-attitude sigma of 0.01-0.2 deg), the regressor is mostly that error, which also
sits in the innovation, and ``f_e`` moved +4100 ppm from its prior over 12 seeds with its
sigma unchanged (docs/estimator_consistency.md §14). :func:`focal_observed` says whether a
row may update ``f_e``. The latency column ``-(dr/dG_i omega_i + dr/dG_j omega_j)`` has the
same structure with the raw gyro rate at exposure as regressor (0.05 deg/s of ARW noise per
200 Hz sample against stare rates of hundredths of a deg/s): :func:`latency_observed`.
"""

import numpy as np
from scipy.linalg import block_diag

from diacube.ekf.state import ATT, BH, FE, SH, TAU, TAU_H, FilterState, Y
from diacube.factors.delta import delta_rows as delta_constraint
from diacube.factors.epsilon import epsilon_rows
from diacube.factors.gyro import N_PRIMARY_PARAMS
from diacube.factors.rows import B_H, F_E, S_H, TAU_C, THETA_A, THETA_B
from diacube.factors.time_offset import shifted_epsilon_rows

UpdateRows = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(H (m, n), innovation (m,), R (m, m))``."""


def camera_rows(
    st: FilterState,
    clone_slot: int,
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    R_bc: np.ndarray,
    R_nb_ref: np.ndarray,
    latency: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> UpdateRows:
    """Camera relative rotation since the reference whose clone sits at ``clone_slot``:
    3 rows on the current attitude error, the clone, the focal error and, with ``latency``
    ``(phi_ref, phi_test, omega_ref, omega_test)``, the time offset: the rotation is then
    taken between the exposure attitudes
    (:func:`diacube.factors.time_offset.shifted_epsilon_rows`)."""
    meas = (theta_meas_c[None], cov_c_rad2[None], st.f_e, R_bc)
    if latency is None:
        rows = epsilon_rows(R_nb_ref[None], st.R_nb[None], *meas)
    else:
        rows = shifted_epsilon_rows(
            R_nb_ref[None], st.R_nb[None], *(a[None] for a in latency), *meas
        )
    J = rows.jacobians
    H = np.zeros((3, len(st.x)))
    H[:, ATT] = J[THETA_B][0]
    H[:, clone_slot : clone_slot + 3] = J[THETA_A][0]
    H[:, FE] = J[F_E][0, :, 0]
    if TAU_C in J:
        H[:, TAU] = J[TAU_C][0, :, 0]
    return H, -rows.residual[0], rows.cov[0]


def focal_observed(H: np.ndarray, P: np.ndarray, f_e: float, n_sigma: float) -> bool:
    """Whether camera rows ``H`` (3, n) observe the focal error: the predicted rotation
    perpendicular to the optical axis, ``rho = -(1 + f_e)^2 H[:2, FE]`` (the column of
    :func:`camera_rows`), is beyond ``n_sigma`` of its own uncertainty,
    ``rho^T C^-1 rho > n_sigma^2`` with ``C = (H0 P H0^T)[:2, :2]``, ``H0`` = ``H`` without
    the f_e column (the attitude, clone and latency errors that make the prediction).
    Always True for ``n_sigma = 0``."""
    if n_sigma == 0.0:
        return True
    rho = -((1.0 + f_e) ** 2) * H[:2, FE]
    H0 = H.copy()
    H0[:, FE] = 0.0
    C = (H0 @ P @ H0.T)[:2, :2]
    return float(rho @ np.linalg.solve(C, rho)) > n_sigma**2


def latency_observed(
    H: np.ndarray, clone_slot: int, sigma_rate_radps: float, n_sigma: float
) -> bool:
    """Whether camera rows ``H`` (3, n) with a latency column observe ``tau_c``: that
    column ``v = -(J_a omega_ref + J_b omega_test)`` (:func:`camera_rows`, ``J_a``, ``J_b``
    its clone and attitude blocks) is beyond ``n_sigma`` of the part the rates' white noise
    puts in it, ``v^T C^-1 v > n_sigma^2`` with
    ``C = sigma_rate^2 (J_a J_a^T + J_b J_b^T)`` (``sigma_rate`` per sample and axis).
    Always True for ``n_sigma = 0``."""
    if n_sigma == 0.0:
        return True
    v = H[:, TAU]
    J_a, J_b = H[:, clone_slot : clone_slot + 3], H[:, ATT]
    C = sigma_rate_radps**2 * (J_a @ J_a.T + J_b @ J_b.T)
    return float(v @ np.linalg.solve(C, v)) > n_sigma**2


def delta_rows(
    st: FilterState,
    omega_integral_b_rad: np.ndarray,
    omega_h_integral_rad: float,
    duration_s: float,
    axis_b: np.ndarray,
    arw_secondary_rad_rts: float,
    dH_dtau_h: float | None = None,
) -> UpdateRows:
    """Integrated delta over one loop interval: 1 row on ``y``, ``ds_h`` and ``db_h`` (module
    doc), and on ``dtau_h`` with ``dH_dtau_h``, the change of the secondary angle per second
    of latency (``H`` is then taken over the shifted interval): ``dr/dtau_h = (1 + s_h)
    dH/dtau_h``."""
    p = np.zeros(N_PRIMARY_PARAMS)
    p[:3] = st.s
    rows = delta_constraint(
        np.array([omega_h_integral_rad]),
        np.asarray(omega_integral_b_rad)[None],
        np.array([duration_s]),
        p,
        st.b_g[None],
        st.s_h,
        st.b_h,
        axis_b,
        0.0,
        arw_secondary_rad_rts,
    )
    H = np.zeros((1, len(st.x)))
    H[0, Y] = 1.0
    H[0, SH] = -rows.jacobians[S_H][0, 0, 0]
    H[0, BH] = -rows.jacobians[B_H][0, 0, 0]
    if dH_dtau_h is not None:
        H[0, TAU_H] = -(1.0 + st.s_h) * dH_dtau_h
    return H, rows.residual[0], rows.cov[0]


def stack_rows(rows: list[UpdateRows]) -> UpdateRows:
    """Stack independent observations ``(H, innovation, R)`` into one (block-diagonal R)."""
    if len(rows) == 1:
        return rows[0]
    H = np.vstack([r[0] for r in rows])
    z = np.concatenate([r[1] for r in rows])
    return H, z, block_diag(*(r[2] for r in rows))
