"""The reader's stream statistics read the stamp steps block by block (docs/design.md §9):
the same count, rate and gaps as the whole-stream differences, and a file-backed stream's
pages dropped after."""

import numpy as np
import pytest

from diacube.logs import spill
from diacube.logs.reader import StreamStats, stream_stats
from diacube.streams import STEP_BLOCK, gap_mask
from diacube.units import NS_PER_S, seconds_from_ns

STEP_NS = 5_000_000
"""200 Hz."""
EPOCH_NS = 1_700_000_000_000_000_000
RESIDENT_MAX_KIB = 128
"""Spill pages left mapped after the statistics of a file-backed stream, at most."""


def _whole_stream(t_ns: np.ndarray, t0_ns: int) -> StreamStats:
    """The statistics from whole-stream differences (the definition)."""
    if len(t_ns) < 2:
        return StreamStats(len(t_ns), 0.0, 0.0, 0, 0.0, 0.0)
    dt = np.diff(t_ns)
    med = float(np.median(dt))
    gaps = gap_mask(t_ns)
    k = int(np.argmax(dt))
    return StreamStats(
        count=len(t_ns),
        duration_s=float(seconds_from_ns(t_ns[-1], t_ns[0])),
        rate_hz=NS_PER_S / med if med > 0 else 0.0,
        gaps=int(gaps.sum()),
        largest_gap_s=float(seconds_from_ns(dt[k])) if gaps.any() else 0.0,
        largest_gap_at_s=float(seconds_from_ns(t_ns[k], t0_ns)) if gaps.any() else 0.0,
    )


def _stamps(n: int, kind: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    steps = np.full(max(n - 1, 0), STEP_NS, np.int64)
    if kind != "regular":
        steps += rng.integers(-3000, 3000, len(steps))
    if kind in ("gaps", "tied_gaps") and n > 10:
        where = rng.choice(len(steps), 5, replace=False)
        gap = 8 * STEP_NS if kind == "tied_gaps" else rng.integers(4 * STEP_NS, 20 * STEP_NS, 5)
        steps[where] = gap
    return EPOCH_NS + np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 1000, STEP_BLOCK + 1, 3 * STEP_BLOCK + 17])
@pytest.mark.parametrize("kind", ["regular", "jitter", "gaps", "tied_gaps"])
def test_block_wise_statistics_equal_the_whole_stream_ones(n, kind):
    t_ns = _stamps(n, kind, seed=n)
    assert stream_stats(t_ns, EPOCH_NS) == _whole_stream(t_ns, EPOCH_NS)


def test_statistics_of_a_file_backed_stream_leave_its_pages_dropped():
    t_ns = _stamps(20 * STEP_BLOCK, "gaps", seed=3)
    mapped = spill.spilled(t_ns.shape, [t_ns], min_bytes=0, dtype=np.int64)
    spill.evict(mapped)
    assert stream_stats(mapped, EPOCH_NS, spill.evict) == _whole_stream(t_ns, EPOCH_NS)
    assert spill.resident_kib() <= RESIDENT_MAX_KIB
