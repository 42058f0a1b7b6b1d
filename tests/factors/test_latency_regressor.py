"""The smoothers' camera-latency regressor (factors/time_offset.py ``rate_instrument``,
docs/estimator_consistency.md §17): the window mean where the raw rate is white noise, the
held sample where the rate really varies within the window, the drift state subtracted."""

import numpy as np
from numpy.testing import assert_allclose

from diacube.factors.time_offset import (
    LATENCY_RATE_HALF_WINDOW_S,
    cumulative_angle,
    mean_rate_at,
    rate_at,
    rate_instrument,
    stamp_steps,
)

DT_S = 0.005
"""200 Hz primaries."""
SIGMA_RADPS = 1e-3
"""White noise of one raw sample."""
T_S = np.arange(0.0, 4.0, DT_S)
QUERY_S = np.arange(0.5, 3.5, 0.05)
MIN_STEP_S = stamp_steps(T_S)[1]
MEAN_TOL_RADPS = 1e-12
"""Window mean of a constant rate (exact up to rounding)."""
VIBRATION_TOL = 0.02
"""Instrument vs held sample where the vibration's variance is 10^4 times the noise's:
``k = 1 - c / 10^4`` and the sample's own noise, relative to the vibration amplitude."""


def _instrument(omega: np.ndarray) -> np.ndarray:
    return rate_instrument(
        T_S, omega, cumulative_angle(T_S, omega), cumulative_angle(T_S, omega**2), QUERY_S,
        LATENCY_RATE_HALF_WINDOW_S, SIGMA_RADPS**2, stamp_steps(T_S),
    )  # fmt: skip


def test_window_mean_of_a_constant_rate_and_at_the_ends():
    omega = np.tile([0.3, -0.1, 0.08], (len(T_S), 1))
    theta = cumulative_angle(T_S, omega)
    ends = np.array([0.0, 0.03, T_S[-1]])  # windows cut by the start and the end of the log
    for t in (QUERY_S, ends):
        assert_allclose(
            mean_rate_at(T_S, theta, t, 0.1, MIN_STEP_S), omega[: len(t)], atol=MEAN_TOL_RADPS
        )


def test_white_noise_gives_the_window_mean():
    """Where the samples are the noise alone, the sample's own noise stays out of it."""
    rng = np.random.default_rng(0)
    omega = np.array([0.02, 0.0, 0.078]) + SIGMA_RADPS * rng.standard_normal((len(T_S), 3))
    theta = cumulative_angle(T_S, omega)
    mean = mean_rate_at(T_S, theta, QUERY_S, LATENCY_RATE_HALF_WINDOW_S, MIN_STEP_S)
    assert_allclose(_instrument(omega), mean, rtol=0, atol=MEAN_TOL_RADPS)


def test_vibration_gives_the_held_sample():
    """Where the rate varies much faster than the window (vibration 100 times the noise),
    the window mean would lose it: the instrument is the sample."""
    rng = np.random.default_rng(1)
    vib = 0.1 * np.sin(2 * np.pi * 37.0 * T_S)[:, None] * np.array([1.0, -0.5, 0.3])
    omega = vib + SIGMA_RADPS * rng.standard_normal((len(T_S), 3))
    sample = rate_at(T_S, omega, QUERY_S)
    off = np.abs(_instrument(omega) - sample) / np.abs(vib).max(axis=0)
    assert off.max() < VIBRATION_TOL, off.max()
