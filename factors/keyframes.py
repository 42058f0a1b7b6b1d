"""Keyframe grid and per-interval gyro data (docs/design.md §3).

Keyframes are the camera measurement times (reference and test images) plus one every
``keyframe_interval_s`` where there is no image, between the first and last primary sample.
A keyframe may fall between two gyro samples (real logs): the sample's constant rate
(``omega[k]`` over ``[t[k], t[k+1])``, :mod:`diacube.streams`) is then split at the
keyframe time, so every interval is a list of *segments* with a rate and a length.
Sums for the delta factor come from the cumulative angle of each gyro, which is exact for
piecewise-constant rates.
"""

from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from typing import Protocol

import numpy as np

from diacube.streams import PrimaryGyro, SecondaryGyro, gap_starts, interp_bracketed, keep_pages

SNAP_S = 1e-6
"""Keyframe times this close to a primary sample time are moved onto it."""


@dataclass(frozen=True, eq=False)
class Intervals:
    """K keyframes, K-1 intervals, S segments.

    Attributes:
        t_kf_s: keyframe times, (K,).
        seg_omega_b: raw primary rate of each segment, rad/s, (S, 3).
        seg_dt_s: segment lengths, s, (S,).
        seg_first: first segment of each interval, (K-1,).
        seg_count: number of segments of each interval, (K-1,).
        sample_seg: for each used primary sample (t <= last keyframe), the segment it starts.
        W: primary angle sums per interval, rad, (K-1, 3).
        H: secondary angle sums per interval, rad, (K-1,) (0 where not covered).
        has_h: interval fully covered by the secondary without gap, (K-1,) bool.
    """

    t_kf_s: np.ndarray
    seg_omega_b: np.ndarray
    seg_dt_s: np.ndarray
    seg_first: np.ndarray
    seg_count: np.ndarray
    sample_seg: np.ndarray
    W: np.ndarray
    H: np.ndarray
    has_h: np.ndarray

    @property
    def n_intervals(self) -> int:
        return len(self.t_kf_s) - 1

    @property
    def dT(self) -> np.ndarray:
        return np.diff(self.t_kf_s)

    def padded(self, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray]:
        """Segments of intervals ``k0..k1-1`` padded to equal length: (n, L, 3), (n, L)."""
        first, count = self.seg_first[k0:k1], self.seg_count[k0:k1]
        L = int(count.max())
        pos = np.arange(L)[None, :]
        mask = pos < count[:, None]
        idx = np.where(mask, first[:, None] + pos, 0)
        return self.seg_omega_b[idx] * mask[..., None], self.seg_dt_s[idx] * mask


def keyframe_times(t_first_s: float, t_last_s: float, t_camera_s: np.ndarray, step_s: float):
    """Camera times in ``[t_first, t_last]`` plus both ends, gaps filled every ``step_s``."""
    cam = np.asarray(t_camera_s, dtype=float)
    cam = cam[(cam >= t_first_s) & (cam <= t_last_s)]
    base = np.unique(np.concatenate([[t_first_s, t_last_s], cam]))
    out = [base[:1]]
    for a, b in pairwise(base):
        n = int(np.ceil((b - a) / step_s - 1e-9))
        out.append(np.linspace(a, b, n + 1)[1:] if n > 1 else np.array([b]))
    t = np.concatenate(out)
    keep = np.concatenate([[True], np.diff(t) > SNAP_S])
    return t[keep]


INTERVAL_BLOCK = 4096
"""Keyframe intervals built at a time by :func:`build_intervals` (about 400 s of log at
10 keyframes per second: a few MiB of temporaries, whatever the log's length)."""


class RowStore(Protocol):
    """Rows appended block by block, then read as one array (in memory, or file-backed:
    :class:`diacube.logs.spill.Appender`)."""

    def append(self, block: np.ndarray) -> None: ...

    def array(self) -> np.ndarray: ...


