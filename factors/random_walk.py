"""Random walks between consecutive keyframes: drift, and the constant errors (docs/design.md §3).

Drift: ``b_{k+1} - b_k ~ N(0, q^2 dT)`` with the density ``q`` of
:class:`diacube.noise.ProcessNoise`. Constant errors (scale
factors, misalignments, secondary errors, focal error) are carried by every keyframe and
linked by ``c_{k+1} - c_k ~ N(0, sigma_link^2)`` with a tiny ``sigma_link`` (constant) or a
scale-factor random walk when configured; both are exactly linear factors.
"""

import numpy as np

from diacube.factors.rows import B_G, B_G_B, CONSTANTS, CONSTANTS_B, Rows


def drift_walk_rows(
    b_k: np.ndarray, b_k1: np.ndarray, dT: np.ndarray, q: float, sigma_floor: float
) -> Rows:
    """The 3 rows ``b_k+1 - b_k ~ N(0, max(q sqrt(dT), floor)^2 I)`` of n intervals.

    Args:
        b_k, b_k1: drifts at both keyframes, rad/s, (n, 3).
        dT: interval lengths, s, (n,).
        q: drift random-walk density, rad/s/sqrt(s).
        sigma_floor: smallest 1-sigma, rad/s (keeps a zero density solvable).
    """
    n = len(dT)
    sig = np.maximum(q * np.sqrt(dT), sigma_floor)
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    return Rows(b_k1 - b_k, {B_G: -eye, B_G_B: eye}, eye * (sig**2)[:, None, None])


def constants_walk_rows(c_j: np.ndarray, c_j1: np.ndarray, sigma: np.ndarray) -> Rows:
    """The n_c rows ``c_j+1 - c_j ~ N(0, diag(sigma^2))`` between consecutive blocks.

    Args:
        c_j, c_j1: constants of both blocks, (n, n_c).
        sigma: 1-sigma of each constant's link, (n_c,).
    """
    n, n_c = c_j.shape
    eye = np.broadcast_to(np.eye(n_c), (n, n_c, n_c))
    cov = np.broadcast_to(np.diag(sigma**2), (n, n_c, n_c))
    return Rows(c_j1 - c_j, {CONSTANTS: -eye, CONSTANTS_B: eye}, cov)
