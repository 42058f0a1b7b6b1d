"""Keyframe grid and per-interval gyro data (docs/design.md §3).

Keyframes are the camera measurement times (reference and test images) plus one every
``keyframe_interval_s`` where there is no image, between the first and last primary sample.
A keyframe may fall between two gyro samples (real logs): the sample's constant rate
(``omega[k]`` over ``[t[k], t[k+1])``, :mod:`diacube.streams`) is then split at the
keyframe time, so every interval is a list of *segments* with a rate and a length.
Sums for the delta factor come from the cumulative angle of each gyro, which is exact for
piecewise-constant rates.
"""

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from diacube.streams import PrimaryGyro, SecondaryGyro, gap_mask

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


def build_intervals(
    primary: PrimaryGyro,
    secondary: SecondaryGyro | None,
    t_camera_s: np.ndarray,
    step_s: float,
) -> Intervals:
    """Keyframes and interval data for one log."""
    t_p = primary.t_s
    t_kf = keyframe_times(t_p[0], t_p[-1], t_camera_s, step_s)
    near = np.clip(np.searchsorted(t_p, t_kf), 1, len(t_p) - 1)
    near = np.where(np.abs(t_p[near - 1] - t_kf) < np.abs(t_p[near] - t_kf), near - 1, near)
    t_kf = np.where(np.abs(t_p[near] - t_kf) < SNAP_S, t_p[near], t_kf)
    t_kf = np.unique(t_kf)

    used = t_p <= t_kf[-1]
    u = np.union1d(t_p[used], t_kf)
    seg_t, seg_dt = u[:-1], np.diff(u)
    rate_idx = np.searchsorted(t_p, seg_t, side="right") - 1
    kf_idx = np.searchsorted(t_kf, seg_t, side="right") - 1
    seg_omega = primary.omega_b_radps[rate_idx]
    seg_count = np.bincount(kf_idx, minlength=len(t_kf) - 1)
    seg_first = np.concatenate([[0], np.cumsum(seg_count)[:-1]])
    W = np.add.reduceat(seg_omega * seg_dt[:, None], seg_first, axis=0)
    sample_seg = np.searchsorted(u, t_p[used])

    H = np.zeros(len(t_kf) - 1)
    has_h = np.zeros(len(t_kf) - 1, dtype=bool)
    if secondary is not None and len(secondary.t_s) > 1:
        t_h = secondary.t_s
        dt_h = np.diff(t_h)
        theta_h = np.concatenate([[0.0], np.cumsum(secondary.omega_h_radps[:-1] * dt_h)])
        cum = np.interp(t_kf, t_h, theta_h)
        H = np.diff(cum)
        has_h = (t_kf[:-1] >= t_h[0]) & (t_kf[1:] <= t_h[-1])
        gaps = np.flatnonzero(gap_mask(t_h))
        for g in gaps:
            has_h &= ~((t_kf[1:] > t_h[g]) & (t_kf[:-1] < t_h[g + 1]))
        H = np.where(has_h, H, 0.0)
    return Intervals(t_kf, seg_omega, seg_dt, seg_first, seg_count, sample_seg, W, H, has_h)


def keyframe_index(t_kf_s: np.ndarray, t_s: np.ndarray, tol_s: float = 2 * SNAP_S) -> np.ndarray:
    """Index of the keyframe at each time in ``t_s``; -1 where none is within ``tol_s``."""
    i = np.clip(np.searchsorted(t_kf_s, t_s), 1, len(t_kf_s) - 1)
    i = np.where(np.abs(t_kf_s[i - 1] - t_s) <= np.abs(t_kf_s[i] - t_s), i - 1, i)
    return np.where(np.abs(t_kf_s[i] - t_s) <= tol_s, i, -1)
