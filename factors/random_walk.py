"""Random walks between consecutive keyframes: drift, and the constant errors (docs/design.md §3).

Drift: ``b_{k+1} - b_k ~ N(0, q^2 dT)`` with the density ``q`` of
:class:`diacube.noise.ProcessNoise`. Constant errors (scale
factors, misalignments, secondary errors, focal error) are carried by every keyframe and
linked by ``c_{k+1} - c_k ~ N(0, sigma_link^2)`` with a tiny ``sigma_link`` (constant) or a
scale-factor random walk when configured; both are exactly linear factors.
"""

import numpy as np


def link_sigmas(
    dT: np.ndarray, q: float, const_sigmas: np.ndarray, const_rw: np.ndarray
) -> np.ndarray:
    """1-sigma of the link rows ``[b (3), constants (n_c)]`` for n intervals, (n, 3 + n_c).

    Args:
        dT: interval lengths, s, (n,).
        q: drift random-walk density, rad/s/sqrt(s).
        const_sigmas: floor sigma of each constant's link (a tiny fraction of its prior), (n_c,).
        const_rw: random-walk density of each constant per sqrt(s) (0: constant), (n_c,).
    """
    sd = np.sqrt(dT)[:, None]
    drift = np.maximum(q * sd, 1e-15) * np.ones((1, 3))
    const = np.sqrt(const_sigmas[None, :] ** 2 + (const_rw[None, :] * sd) ** 2)
    return np.hstack([drift, const])
