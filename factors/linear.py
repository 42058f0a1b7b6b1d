"""Whitened linear factors: the GTSAM form every diacube factor takes (docs/design.md §5, STYLE §4).

A factor linearised at a point has ``r(x0 + d) ~ r0 + sum_i J_i d_i`` with residual
covariance ``Sigma = L L^T``; it enters GTSAM as ``JacobianFactor`` on the increments d with
``A_i = L^-1 J_i``, ``b = -L^-1 r0`` and unit noise, so the graph holds only built-in
factors (C++ linearisation and elimination, no Python callbacks). For iSAM2 and the
fixed-lag smoother it is wrapped in a ``LinearContainerFactor`` at the linearisation point.
"""

import gtsam
import numpy as np


def whiten(
    blocks: list[np.ndarray], r: np.ndarray, cov: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Whiten n stacked factors.

    Args:
        blocks: Jacobian blocks, each (n, m, d_i).
        r: residuals, (n, m).
        cov: residual covariances, (n, m, m).

    Returns:
        Whitened blocks ``L^-1 J_i``, right-hand sides ``-L^-1 r`` (n, m), and the whitened
        residual norms (n,).
    """
    L = np.linalg.cholesky(cov)
    Linv = np.linalg.inv(L)
    wr = np.einsum("nij,nj->ni", Linv, r)
    return [Linv @ B for B in blocks], -wr, np.linalg.norm(wr, axis=1)


def jacobian_factors(
    keys: list[np.ndarray], blocks: list[np.ndarray], rhs: np.ndarray
) -> list[gtsam.JacobianFactor]:
    """Whitened stacked blocks -> n ``JacobianFactor`` (1 to 3 keys each, unit noise).

    Args:
        keys: per block, the n keys, each (n,) int.
        blocks: per block, (n, m, d).
        rhs: (n, m).
    """
    m = rhs.shape[1]
    unit = gtsam.noiseModel.Unit.Create(m)
    out = []
    if len(blocks) == 1:
        (k1,), (A1,) = keys, blocks
        for n in range(len(rhs)):
            out.append(gtsam.JacobianFactor(int(k1[n]), A1[n], rhs[n], unit))
    elif len(blocks) == 2:
        (k1, k2), (A1, A2) = keys, blocks
        for n in range(len(rhs)):
            out.append(gtsam.JacobianFactor(int(k1[n]), A1[n], int(k2[n]), A2[n], rhs[n], unit))
    elif len(blocks) == 3:
        (k1, k2, k3), (A1, A2, A3) = keys, blocks
        for n in range(len(rhs)):
            out.append(
                gtsam.JacobianFactor(
                    int(k1[n]), A1[n], int(k2[n]), A2[n], int(k3[n]), A3[n], rhs[n], unit
                )
            )
    else:
        raise ValueError("jacobian_factors: 1 to 3 keys per factor")
    return out
