"""The keyframe intervals built block by block of intervals (docs/design.md §9): equal to
the bit to one pass over the whole streams, in memory and file-backed, with camera times
on and near gyro stamps, a gap in the secondary and blocks of every size; the gyro pages
the build reads are dropped."""

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from diacube.factors import keyframes
from diacube.factors.keyframes import SNAP_S, build_intervals, keyframe_times
from diacube.logs import spill
from diacube.streams import PrimaryGyro, SecondaryGyro, gap_mask

N_SAMPLES = 20_011
"""Primary samples (about 100 s at 200 Hz)."""
STEP_S = 0.1
"""Keyframe interval without an image, s."""
FIELDS = ("t_kf_s", "seg_omega_b", "seg_dt_s", "seg_first", "seg_count", "sample_seg")
FIELDS += ("W", "H", "has_h")
LEFT_MAPPED_MAX_KIB = 0
"""Resident pages of spill files left by the build (every page read is dropped, the built
arrays are not read yet)."""


def _whole_stream(primary, secondary, t_camera_s, step_s):
    """The intervals from whole-stream arrays (one union of stamps, one ``reduceat``, one
    ``cumsum`` of the secondary): the reference the blocks must equal."""
    t_p = primary.t_s
    t_kf = keyframe_times(t_p[0], t_p[-1], t_camera_s, step_s)
    near = np.clip(np.searchsorted(t_p, t_kf), 1, len(t_p) - 1)
    near = np.where(np.abs(t_p[near - 1] - t_kf) < np.abs(t_p[near] - t_kf), near - 1, near)
    t_kf = np.unique(np.where(np.abs(t_p[near] - t_kf) < SNAP_S, t_p[near], t_kf))
    used = t_p <= t_kf[-1]
    u = np.union1d(t_p[used], t_kf)
    seg_t, seg_dt = u[:-1], np.diff(u)
    seg_omega = primary.omega_b_radps[np.searchsorted(t_p, seg_t, side="right") - 1]
    kf_idx = np.searchsorted(t_kf, seg_t, side="right") - 1
    seg_count = np.bincount(kf_idx, minlength=len(t_kf) - 1)
    seg_first = np.concatenate([[0], np.cumsum(seg_count)[:-1]])
    W = np.add.reduceat(seg_omega * seg_dt[:, None], seg_first, axis=0)
    t_h = secondary.t_s
    theta_h = np.concatenate([[0.0], np.cumsum(secondary.omega_h_radps[:-1] * np.diff(t_h))])
    H = np.diff(np.interp(t_kf, t_h, theta_h))
    has_h = (t_kf[:-1] >= t_h[0]) & (t_kf[1:] <= t_h[-1])
    for g in np.flatnonzero(gap_mask(t_h)):
        has_h &= ~((t_kf[1:] > t_h[g]) & (t_kf[:-1] < t_h[g + 1]))
    sample_seg = np.searchsorted(u, t_p[used])
    values = (t_kf, seg_omega, seg_dt, seg_first, seg_count, sample_seg, W)
    return dict(zip(FIELDS, (*values, np.where(has_h, H, 0.0), has_h), strict=True))


def _streams(rng: np.random.Generator, file_backed: bool):
    """Jittered 200 Hz primaries; a secondary starting later, stopping earlier, with a gap;
    camera times between stamps, on a stamp, within the snap of one and at the last."""
    t_p = 10.0 + np.cumsum(rng.uniform(0.0045, 0.0055, N_SAMPLES))
    omega = rng.normal(0.0, 0.2, (N_SAMPLES, 3))
    t_h = t_p[40:-30] + 0.0013
    keep = (t_h < 50.0) | (t_h > 50.4)
    t_h, w_h = t_h[keep], rng.normal(0.0, 0.2, int(keep.sum()))
    t_cam = np.sort(rng.uniform(t_p[0], t_p[-1], 400))
    t_cam = np.concatenate([t_cam, t_p[[3, 777, 5000]], t_p[[9000]] + 0.3 * SNAP_S, t_p[-1:]])
    if file_backed:
        t_p, omega, t_h, w_h = (spill.spilled(a.shape, [a]) for a in (t_p, omega, t_h, w_h))
    return PrimaryGyro(t_p, omega), SecondaryGyro(t_h, w_h), t_cam


@pytest.mark.parametrize("block", [1, 7, 1000, 10**6])
@pytest.mark.parametrize("file_backed", [False, True])
def test_blocks_equal_the_whole_stream_bit_for_bit(monkeypatch, block, file_backed):
    monkeypatch.setattr(keyframes, "INTERVAL_BLOCK", block)
    if file_backed:
        monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    primary, secondary, t_cam = _streams(np.random.default_rng(3), file_backed)
    store, drop = (spill.Appender, spill.evict) if file_backed else (None, None)
    got = build_intervals(primary, secondary, t_cam, STEP_S, store=store, drop_pages=drop)
    if file_backed:
        assert spill.resident_kib() <= LEFT_MAPPED_MAX_KIB
    want = _whole_stream(primary, secondary, t_cam, STEP_S)
    assert not want["has_h"].all() and want["has_h"].any()  # the gap and the ends count
    for name in FIELDS:
        value = getattr(got, name)
        assert value.dtype == want[name].dtype, name
        assert_array_equal(value, want[name], err_msg=name)


INTERP_STREAM_MIB = 16
"""Size of each file-backed stream the interpolation below reads."""
INTERP_COPY_MAX_KIB = 512
"""Memory numpy may allocate for one bracketed interpolation of 4,096 queries spanning 20,000
stamps (copies of those rows and the result: 345 KiB), at most."""


def test_interp_bracketed_equals_np_interp_and_copies_no_stream():
    """The rows bracketing the queries give np.interp's numbers to the bit (queries before,
    after and on the stamps), and only those rows are read: np.interp itself copies a
    read-only file-mapped stream whole at every call."""
    import tracemalloc

    rng = np.random.default_rng(7)
    n = INTERP_STREAM_MIB * 2**20 // 8
    t_s = np.cumsum(rng.uniform(0.004, 0.006, n))
    values = np.cumsum(rng.normal(size=n))
    mapped_t, mapped_v = (spill.spilled((n,), [a], min_bytes=0) for a in (t_s, values))
    queries = [
        np.sort(rng.uniform(t_s[1000], t_s[1000 + 20_000], 4096)),
        np.concatenate([[t_s[0] - 1.0, t_s[0]], t_s[5:9], [t_s[-1], t_s[-1] + 1.0]]),
        t_s[[17]],
        np.sort(rng.uniform(t_s[0] - 1.0, t_s[-1] + 1.0, 999)),
        np.zeros(0),
    ]
    for q in queries:
        assert_array_equal(
            keyframes.interp_bracketed(q, mapped_t, mapped_v), np.interp(q, t_s, values)
        )
    q = queries[0]
    tracemalloc.start()
    try:
        np.interp(q, mapped_t, mapped_v)
        _, whole = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        keyframes.interp_bracketed(q, mapped_t, mapped_v)
        _, bracketed = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert whole >= 2 * INTERP_STREAM_MIB * 2**20  # the copies the bracketing avoids
    assert bracketed <= INTERP_COPY_MAX_KIB * 1024
