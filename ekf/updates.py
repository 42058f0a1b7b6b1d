"""Update rows of the filter's two observations (claims 8-12): delta and camera.

Each function returns ``(H, innovation, R)`` for the current state size: the observation
matrix on the error state of :mod:`diacube.ekf.state`, the innovation at zero error and the
noise covariance (models of :mod:`diacube.ekf.observations`). Independent observations of
one instant are stacked (:func:`stack_rows`) and applied in one update.
"""

import numpy as np

from diacube.ekf.observations import delta_observation, linearize_camera
from diacube.ekf.state import ATT, BH, FE, SH, FilterState, Y

UpdateRows = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(H (m, n), innovation (m,), R (m, m))``."""


def camera_rows(
    st: FilterState,
    clone_slot: int,
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    R_bc: np.ndarray,
    R_nb_ref: np.ndarray,
) -> UpdateRows:
    """Camera relative rotation since the reference whose clone sits at ``clone_slot``:
    3 rows on the current attitude error, the clone and the focal error."""
    lin = linearize_camera(theta_meas_c, cov_c_rad2, R_bc, R_nb_ref, st.R_nb, st.f_e)
    H = np.zeros((3, len(st.x)))
    H[:, ATT] = lin.J_att
    H[:, clone_slot : clone_slot + 3] = lin.J_clone
    H[:, FE] = lin.J_fe
    return H, -lin.r0, lin.R_noise


def delta_rows(
    st: FilterState,
    omega_integral_b_rad: np.ndarray,
    omega_h_integral_rad: float,
    duration_s: float,
    axis_b: np.ndarray,
    arw_secondary_rad_rts: float,
) -> UpdateRows:
    """Integrated delta over one loop interval: 1 row on ``y``, ``ds_h`` and ``db_h``; the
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