class _InMemoryRows:
    """The default :class:`RowStore`: the blocks concatenated in memory."""

    def __init__(self, row_shape: tuple[int, ...], dtype) -> None:
        self.row_shape, self.dtype, self.parts = tuple(row_shape), np.dtype(dtype), []

    def append(self, block: np.ndarray) -> None:
        self.parts.append(np.asarray(block, dtype=self.dtype))

    def array(self) -> np.ndarray:
        if not self.parts:
            return np.zeros((0, *self.row_shape), self.dtype)
        return np.concatenate(self.parts)


def _snapped_keyframes(t_p: np.ndarray, t_kf: np.ndarray, drop_pages) -> np.ndarray:
    """``t_kf`` with each time within :data:`SNAP_S` of a primary stamp moved onto it,
    :data:`INTERVAL_BLOCK` keyframes at a time (each block's stamp pages dropped)."""
    out = np.empty_like(t_kf)
    for a in range(0, len(t_kf), INTERVAL_BLOCK):
        t = t_kf[a : a + INTERVAL_BLOCK]
        near = np.clip(np.searchsorted(t_p, t), 1, len(t_p) - 1)
        near = np.where(np.abs(t_p[near - 1] - t) < np.abs(t_p[near] - t), near - 1, near)
        out[a : a + len(t)] = np.where(np.abs(t_p[near] - t) < SNAP_S, t_p[near], t)
        drop_pages(t_p, max(int(near[0]) - 1, 0), int(near[-1]) + 1)
    return np.unique(out)


def _secondary_sums(
    secondary: SecondaryGyro, t_kf: np.ndarray, store, drop_pages
) -> tuple[np.ndarray, np.ndarray]:
    """Secondary angle over each interval and whether the secondary covers it without gap,
    (K-1,) each: ``H = theta_h(t_k+1) - theta_h(t_k)``, ``theta_h`` the cumulative angle at
    the stamps (held rates) interpolated at the keyframes. ``theta_h`` is summed
    :data:`INTERVAL_BLOCK` samples at a time into ``store``, each block's running sum
    starting from the last one's end (the additions of one ``cumsum``, in its order: equal
    to the bit), and read back a block of keyframes at a time (:func:`interp_bracketed`)."""
    t_h, w_h = secondary.t_s, secondary.omega_h_radps
    theta = store((), np.float64)
    sums = np.zeros(1)
    theta.append(sums)
    for a in range(0, len(t_h) - 1, INTERVAL_BLOCK):
        b = min(a + INTERVAL_BLOCK, len(t_h) - 1)
        steps = w_h[a:b] * np.diff(t_h[a : b + 1])
        if a:
            steps[0] += sums[-1]
        sums = np.cumsum(steps)
        theta.append(sums)
        drop_pages(t_h, a, b + 1)
        drop_pages(w_h, a, b + 1)
    theta_h = theta.array()
    cum = np.empty(len(t_kf))
    for a in range(0, len(t_kf), INTERVAL_BLOCK):
        t = t_kf[a : a + INTERVAL_BLOCK]
        cum[a : a + len(t)] = interp_bracketed(t, t_h, theta_h)
        for array in (t_h, theta_h):
            drop_pages(array)
    H = np.diff(cum)
    has_h = (t_kf[:-1] >= t_h[0]) & (t_kf[1:] <= t_h[-1])
    for g in gap_starts(t_h, drop_pages):
        has_h &= ~((t_kf[1:] > t_h[g]) & (t_kf[:-1] < t_h[g + 1]))
    for array in (t_h, w_h):
        drop_pages(array)  # and the pages the kernel mapped around each block's reads
    return np.where(has_h, H, 0.0), has_h


