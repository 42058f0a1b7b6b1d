"""Allan deviation: a long static simulation recovers the configured noise."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube.allan import fit_noise, overlapping_adev
from diacube.sensors import GyroSpec, SensorSpec
from diacube.sim.simulate import simulate_log
from diacube.units import DPH_PER_RTH, DPRH

NOISE_RTOL = 0.10
"""Fitted ARW and bias instability vs configured (within 10 %)."""
STATIC_HOURS = 8.0
"""Length of the static log: the floor is read at tau ~ 100-1500 s with >= 20 clusters."""
RRW_RTOL = 0.25
"""Fitted rate random walk of one 4000 s random-walk realisation (scatter about 15 %)."""
RATE_HZ = 10.0
"""Gyro rate of the long log (keeps it fast; the -1/2 slope is still seen from 0.1 s)."""

MEMS = GyroSpec(rate_hz=RATE_HZ, arw_dprh=0.2, bias_instability_dph=10.0, bias_corr_time_s=1e5)
"""Cheap MEMS whose floor (0.664 x 10 deg/h) rises above the ARW line from tau ~ 3 s."""


@pytest.fixture(scope="module")
def static_log():
    spec = SensorSpec(
        primary=MEMS, secondary=dataclasses.replace(SensorSpec().secondary, rate_hz=RATE_HZ)
    )
    return simulate_log("static", STATIC_HOURS * 3600.0, 7, images=False, sensors=spec)


def test_long_static_allan_matches_configured_arw_and_bias_instability(static_log):
    rates = static_log.primary.omega_b_radps
    taus, adev = overlapping_adev(rates, RATE_HZ)
    assert adev.shape == (len(taus), 3)
    for axis in range(3):
        fit = fit_noise(taus, adev[:, axis], len(rates))
        assert_allclose(
            [fit.arw_dprh, fit.bias_instability_dph],
            [MEMS.arw_dprh, MEMS.bias_instability_dph],
            rtol=NOISE_RTOL,
            err_msg=f"axis {axis}: fitted ARW / BI vs configured (rtol {NOISE_RTOL})",
        )
        assert fit.rate_rw_dph_per_rth is None, "no rate random walk was configured"
    sec = static_log.secondary.omega_h_radps
    taus_h, adev_h = overlapping_adev(sec, RATE_HZ)
    fit_h = fit_noise(taus_h, adev_h, len(sec))
    arw_h = static_log.sensors.secondary.arw_dprh
    assert_allclose(fit_h.arw_dprh, arw_h, rtol=NOISE_RTOL, err_msg="secondary ARW")


def test_adev_of_white_noise_and_rate_random_walk():
    """Synthetic: ADEV(tau) = N / sqrt(tau) exactly in expectation; K from the +1/2 slope."""
    rng = np.random.default_rng(1)
    rate_hz, n = 100.0, 400_000
    arw, rrw = 0.3, 200.0  # deg/rt(h), deg/h/rt(h): RRW dominates from tau ~ 9 s
    white = rng.standard_normal(n) * arw * DPRH * np.sqrt(rate_hz)
    walk = np.cumsum(rng.standard_normal(n)) * rrw * DPH_PER_RTH / np.sqrt(rate_hz)
    taus, adev = overlapping_adev(white, rate_hz, np.array([0.01, 0.1, 1.0, 10.0]))
    assert_allclose(taus, [0.01, 0.1, 1.0, 10.0], rtol=1e-12)
    assert_allclose(adev * np.sqrt(taus) / DPRH, arw, rtol=0.05)
    fit_white = fit_noise(*overlapping_adev(white, rate_hz), n)
    assert fit_white.bias_instability_dph is None and fit_white.rate_rw_dph_per_rth is None
    assert_allclose(fit_white.arw_dprh, arw, rtol=0.02)
    fit = fit_noise(*overlapping_adev(white + walk, rate_hz), n)
    assert_allclose(fit.arw_dprh, arw, rtol=NOISE_RTOL)
    assert_allclose(fit.rate_rw_dph_per_rth, rrw, rtol=RRW_RTOL)


def test_adev_rejects_too_short_input():
    with pytest.raises(ValueError, match="at least 3"):
        overlapping_adev(np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="no cluster time"):
        overlapping_adev(np.zeros(10), 1.0, np.array([100.0]))
