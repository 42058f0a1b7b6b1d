"""The median and smallest stamp steps, the gap starts and the increasing-stamps check read
block by block (docs/design.md §9): equal to the bit to ``np.median(np.diff(t))``,
``np.min(np.diff(t))``, ``np.flatnonzero(gap_mask(t))`` and ``not np.any(np.diff(t) <= 0)``
on jittered, regular, two-valued, heavy-tailed, integer and gapped stamps of odd and even
lengths; the pages of a file-backed stream are dropped once read."""

import numpy as np
import pytest

from diacube import streams
from diacube.estimator_base import prepare_inputs
from diacube.logs import spill
from diacube.sensors import SensorSpec
from diacube.streams import Log, PrimaryGyro, gap_mask, gap_starts, median_step, min_step

BLOCK = 1000
"""Steps per block in these tests (the longest stream spans 101 blocks)."""
LENGTHS = (10, 1001, 1002, 5001, 100_002)


def _stamps(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "jittered":
        return np.cumsum(rng.uniform(0.0045, 0.0055, n))
    if kind == "regular":
        return 7.0 + 0.005 * np.arange(n)
    if kind == "two_values":
        return np.cumsum(np.where(rng.uniform(size=n) < 0.5, 0.005, 0.005 + 1e-16))
    if kind == "exponential":
        return np.cumsum(rng.exponential(1.0, n))
    if kind == "integer_ns":
        return np.cumsum(rng.integers(4_000_000, 6_000_000, n))
    t = np.cumsum(rng.uniform(0.0045, 0.0055, n))
    t[n // 3 :] += 0.5
    t[2 * n // 3 :] += 2.0
    return t


@pytest.mark.parametrize("n", LENGTHS)
@pytest.mark.parametrize(
    "kind", ["jittered", "regular", "two_values", "exponential", "integer_ns", "gapped"]
)
def test_blockwise_median_step_and_gaps_equal_whole_array(monkeypatch, kind, n):
    monkeypatch.setattr(streams, "STEP_BLOCK", BLOCK)
    t = _stamps(kind, n, np.random.default_rng(n))
    assert median_step(t) == float(np.median(np.diff(t)))
    assert min_step(t) == float(np.min(np.diff(t)))
    want_gaps = np.flatnonzero(gap_mask(t))
    assert np.array_equal(gap_starts(t), want_gaps)
    if kind == "gapped":
        assert len(want_gaps) == 2


def test_file_backed_stamps_leave_no_page_resident(monkeypatch):
    monkeypatch.setattr(streams, "STEP_BLOCK", BLOCK)
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    t = _stamps("gapped", 100_002, np.random.default_rng(1))
    parked = spill.spilled(t.shape, [t])
    assert median_step(parked, spill.evict) == float(np.median(np.diff(t)))
    assert np.array_equal(gap_starts(parked, spill.evict), np.flatnonzero(gap_mask(t)))
    assert spill.resident_kib() == 0


@pytest.mark.parametrize("n", LENGTHS)
def test_strictly_increasing_finds_a_bad_step_in_any_block(monkeypatch, n):
    monkeypatch.setattr(streams, "STEP_BLOCK", BLOCK)
    t = 7.0 + 0.005 * np.arange(n)
    assert streams.strictly_increasing(t)
    for k in sorted({1, BLOCK - 1, BLOCK, BLOCK + 1, n - 1} & set(range(1, n))):
        for bad in (t[k - 1], t[k - 1] - 0.001):  # a repeated and a backward stamp
            u = t.copy()
            u[k] = bad
            assert streams.strictly_increasing(u) == (not np.any(np.diff(u) <= 0.0))
            assert not streams.strictly_increasing(u)
    u = t.copy()
    u[n // 2] = np.nan  # a NaN step is not a bad step, as in np.diff(t) <= 0
    assert streams.strictly_increasing(u) == (not np.any(np.diff(u) <= 0.0))


def test_input_check_of_a_file_backed_primary_drops_its_pages():
    n = 40 * streams.STEP_BLOCK
    t = spill.spilled((n,), [0.005 * np.arange(n)], min_bytes=0)
    omega = spill.spilled((n, 3), [np.zeros((n, 3))], min_bytes=0)
    log = Log(sensors=SensorSpec(), primary=PrimaryGyro(t, omega), drop_pages=spill.evict)
    spill.evict(t)
    inputs, _ = prepare_inputs(log, None, 10.0)
    assert inputs.primary.t_s is t
    assert spill.resident_kib() == 0