def build_intervals(
    primary: PrimaryGyro,
    secondary: SecondaryGyro | None,
    t_camera_s: np.ndarray,
    step_s: float,
    store: Callable[[tuple[int, ...], np.dtype], RowStore] | None = None,
    drop_pages: Callable[..., None] | None = None,
) -> Intervals:
    """Keyframes and interval data for one log, built :data:`INTERVAL_BLOCK` intervals at a
    time (docs/design.md §9).

    The segments of intervals ``k0..k1-1`` are the union of the keyframe times
    ``t_kf[k0..k1]`` and the primary stamps in ``[t_kf[k0], t_kf[k1])`` (the last block
    also takes a stamp equal to the last keyframe): each block computes the same numbers, by
    the same operations, as one pass over the whole stream.

    Args:
        primary, secondary: the gyro streams (file-backed arrays are read a block at a time).
        t_camera_s: camera measurement times (keyframes).
        step_s: largest keyframe interval without an image.
        store: makes the per-sample arrays (segment rates and lengths, each sample's
            segment) from their row shape and dtype, and the secondary's cumulative angle
            (:class:`RowStore`; default in memory, e.g. :class:`diacube.logs.spill.Appender`
            for file-backed ones).
        drop_pages: ``drop_pages(array, start, stop)`` drops the resident pages of rows
            ``start:stop`` of a file-backed gyro array once a block has read them (default:
            nothing; :func:`diacube.logs.spill.evict`).
    """
    store = store or _InMemoryRows
    drop_pages = drop_pages or keep_pages
    t_p, omega_p = primary.t_s, primary.omega_b_radps
    t_kf = _snapped_keyframes(t_p, keyframe_times(t_p[0], t_p[-1], t_camera_s, step_s), drop_pages)
    n = len(t_kf) - 1
    seg_omega, seg_dt = store((3,), np.float64), store((), np.float64)
    sample_seg = store((), np.intp)
    seg_count = np.empty(n, dtype=np.intp)
    W = np.empty((n, 3))
    n_seg = 0
    p_used = int(np.searchsorted(t_p, t_kf[-1], side="right"))
    for k0 in range(0, n, INTERVAL_BLOCK):
        k1 = min(k0 + INTERVAL_BLOCK, n)
        p0 = int(np.searchsorted(t_p, t_kf[k0]))
        p1 = p_used if k1 == n else int(np.searchsorted(t_p, t_kf[k1]))
        lo = max(p0 - 1, 0)
        t_block = t_p[p0:p1]
        u = np.union1d(t_block, t_kf[k0 : k1 + 1])
        t_seg, dt_seg = u[:-1], np.diff(u)
        rate_idx = lo + np.searchsorted(t_p[lo:p1], t_seg, side="right") - 1
        kf_idx = np.searchsorted(t_kf, t_seg, side="right") - 1
        omega = omega_p[rate_idx]
        count = np.bincount(kf_idx - k0, minlength=k1 - k0)
        first = np.concatenate([[0], np.cumsum(count)[:-1]])
        W[k0:k1] = np.add.reduceat(omega * dt_seg[:, None], first, axis=0)
        seg_count[k0:k1] = count
        seg_omega.append(omega)
        seg_dt.append(dt_seg)
        sample_seg.append(n_seg + np.searchsorted(u, t_block))
        n_seg += len(t_seg)
        drop_pages(t_p, lo, p1)
        drop_pages(omega_p, lo, p1)
    for array in (t_p, omega_p):
        drop_pages(array)
    seg_first = np.concatenate([[0], np.cumsum(seg_count)[:-1]])

    H = np.zeros(n)
    has_h = np.zeros(n, dtype=bool)
    if secondary is not None and len(secondary.t_s) > 1:
        H, has_h = _secondary_sums(secondary, t_kf, store, drop_pages)
    return Intervals(
        t_kf, seg_omega.array(), seg_dt.array(), seg_first, seg_count, sample_seg.array(),
        W, H, has_h,
    )  # fmt: skip


def keyframe_index(t_kf_s: np.ndarray, t_s: np.ndarray, tol_s: float = 2 * SNAP_S) -> np.ndarray:
    """Index of the keyframe at each time in ``t_s``; -1 where none is within ``tol_s``."""
    i = np.clip(np.searchsorted(t_kf_s, t_s), 1, len(t_kf_s) - 1)
    i = np.where(np.abs(t_kf_s[i - 1] - t_s) <= np.abs(t_kf_s[i] - t_s), i - 1, i)
    return np.where(np.abs(t_kf_s[i] - t_s) <= tol_s, i, -1)
