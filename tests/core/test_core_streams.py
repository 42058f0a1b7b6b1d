"""The shared stream rules of diacube.streams and diacube.units: gaps and ns <-> s."""

import numpy as np
from numpy.testing import assert_array_equal

from diacube.streams import GAP_FACTOR, gap_mask
from diacube.units import seconds_from_ns, stamps_ns


def test_gap_mask_flags_intervals_longer_than_the_factor_times_the_median():
    dt_s = 0.01
    for stretch, is_gap in ((1.01, True), (0.99, False)):
        dt = np.full(20, dt_s)
        dt[7] = GAP_FACTOR * dt_s * stretch
        t = np.concatenate([[0.0], np.cumsum(dt)])
        expected = np.zeros(20, dtype=bool)
        expected[7] = is_gap
        assert_array_equal(gap_mask(t), expected)


def test_gap_mask_same_on_integer_nanoseconds_and_degenerate_streams():
    t_s = np.array([0.0, 0.01, 0.02, 0.1, 0.11])
    assert_array_equal(gap_mask(stamps_ns(t_s, 10**18)), gap_mask(t_s))
    assert gap_mask(np.array([1.0])).shape == (0,)
    assert not gap_mask(np.zeros(4, dtype=np.int64)).any()


def test_ns_seconds_round_trip_is_exact_with_an_epoch_origin():
    t0_ns = 1_700_000_000_123_456_789
    rng = np.random.default_rng(0)
    t_ns = t0_ns + np.sort(rng.integers(0, 3600 * 10**9, 1000))
    t_s = seconds_from_ns(t_ns, t0_ns)
    assert t_s.dtype == np.float64
    assert_array_equal(stamps_ns(t_s, t0_ns), t_ns)
