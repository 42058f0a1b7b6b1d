"""Update rows of the filter's two observations (claims 8-12): delta and camera.

Each function returns ``(H, innovation, R)`` for the current state size: the observation
matrix on the error state of :mod:`diacube.ekf.state`, the innovation at zero error and the
noise covariance (models of :mod:`diacube.ekf.observations`). Independent observations of
one instant are stacked (:func:`stack_rows`) and applied in one update.
"""

import numpy as np

from diacube import so3
from diacube.ekf.observations import delta_observation, linearize_camera
from diacube.ekf.state import ATT, BH, FE, SH, TAU, TAU_H, FilterState, Y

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
    ``(phi_ref, phi_test, omega_ref, omega_test)``, the time offset.

    With a latency the rotation is taken between the exposure attitudes
    ``G = R_nb Exp(-phi)`` (``phi`` the corrected rotation over ``[t - tau_c, t]``,
    :mod:`diacube.factors.time_offset`): the attitude rows become ``dr/dG Exp(phi)`` and the
    time-offset row ``-(dr/dG_ref omega_ref + dr/dG_test omega_test)``."""
    if latency is None:
        lin = linearize_camera(theta_meas_c, cov_c_rad2, R_bc, R_nb_ref, st.R_nb, st.f_e)
        J_att, J_clone, J_tau = lin.J_att, lin.J_clone, None
    else:
        phi_ref, phi_test, omega_ref, omega_test = latency
        E_ref, E_test = so3.exp_one(phi_ref), so3.exp_one(phi_test)
        lin = linearize_camera(
            theta_meas_c, cov_c_rad2, R_bc, R_nb_ref @ E_ref.T, st.R_nb @ E_test.T, st.f_e
        )
        J_att, J_clone = lin.J_att @ E_test, lin.J_clone @ E_ref
        J_tau = -(lin.J_clone @ omega_ref + lin.J_att @ omega_test)
    H = np.zeros((3, len(st.x)))
    H[:, ATT] = J_att
    H[:, clone_slot : clone_slot + 3] = J_clone
    H[:, FE] = lin.J_fe
    if J_tau is not None:
        H[:, TAU] = J_tau
    return H, -lin.r0, lin.R_noise


def delta_rows(
    st: FilterState,
    omega_integral_b_rad: np.ndarray,
    omega_h_integral_rad: float,
    duration_s: float,
    axis_b: np.ndarray,
    arw_secondary_rad_rts: float,
    dH_dtau_h: float | None = None,
) -> UpdateRows:
    """Integrated delta over one loop interval: 1 row on ``y``, ``ds_h`` and ``db_h`` (and
    on ``dtau_h`` with ``dH_dtau_h``, the change of the secondary angle per second of
    latency, the secondary angle then being taken over the shifted interval); the
    secondary's angle random walk is its noise (the primary's is in ``y``)."""
    z, c_sh, c_bh = delta_observation(
        omega_integral_b_rad,
        omega_h_integral_rad,
        duration_s,
        st.s,
        st.b_g,
        st.s_h,
        st.b_h,
        axis_b,
    )
    H = np.zeros((1, len(st.x)))
    H[0, Y], H[0, SH], H[0, BH] = 1.0, c_sh, c_bh
    if dH_dtau_h is not None:
        H[0, TAU_H] = -(1.0 + st.s_h) * dH_dtau_h
    return H, np.array([z]), np.array([[arw_secondary_rad_rts**2 * duration_s]])


def stack_rows(rows: list[UpdateRows]) -> UpdateRows:
    """Stack independent observations ``(H, innovation, R)`` into one (block-diagonal R)."""
    if len(rows) == 1:
        return rows[0]
    H = np.vstack([r[0] for r in rows])
    z = np.concatenate([r[1] for r in rows])
    R = np.zeros((len(z), len(z)))
    i = 0
    for r in rows:
        m = len(r[1])
        R[i : i + m, i : i + m] = r[2]
        i += m
    return H, z, R
