"""Batched SO(3) calculus for the factors: Exp, Log and right Jacobians (docs/design.md §3).

Right Jacobian (Forster et al. 2017, eq. 8): ``Exp(phi + dphi) ~ Exp(phi) Exp(Jr(phi) dphi)``,
``Jr(phi) = I - (1 - cos t) / t^2 [phi]x + (t - sin t) / t^3 [phi]x^2`` with ``t = |phi|``;
its inverse ``Jr^-1(phi) = I + [phi]x / 2 + (1 / t^2 - (1 + cos t) / (2 t sin t)) [phi]x^2``.
Every function takes stacks (..., 3) / (..., 3, 3) and switches to Taylor series near zero.
"""

import numpy as np

from diacube.frames import skew_batch, so3_log

_SMALL = 1e-4


def exp(phi: np.ndarray) -> np.ndarray:
    """``Exp(phi)`` by Rodrigues' formula: (..., 3) -> (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    t2 = np.sum(phi * phi, axis=-1)
    t = np.sqrt(t2)
    small = t < _SMALL
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    K = skew_batch(phi)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log(R: np.ndarray) -> np.ndarray:
    """``Log(R)``: (..., 3, 3) -> (..., 3)."""
    return so3_log(R)


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """``Jr(phi)``: (..., 3) -> (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    t2 = np.sum(phi * phi, axis=-1)
    t = np.sqrt(t2)
    small = t < _SMALL
    ts = np.where(small, 1.0, t)
    a = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    b = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / ts**3)
    K = skew_batch(phi)
    return np.eye(3) - a[..., None, None] * K + b[..., None, None] * (K @ K)


def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """``Jr(phi)^-1``: (..., 3) -> (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    t2 = np.sum(phi * phi, axis=-1)
    t = np.sqrt(t2)
    small = t < _SMALL
    ts = np.where(small, 1.0, t)
    c = np.where(
        small,
        1.0 / 12.0 + t2 / 720.0,
        1.0 / ts**2 - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(ts)),
    )
    K = skew_batch(phi)
    return np.eye(3) + 0.5 * K + c[..., None, None] * (K @ K)
