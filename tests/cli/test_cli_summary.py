"""Run summary (diacube.app.summary): stable keys, truth comparison, JSON, tables.

Results come from real estimators on simulated logs; the attitude-error figures are
checked against cases whose answer is known in closed form.
"""

import dataclasses
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from rich.console import Console

from diacube import so3
from diacube.app.config import RunConfig
from diacube.app.registry import get_estimator
from diacube.app.summary import (
    comparison_rows,
    comparison_table,
    summarize,
    summary_table,
    term_error,
    write_summary_json,
)
from diacube.frames import matrix_from_ypr
from diacube.metrics import (
    attitude_error_n,
    earth_axis_n,
    earth_axis_sigma_rad,
    ned_covariance_rad2,
)
from diacube.sensors import SensorErrors
from diacube.sim.simulate import simulate_log
from diacube.streams import PrimaryGyro
from diacube.units import DEG, DPH

ATT_TOL_DEG = 1e-4
"""Attitude-error tolerance where the answer is exact up to integration round-off."""
SIGMA_REL_TOL = 0.03
"""Monte Carlo tolerance on a standard deviation (20,000 draws: ~0.5 % one sigma)."""

TOP_KEYS = {
    "estimator",
    "log",
    "duration_s",
    "runtime_s",
    "realtime_factor",
    "attitude_error_deg",
    "relative_attitude_error_deg",
    "unobservable_direction",
    "scale_factor_ppm",
    "drift_dph",
    "secondary",
    "focal_error_ppm",
    "misalignment_urad",
    "camera_time_offset_ms",
    "secondary_time_offset_ms",
    "camera",
    "unobservable",
    "warnings",
    "diagnostics",
}


@pytest.fixture(scope="module")
def survey_log():
    return simulate_log("survey", 60.0, seed=3, images=False, progress=False)


def _run(name, log):
    return get_estimator(name)(log, None, RunConfig())


def test_summary_has_the_stable_keys_and_truth_terms(survey_log):
    result = _run("primaries-only", survey_log)
    s = summarize(result, survey_log, "survey.mcap")
    assert set(s) == TOP_KEYS
    assert s["estimator"] == "primaries-only" and s["log"] == "survey.mcap"
    assert set(s["attitude_error_deg"]) == {"north", "east", "down", "angle"}
    assert set(s["relative_attitude_error_deg"]) == {"angle"}
    for axis in [*s["attitude_error_deg"].values(), s["relative_attitude_error_deg"]["angle"]]:
        assert set(axis) == {"rms", "max", "final"}
        assert 0 <= axis["rms"] <= axis["max"] and abs(axis["final"]) <= axis["max"]
    angle = s["attitude_error_deg"]["angle"]
    assert angle["final"] >= 0
    parts = [s["attitude_error_deg"][a]["final"] for a in ("north", "east", "down")]
    assert angle["final"] == pytest.approx(np.linalg.norm(parts), rel=1e-9)
    u = s["unobservable_direction"]
    lat = survey_log.sensors.latitude_deg * DEG
    assert_allclose(u["axis_n"], earth_axis_n(lat), rtol=0, atol=1e-12)
    assert "Earth's spin axis" in u["note"] and "initial attitude" in u["note"]
    # primaries-only keeps the initial prior there: sigma grows from the prior by ARW only
    prior_deg = survey_log.sensors.initial_attitude_sigma_deg
    assert u["sigma_deg"]["initial"] == pytest.approx(prior_deg, rel=1e-6)
    assert u["sigma_deg"]["final"] >= u["sigma_deg"]["initial"]
    for term in (s["scale_factor_ppm"], s["drift_dph"]):
        assert set(term) == {"estimate", "sigma", "truth"}
        assert all(len(term[k]) == 3 for k in term)
    assert set(s["secondary"]) == {"scale_factor_ppm", "drift_dph"}
    assert set(s["camera"]) >= {"measurements", "accepted", "rejected"}
    errors = survey_log.truth.errors
    assert_allclose(s["scale_factor_ppm"]["truth"], errors.scale_factor_ppm, rtol=0, atol=1e-9)
    # the simulator's truth carries the time-varying drift (constant + bias wander)
    truth, t_end = survey_log.truth, result.keyframes.t_s[-1]
    b_end_dph = [np.interp(t_end, truth.t_s, truth.b_g_radps[:, i]) / DPH for i in range(3)]
    assert_allclose(s["drift_dph"]["truth"], b_end_dph, rtol=0, atol=1e-9)
    assert s["focal_error_ppm"]["truth"] == pytest.approx(errors.focal_error_ppm, abs=1e-9)
    # primaries-only keeps its priors: estimate 0, sigma = data-sheet prior, error = -truth
    assert_allclose(s["scale_factor_ppm"]["estimate"], 0.0, rtol=0, atol=1e-9)
    prior_ppm = survey_log.sensors.primary.scale_factor_sigma_ppm
    assert_allclose(s["scale_factor_ppm"]["sigma"], prior_ppm, rtol=1e-9, atol=0)
    assert_allclose(term_error(s["scale_factor_ppm"]), -errors.scale_factor_ppm, rtol=0, atol=1e-9)
    assert s["duration_s"] == pytest.approx(survey_log.duration_s)
    assert s["realtime_factor"] == pytest.approx(s["duration_s"] / s["runtime_s"])
    assert "s" in s["unobservable"]


