"""The smoothers' camera-latency regressor (factors/time_offset.py ``rate_instrument``,
docs/estimator_consistency.md §17, §23): the window mean where the raw rate is white noise,
the samples at the exposure where the rate really varies within the window (interpolated
between their centres, so continuous in the latency), the drift state subtracted."""

import numpy as np
from numpy.testing import assert_allclose

from diacube.factors.time_offset import (
    LATENCY_RATE_HALF_WINDOW_S,
    cumulative_angle,
    mean_rate_at,
    rate_at,
    rate_between_samples_at,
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
"""Instrument vs the samples where the vibration's variance is 10^4 times the noise's:
``k = 1 - c / 10^4`` and the sample's own noise, relative to the vibration amplitude."""
STAMP_EPS_S = 1e-7
"""Queries this far either side of a sample stamp (2e-5 of a sample step)."""
CONTINUITY_TOL = 1e-4
"""Jump of the instrument across a stamp relative to the held sample's jump there: the
interpolation moves ``2 STAMP_EPS_S / DT_S = 4e-5`` of a step between the two queries."""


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


def _vibration(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    vib = 0.1 * np.sin(2 * np.pi * 37.0 * T_S)[:, None] * np.array([1.0, -0.5, 0.3])
    return vib, vib + SIGMA_RADPS * rng.standard_normal((len(T_S), 3))


def test_vibration_gives_the_samples():
    """Where the rate varies much faster than the window (vibration 100 times the noise),
    the window mean would lose it: the instrument is the samples at the query."""
    vib, omega = _vibration(1)
    sample = rate_between_samples_at(T_S, omega, QUERY_S)
    off = np.abs(_instrument(omega) - sample) / np.abs(vib).max(axis=0)
    assert off.max() < VIBRATION_TOL, off.max()


def test_samples_interpolated_between_their_centres():
    """At an interval's centre the held sample itself, a quarter step past it three quarters
    of it and a quarter of the next; before the first centre the first sample."""
    _, omega = _vibration(2)
    centres = 0.5 * (T_S[:-1] + T_S[1:])
    k = np.arange(10, 20)
    assert_allclose(rate_between_samples_at(T_S, omega, centres[k]), omega[k], atol=1e-15)
    quarter = rate_between_samples_at(T_S, omega, centres[k] + 0.25 * DT_S)
    assert_allclose(quarter, 0.75 * omega[k] + 0.25 * omega[k + 1], atol=1e-15)
    assert_allclose(rate_between_samples_at(T_S, omega, np.array([0.0])), omega[:1])


def test_instrument_is_continuous_across_a_sample_stamp():
    """The latency column is the instrument at ``t - tau``: where it stepped at every stamp
    (the held sample), the Gauss-Newton fixed point in ``tau`` was not unique under vibration
    and the fixed-lag smoother ended 1.8 sigma of tau_c (0.3 sigma of the east attitude) from
    batch on the vehicle (docs/estimator_consistency.md §23)."""
    _, omega = _vibration(3)
    stamps = T_S[100:700:7]

    def instrument(t: np.ndarray) -> np.ndarray:
        return rate_instrument(
            T_S, omega, cumulative_angle(T_S, omega), cumulative_angle(T_S, omega**2), t,
            LATENCY_RATE_HALF_WINDOW_S, SIGMA_RADPS**2, stamp_steps(T_S),
        )  # fmt: skip

    jump = instrument(stamps + STAMP_EPS_S) - instrument(stamps - STAMP_EPS_S)
    held = rate_at(T_S, omega, stamps + STAMP_EPS_S) - rate_at(T_S, omega, stamps - STAMP_EPS_S)
    ratio = np.abs(jump).max() / np.abs(held).max()
    assert ratio < CONTINUITY_TOL, ratio
