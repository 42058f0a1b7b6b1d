"""Sample conventions (docs/design.md §6): a log written with ``instant`` or ``previous``
rates is honoured by the estimators; read as ``hold`` it is off by half a sample (or a whole
one). Noise-free survey logs, zero sensor errors, the primaries-only reference (plain
integration of the raw primaries) and the batch smoother."""

import dataclasses

import numpy as np
import pytest

from diacube.ekf.config import EkfConfig
from diacube.ekf.run import run_primaries_only
from diacube.metrics import attitude_error_n
from diacube.sensors import SensorErrors, SensorSpec
from diacube.sim.simulate import simulate_log
from diacube.streams import hold_rates, to_hold_convention
from diacube.units import DEG

DURATION_S = 20.0
"""Log length: the survey's first turn about x (peak rate 24 deg/s) starts at 5 s."""
HONOURED_FRACTION = 0.05
"""Attitude error with the convention honoured, as a fraction of the mis-declared error."""
SHIFT_TOL_REL = 0.2
"""The mis-declared error matches the predicted time shift within this fraction."""
EXACT_TOL_DEG = 1e-9
"""``previous`` restamped to ``hold``: exact."""

ZERO_ERRORS = SensorErrors(scale_factor_ppm=np.zeros(3), drift_dph=np.zeros(3))


def _log(convention: str):
    base = SensorSpec()
    spec = dataclasses.replace(
        base,
        primary=dataclasses.replace(base.primary, sample_convention=convention),
        secondary=dataclasses.replace(base.secondary, sample_convention=convention),
    )
    return simulate_log(
        "survey", DURATION_S, 0, images=False, sensors=spec, errors=ZERO_ERRORS,
        noise_free=True, progress=False, initial_attitude_sigma_deg=0.0,
    )  # fmt: skip


def _declared_hold(log):
    spec = log.sensors
    return dataclasses.replace(
        log,
        sensors=dataclasses.replace(
            spec,
            primary=dataclasses.replace(spec.primary, sample_convention="hold"),
            secondary=dataclasses.replace(spec.secondary, sample_convention="hold"),
        ),
    )


def _max_error_deg(result, log) -> float:
    t_true = log.truth.t_s
    keep = np.isin(np.round(result.t_gyro_s, 9), np.round(t_true, 9))
    idx = np.searchsorted(np.round(t_true, 9), np.round(result.t_gyro_s[keep], 9))
    err = attitude_error_n(result.R_nb_gyro[keep], log.truth.R_nb[idx])
    return float(np.max(np.linalg.norm(err, axis=1)) / DEG)


@pytest.mark.parametrize(("convention", "shift_samples"), [("instant", 0.5), ("previous", 1.0)])
def test_convention_removes_the_sample_shift(convention, shift_samples):
    log = _log(convention)
    dt = 1.0 / log.sensors.primary.rate_hz
    # Reading the rates as hold shifts the integrated attitude by shift_samples * dt: its
    # error is the rotation over that time, at most |omega| * shift * dt.
    predicted_deg = np.max(np.linalg.norm(log.truth.omega_b_radps, axis=1)) * shift_samples * dt
    predicted_deg /= DEG
    honoured = _max_error_deg(run_primaries_only(log, None, EkfConfig()), log)
    wrong = _max_error_deg(run_primaries_only(_declared_hold(log), None, EkfConfig()), log)
    assert abs(wrong - predicted_deg) < SHIFT_TOL_REL * predicted_deg, (wrong, predicted_deg)
    assert honoured < HONOURED_FRACTION * wrong, (honoured, wrong)
    if convention == "previous":
        assert honoured < EXACT_TOL_DEG, honoured


def test_smoother_honours_the_convention():
    """Batch smoother, secondary gyro only: the instant log gives the hold log's result."""
    from diacube.graph.config import SmootherConfig
    from diacube.graph.run import run_batch

    log = _log("instant")
    honoured = _max_error_deg(run_batch(log, None, SmootherConfig()), log)
    wrong = _max_error_deg(run_batch(_declared_hold(log), None, SmootherConfig()), log)
    assert honoured < HONOURED_FRACTION * wrong, (honoured, wrong)


def test_hold_rates_conversions():
    t = np.array([0.0, 0.1, 0.2, 0.3])
    w = np.array([1.0, 2.0, 4.0, 8.0])
    assert np.array_equal(hold_rates(t, w, "hold")[1], w)
    assert np.allclose(hold_rates(t, w, "instant")[1], [1.5, 3.0, 6.0, 8.0])
    t_prev, w_prev = hold_rates(t, w, "previous")
    assert np.allclose(t_prev, [-0.1, 0.0, 0.1, 0.2]) and np.array_equal(w_prev, w)
    log = to_hold_convention(_log("previous"))
    assert log.sensors.primary.sample_convention == "hold"
    assert log.primary.t_s[0] == 0.0