def test_attitude_error_of_a_known_drift_grows_linearly():
    """Static level carrier heading north, ideal gyros plus a body-z drift b: the NED error
    is ``(0, 0, b t)`` (about down), so down final = b T, max = b T and rms = b T / sqrt(3)
    (linear growth); north and east stay ~0, and the attitude relative to the start has the
    same angle (the start is exact)."""
    log = simulate_log(
        "static",
        60.0,
        seed=0,
        images=False,
        noise_free=True,
        progress=False,
        initial_ypr_deg=(0.0, 0.0, 0.0),
        initial_attitude_sigma_deg=0.0,  # closed-form error from the exact start
    )
    drift_dph = 36.0
    omega = log.truth.omega_b_radps + np.array([0.0, 0.0, drift_dph * DPH])
    zero = SensorErrors(scale_factor_ppm=np.zeros(3), drift_dph=np.zeros(3))
    biased = dataclasses.replace(
        log,
        primary=PrimaryGyro(log.truth.t_s, omega),
        truth=dataclasses.replace(log.truth, errors=zero),
    )
    s = summarize(_run("primaries-only", biased), biased, "static.mcap")
    T_h = (log.primary.t_s[-1] - log.primary.t_s[0]) / 3600.0
    expected = drift_dph * T_h
    want = [expected, expected, expected / np.sqrt(3.0)]
    for name, stats in (
        ("down", s["attitude_error_deg"]["down"]),
        ("angle", s["attitude_error_deg"]["angle"]),
        ("since start", s["relative_attitude_error_deg"]["angle"]),
    ):
        got = [stats["final"], stats["max"], stats["rms"]]
        assert_allclose(got, want, rtol=0, atol=5 * ATT_TOL_DEG, err_msg=f"{name} {got} vs {want}")
    for axis in ("north", "east"):
        assert s["attitude_error_deg"][axis]["max"] < 10 * ATT_TOL_DEG


def test_attitude_error_is_small_near_90_deg_pitch_where_euler_differences_blow_up():
    """At 89.9 deg pitch a 0.01 deg rotation error moves heading and roll by degrees; the
    NED rotation vector stays 0.01 deg."""
    R_true = matrix_from_ypr(np.array([0.3, 89.9 * DEG, -0.2]))[None]
    e_n = np.array([0.0, 0.0, 0.01 * DEG])
    R_est = so3.exp(e_n) @ R_true
    assert_allclose(attitude_error_n(R_est, R_true), e_n[None], rtol=0, atol=1e-12)


