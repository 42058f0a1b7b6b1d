"""Truth attitude ``R_nb(t)`` (NED) from a commanded rate profile, and the true inertial rates.

Integration (docs/design.md §2): each output interval ``[t_k, t_k+1)`` of length ``dt`` is split into
``M = ceil(internal_rate_hz * dt)`` sub-steps of ``h = dt / M`` (>= 1 kHz). The commanded rate
relative to n is held at its sub-step midpoint value, so each sub-step is closed-form:
``R_nb(t + h) = R_nb(t) Exp(omega_nb_b(t + h/2) h)`` (n is Earth-fixed). Intervals inside a
pause are the identity exactly. The products are taken in bulk on unit quaternions (sub-step
products batched over intervals, then a blocked prefix product over intervals), not in a
Python loop per step.

The true inertial body rate of interval k is the constant rate that reproduces the truth
exactly under the kinematics of docs/design.md §2 and the sample convention of
:mod:`diacube.streams`:
``R_nb[k+1] = Exp(-omega_ie_n dt) R_nb[k] Exp(omega_b[k] dt)``, i.e.
``omega_b[k] = Log(R_nb[k]^T Exp(omega_ie_n dt) R_nb[k+1]) / dt``.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from diacube import so3
from diacube.frames import matrix_from_quat_wxyz, quat_wxyz_from_matrix
from diacube.sim.profile import RateProfile

INTERNAL_RATE_HZ = 1000.0
"""Minimum internal integration rate (sub-steps per second)."""

CHUNK_INTERVALS = 20000
"""Output intervals integrated per batch (bounds the memory of the sub-step rotations)."""


@dataclass(frozen=True, eq=False)
class TruthTrajectory:
    """Truth at the output sample times.

    Attributes:
        t_s: sample times, s, shape (N,).
        R_nb: attitude at ``t_s``, shape (N + 1, 3, 3): one more than ``t_s`` (the end of the
            last interval, at ``t_s[-1] + dt``).
        omega_b_radps: interval-equivalent true inertial body rate over ``[t_k, t_k+1)``,
            shape (N, 3).
    """

    t_s: np.ndarray
    R_nb: np.ndarray
    omega_b_radps: np.ndarray


def cumulative_products(q0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Prefix products ``q[0] = q0``, ``q[k+1] = q[k] (x) d[k]`` for d (N, 4) -> (N + 1, 4).

    Blocked scan: the N factors are cut into about sqrt(N) blocks; products inside all
    blocks are formed together (one batched product per position in a block), then the
    block totals are chained. About 2 sqrt(N) numpy calls; each output is a chain of at
    most about 2 sqrt(N) float64 products. Outputs are renormalised to unit norm.
    """
    n = len(d)
    out = np.empty((n + 1, 4))
    out[0] = q0
    if n == 0:
        return out
    block = max(1, math.isqrt(n))
    n_blocks = -(-n // block)
    padded = np.tile([1.0, 0.0, 0.0, 0.0], (n_blocks * block, 1))
    padded[:n] = d
    blocks = padded.reshape(n_blocks, block, 4)
    inner = np.empty_like(blocks)
    inner[:, 0] = blocks[:, 0]
    for j in range(1, block):
        inner[:, j] = so3.quat_multiply(inner[:, j - 1], blocks[:, j])
    start = np.empty((n_blocks, 4))
    start[0] = q0
    for b in range(1, n_blocks):
        start[b] = so3.quat_multiply(start[b - 1], inner[b - 1, -1])
    out[1:] = so3.quat_multiply(start[:, None], inner).reshape(-1, 4)[:n]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def interval_rotations(
    profile: RateProfile,
    t0_s: np.ndarray,
    dt_s: float,
    internal_rate_hz: float = INTERNAL_RATE_HZ,
) -> np.ndarray:
    """Rotation of the body relative to n over each ``[t0, t0 + dt)``, ``R_nb(t0)^T R_nb(t0+dt)``.

    Product of the closed-form sub-step rotations ``Exp(omega_nb_b(t_mid) h)`` (module
    docstring); identity for intervals at rest. Quaternions [w, x, y, z], (len(t0_s), 4).
    """
    t0_s = np.asarray(t0_s, dtype=float)
    m = max(1, math.ceil(internal_rate_hz * dt_s - 1e-9))
    h = dt_s / m
    d = np.tile([1.0, 0.0, 0.0, 0.0], (len(t0_s), 1))
    moving = ~profile.at_rest(t0_s, t0_s + dt_s)
    if not moving.any():
        return d
    t_mid = t0_s[moving, None] + (np.arange(m) + 0.5) * h
    steps = so3.quat_exp(profile.rate(t_mid.ravel()) * h).reshape(-1, m, 4)
    prod = steps[:, 0]
    for j in range(1, m):
        prod = so3.quat_multiply(prod, steps[:, j])
    d[moving] = prod
    return d


def inertial_rates(R_nb: np.ndarray, omega_ie_n: np.ndarray, dt_s: float) -> np.ndarray:
    """``omega_b[k] = Log(R_nb[k]^T Exp(omega_ie_n dt) R_nb[k+1]) / dt`` for R_nb (N + 1, 3, 3).

    The exact inverse of the docs/design.md §2 kinematics for a constant rate per interval; (N, 3).
    """
    q = quat_wxyz_from_matrix(R_nb)
    return _inertial_rates_q(q, omega_ie_n, dt_s)


def _inertial_rates_q(q_nb: np.ndarray, omega_ie_n: np.ndarray, dt_s: float) -> np.ndarray:
    q_e = so3.quat_exp(np.asarray(omega_ie_n, dtype=float) * dt_s)
    conj = q_nb[:-1] * np.array([1.0, -1.0, -1.0, -1.0])
    return so3.quat_log(so3.quat_multiply(conj, so3.quat_multiply(q_e, q_nb[1:]))) / dt_s


def integrate_truth(
    profile: RateProfile,
    R_nb0: np.ndarray,
    omega_ie_n: np.ndarray,
    rate_hz: float,
    n_samples: int,
    *,
    internal_rate_hz: float = INTERNAL_RATE_HZ,
    on_chunk: Callable[[int], None] | None = None,
) -> TruthTrajectory:
    """Integrate the profile from ``R_nb0`` at ``t = k / rate_hz``, k = 0..n_samples-1.

    Args:
        profile: commanded rate of b relative to n, body axes.
        R_nb0: initial attitude, shape (3, 3).
        omega_ie_n: Earth rate in n (rad/s), shape (3,) (:func:`diacube.frames.earth_rate_n`).
        rate_hz: output sample rate (the gyro rate).
        n_samples: number of output samples N.
        internal_rate_hz: minimum sub-step rate.
        on_chunk: called with the number of intervals done after each batch (progress).

    Returns:
        The truth at the N sample times plus the end point (see :class:`TruthTrajectory`).
    """
    dt = 1.0 / rate_hz
    t_s = np.arange(n_samples + 1) * dt
    d = np.empty((n_samples, 4))
    for lo in range(0, n_samples, CHUNK_INTERVALS):
        hi = min(n_samples, lo + CHUNK_INTERVALS)
        d[lo:hi] = interval_rotations(profile, t_s[lo:hi], dt, internal_rate_hz)
        if on_chunk is not None:
            on_chunk(hi - lo)
    q_nb = cumulative_products(quat_wxyz_from_matrix(np.asarray(R_nb0, dtype=float)), d)
    omega_b = _inertial_rates_q(q_nb, omega_ie_n, dt)
    return TruthTrajectory(t_s=t_s[:-1], R_nb=matrix_from_quat_wxyz(q_nb), omega_b_radps=omega_b)
