"""SlidingRows reads and writes like the whole array over its span and refuses rows outside
it (the fixed-lag window's storage, docs/design.md §5)."""

import numpy as np
import pytest

from diacube.graph.sliding import MIN_CAPACITY, SlidingRows

N_ROWS = 1000
SPAN = 150
"""Rows left after each release in the random walk below (10 more are appended before the
next): the buffer stays within twice the rows held at once."""


def test_sliding_rows_match_the_whole_array():
    rng = np.random.default_rng(0)
    whole = np.full((N_ROWS, 2, 3), np.nan)
    rows = SlidingRows((2, 3), np.nan)
    allocated = 0
    for hi in range(10, N_ROWS + 1, 10):
        rows.extend(hi)
        rows.release(max(0, hi - SPAN + int(rng.integers(0, 20))))
        lo = rows.lo
        allocated = max(allocated, rows.nbytes)
        new = slice(hi - 10, hi)
        value = rng.normal(size=(10, 2, 3))
        whole[new], rows[new] = value, value
        picked = rng.integers(lo, hi, size=7)
        value = rng.normal(size=7)
        whole[picked, 1, 2], rows[picked, 1, 2] = value, value
        k = int(rng.integers(lo, hi))
        whole[k, 0], rows[k, 0] = 1.5, 1.5
        np.testing.assert_array_equal(rows[lo:hi], whole[lo:hi])
        np.testing.assert_array_equal(rows[picked], whole[picked])
        np.testing.assert_array_equal(rows[k], whole[k])
        np.testing.assert_array_equal(rows[picked, :, 1:], whole[picked, :, 1:])
    assert allocated <= max(2 * (SPAN + 10), MIN_CAPACITY) * 6 * 8


def test_new_rows_take_the_fill_and_rows_outside_the_span_raise():
    rows = SlidingRows((), 7.0)
    rows.extend(100)
    rows[:] = 1.0
    rows.release(90)
    rows.extend(200)
    assert np.all(rows[90:100] == 1.0) and np.all(rows[100:200] == 7.0)
    for bad in (89, 200, np.array([95, 89]), slice(80, 95), slice(95, 201)):
        with pytest.raises(IndexError):
            rows[bad]
    with pytest.raises(IndexError):
        rows[np.ones(110, dtype=bool)]
