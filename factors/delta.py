"""Delta factor: secondary gyro vs primaries over one keyframe interval (patent eq. 3, docs/design.md §3).

``delta = corrected secondary angle - a_b . corrected primary angle`` over ``[t_k, t_k+1]``:
``r = (1 + s_h) H - b_h T - a_b^T (W + G(W) p - b_g T)``, with the sums
``H = sum(omega_meas_h dt)``, ``W = sum(omega_meas_b dt)`` and the interval length T.
It is linear in (p = [s, m], b_g, s_h, b_h), so it needs no iteration: its Jacobians are
constant. Noise variance ``(sigma_h^2 + sigma_p^2) T`` from both angle random walks; the
primary part is correlated with the gyro factor of the same interval
(:attr:`diacube.factors.gyro.Preintegrated.cross_h`).
"""

from dataclasses import dataclass

import numpy as np

from diacube.factors.gyro import COV_FLOOR_RAD2, rate_jacobian
from diacube.factors.rows import B_G, B_H, S_H, P, Rows


@dataclass(frozen=True, eq=False)
class DeltaLinear:
    """n delta residuals and Jacobians at one point.

    Attributes:
        r: (n,) residual, rad.
        J_p: (n, 9) d r / d [s, m].
        J_b: (n, 3) d r / d b_g.
        J_sh: (n,) d r / d s_h.
        J_bh: (n,) d r / d b_h.
        var: (n,) noise variance, rad^2.
    """

    r: np.ndarray
    J_p: np.ndarray
    J_b: np.ndarray
    J_sh: np.ndarray
    J_bh: np.ndarray
    var: np.ndarray


def delta_residual(
    H: np.ndarray,
    W: np.ndarray,
    T: np.ndarray,
    p: np.ndarray,
    b_g: np.ndarray,
    s_h: float,
    b_h: float,
    axis_b: np.ndarray,
    arw_primary_radprs: float,
    arw_secondary_radprs: float,
) -> DeltaLinear:
    """Delta residuals of n intervals.

    Args:
        H: secondary angle sums, rad, (n,).
        W: primary angle sums, rad, (n, 3).
        T: interval lengths, s, (n,).
        p: [s, m], (9,) or per interval (n, 9).
        b_g: primary drift per interval, rad/s, (n, 3).
        s_h, b_h: secondary scale-factor error (fraction) and drift (rad/s).
        axis_b: secondary axis a_b, (3,).
        arw_primary_radprs, arw_secondary_radprs: ARW densities, rad/sqrt(s).
    """
    G = rate_jacobian(W)
    primary = W + (G @ np.asarray(p, dtype=float)[..., None])[..., 0] - b_g * T[:, None]
    r = (1.0 + s_h) * H - b_h * T - primary @ axis_b
    return DeltaLinear(
        r=r,
        J_p=-(axis_b @ G),
        J_b=T[:, None] * axis_b[None, :],
        J_sh=np.asarray(H, dtype=float),
        J_bh=-np.asarray(T, dtype=float),
        var=(arw_secondary_radprs**2 + arw_primary_radprs**2) * T,
    )


def delta_rows(
    H: np.ndarray,
    W: np.ndarray,
    T: np.ndarray,
    p: np.ndarray,
    b_g: np.ndarray,
    s_h: float | np.ndarray,
    b_h: float | np.ndarray,
    axis_b: np.ndarray,
    arw_primary_radprs: float,
    arw_secondary_radprs: float,
) -> Rows:
    """The 1 row of the delta factors of n intervals (arguments of :func:`delta_residual`).

    Returns:
        Rows on ``p``, ``b_g``, ``s_h`` and ``b_h``, variance ``var + COV_FLOOR_RAD2``. A filter
        whose state carries the primary-noise part of the delta passes
        ``arw_primary_radprs = 0``.
    """
    d = delta_residual(H, W, T, p, b_g, s_h, b_h, axis_b, arw_primary_radprs, arw_secondary_radprs)
    return Rows(
        d.r[:, None],
        {
            P: d.J_p[:, None, :],
            B_G: d.J_b[:, None, :],
            S_H: d.J_sh[:, None, None],
            B_H: d.J_bh[:, None, None],
        },
        (d.var + COV_FLOOR_RAD2)[:, None, None],
    )
