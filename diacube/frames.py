"""Frames and rotation helpers (docs/design.md §2).

Frame letters, defined once:

- ``n``: local-level navigation frame, NED, Earth-fixed.
- ``i``: inertial frame (only through the Earth rate ``omega_ie_n``).
- ``b``: body frame = ideal primary triad {G1, G2, G3}.
- ``h``: the secondary gyro's sensing axis (a scalar rate, axis ``a_b`` in b).
- ``c``: camera frame, OpenCV convention (z optical axis, x right, y down).

``R_xy`` maps frame y into frame x (``v_x = R_xy @ v_y``), so ``R_nc = R_nb @ R_bc``.
Quaternions are scalar-first ``[w, x, y, z]``. Heading/pitch/roll are the ZYX
yaw/pitch/roll of ``R_nb``. Attitude kinematics with Earth rate:
``R_nb(t+dt) = Exp(-omega_ie_n dt) R_nb(t) Exp(omega_ib_b dt)``.
"""

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

OMEGA_E_RADPS = 7.292115e-5
"""Earth rotation rate (WGS-84), rad/s."""

DEFAULT_SECONDARY_AXIS_B = np.full(3, 1.0 / np.sqrt(3.0))
"""Cube diagonal: the default secondary gyro axis and camera optical axis, in b."""


def earth_rate_n(latitude_rad: float) -> np.ndarray:
    """Earth rate in NED: ``OMEGA_E [cos(lat), 0, -sin(lat)]`` (rad/s, shape (3,))."""
    return OMEGA_E_RADPS * np.array([np.cos(latitude_rad), 0.0, -np.sin(latitude_rad)])


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation matrix(es) (..., 3, 3) to unit quaternion(s) [w, x, y, z] with w >= 0."""
    R = np.asarray(R, dtype=float)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(scalar_first=True, canonical=True)
    return q.reshape((*R.shape[:-2], 4))


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Quaternion(s) [w, x, y, z] (..., 4) to rotation matrix(es) (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    R = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_matrix()
    return R.reshape((*q.shape[:-1], 3, 3))


def rotation_interpolator(t_s: np.ndarray, R: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """``at(t_query_s) -> R`` (M, 3, 3): slerp between samples ``R`` (N, 3, 3) at ``t_s`` (N,),
    queries clipped to the span. Between samples this is ``R[k] Exp(u Log(R[k]^T R[k+1]))``:
    a constant rate over the interval. Build once, query many times."""
    t_s = np.asarray(t_s, dtype=float)
    slerp = Slerp(t_s, Rotation.from_matrix(R))

    def at(t_query_s: np.ndarray) -> np.ndarray:
        t_query_s = np.clip(np.asarray(t_query_s, dtype=float), t_s[0], t_s[-1])
        return slerp(np.atleast_1d(t_query_s)).as_matrix()

    return at


def ypr_from_matrix(R_nb: np.ndarray) -> np.ndarray:
    """Heading, pitch, roll (rad), the ZYX Euler angles of ``R_nb``: (..., 3, 3) -> (..., 3)."""
    R_nb = np.asarray(R_nb, dtype=float)
    ypr = Rotation.from_matrix(R_nb.reshape(-1, 3, 3)).as_euler("ZYX")
    return ypr.reshape((*R_nb.shape[:-2], 3))


def matrix_from_ypr(ypr_rad: np.ndarray) -> np.ndarray:
    """ZYX heading, pitch, roll (rad) (..., 3) to ``R_nb`` (..., 3, 3)."""
    ypr_rad = np.asarray(ypr_rad, dtype=float)
    R = Rotation.from_euler("ZYX", ypr_rad.reshape(-1, 3)).as_matrix()
    return R.reshape((*ypr_rad.shape[:-1], 3, 3))


def attitude_error_ypr(R_nb_est: np.ndarray, R_nb_true: np.ndarray) -> np.ndarray:
    """Heading/pitch/roll error (rad), wrapped to (-pi, pi]: ``ypr(est) - ypr(true)``."""
    d = ypr_from_matrix(R_nb_est) - ypr_from_matrix(R_nb_true)
    return (d + np.pi) % (2.0 * np.pi) - np.pi


def default_R_bc(axis_b: np.ndarray = DEFAULT_SECONDARY_AXIS_B) -> np.ndarray:
    """Camera-to-body rotation with the optical axis (camera z) along ``axis_b``.

    Camera x is horizontal in the body x-y plane (``axis_b x e_z``, or body x when the axis
    is along body z), camera y completes the right-handed frame.
    """
    z_c = np.asarray(axis_b, dtype=float) / np.linalg.norm(axis_b)
    x_c = np.cross(z_c, [0.0, 0.0, 1.0])
    if np.linalg.norm(x_c) < 1e-9:
        x_c = np.array([1.0, 0.0, 0.0])
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross(z_c, x_c)
    return np.column_stack([x_c, y_c, z_c])