def test_ideal_gyros_give_zero_attitude_error():
    log = simulate_log(
        "survey",
        30.0,
        seed=1,
        images=False,
        noise_free=True,
        progress=False,
        initial_attitude_sigma_deg=0.0,  # zero error needs the exact start
    )
    ideal = dataclasses.replace(log, primary=PrimaryGyro(log.truth.t_s, log.truth.omega_b_radps))
    att = summarize(_run("primaries-only", ideal), ideal, "x.mcap")["attitude_error_deg"]
    worst = att["angle"]["max"]
    assert worst < ATT_TOL_DEG, f"attitude error {worst:.2e} deg > {ATT_TOL_DEG} deg"


def test_without_truth_attitude_and_truth_are_null_and_json_round_trips(survey_log, tmp_path):
    log = dataclasses.replace(survey_log, truth=None)
    s = summarize(_run("diacube-only", log), log, "recording.mcap")
    assert s["attitude_error_deg"] is None and s["relative_attitude_error_deg"] is None
    assert s["unobservable_direction"]["error_final_deg"] is None
    assert s["unobservable_direction"]["sigma_deg"]["final"] > 0
    for term in (s["scale_factor_ppm"], s["drift_dph"], s["focal_error_ppm"]):
        assert term["truth"] is None and term_error(term) is None
    assert s["secondary"]["drift_dph"]["truth"] is None
    path = tmp_path / "s.json"
    write_summary_json(path, s)
    assert json.loads(path.read_text()) == s
    console = Console(width=160, record=True)
    console.print(summary_table(s))
    console.print(comparison_table([s]))
    text = console.export_text()
    assert "recording.mcap" in text and "no truth" in text
    assert "observable only through the initial attitude" in text
    assert comparison_rows([s])[0][1] == "-"


def test_non_finite_numbers_become_null(survey_log, tmp_path):
    result = _run("primaries-only", survey_log)
    kf = result.keyframes
    P_s = kf.P_s.copy()
    P_s[-1, 0, 0] = np.inf
    broken = dataclasses.replace(result, keyframes=dataclasses.replace(kf, P_s=P_s))
    s = summarize(broken, survey_log, "x.mcap")
    assert s["scale_factor_ppm"]["sigma"][0] is None
    write_summary_json(tmp_path / "s.json", s)
    assert "Infinity" not in (tmp_path / "s.json").read_text()


@pytest.mark.parametrize("seed", range(3))
def test_ned_sigma_and_earth_axis_sigma_match_monte_carlo(seed):
    """Draw body perturbations from P, form ``R_true = R Exp(d)`` and measure the spread of
    ``Log(R R_true^T)`` per NED axis and along the Earth's spin axis."""
    rng = np.random.default_rng(seed)
    R = so3.exp(rng.normal(size=3) * [1.5, 0.5, 0.8])[None]
    A = rng.normal(size=(3, 3)) * 0.01
    P = A @ A.T + np.eye(3) * 1e-6
    lat = 0.7
    sigma = np.sqrt(np.diag(ned_covariance_rad2(R, P[None])[0]))
    sigma_u = earth_axis_sigma_rad(R, P[None], lat)[0]
    d = rng.multivariate_normal(np.zeros(3), P, size=20000)
    e_n = attitude_error_n(np.broadcast_to(R, (len(d), 3, 3)), R @ so3.exp(d))
    mc = e_n.std(axis=0)
    assert_allclose(sigma, mc, rtol=SIGMA_REL_TOL, err_msg=f"{sigma / DEG} vs MC {mc / DEG} deg")
    mc_u = (e_n @ earth_axis_n(lat)).std()
    assert sigma_u == pytest.approx(mc_u, rel=SIGMA_REL_TOL)


def test_reader_warnings_and_skipped_samples_reach_the_summary(survey_log):
    log = dataclasses.replace(
        survey_log,
        skipped={"/imu/primary: non-finite value": 3, "/gyro/secondary: duplicate stamp": 0},
        warnings=("/imu/primary: 1 gap, largest 0.5 s",),
    )
    s = summarize(_run("primaries-only", log), log, "x.mcap")
    assert s["warnings"][0] == "/imu/primary: 1 gap, largest 0.5 s"
    assert "/imu/primary: non-finite value: skipped 3 samples" in s["warnings"]
    assert not any("duplicate stamp" in w for w in s["warnings"])
    assert len(set(s["warnings"])) == len(s["warnings"])
