"""Diagnostics: chi-square tests of normalised residuals, prior conflict, range check (pure),
and on real estimator runs: the collapse case and a 13 % scale error (docs/design.md §2-§3)."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from diacube.app.config import RunConfig
from diacube.app.pipeline import run_estimator
from diacube.app.summary import summarize
from diacube.diagnostics import (
    CHI2_SUM_REL_TOL,
    Chi2Sums,
    DiagnosticsConfig,
    chi2_family,
    chi2_test,
    diagnose,
)
from diacube.errors import ConfigError
from diacube.sensors import SensorErrors, SensorSpec
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import PPM

N_RESIDUALS = 20_000
FALSE_ALARM_SEEDS = 20
"""White N(0, 1) residuals must pass on every seed (alpha 1e-3: 2 % chance of one miss)."""
LOG_S = 60.0
"""Simulated survey length of the estimator tests, s."""
LARGE_SCALE_ERROR_PPM = 130_000.0
"""An uncorrected LSM9DS0-class scale error, 13 %."""
WIDE_PRIOR_PPM = 200_000.0
"""The widened prior of the 13 % test."""
P_VALUE_TOL = 1e-12
"""Absolute difference allowed between p-values of chi-square sums within CHI2_SUM_REL_TOL."""
SIGMA_BOUND = 3.0
"""Estimate within this many of its sigmas of the truth."""


@pytest.mark.parametrize("seed", range(FALSE_ALARM_SEEDS))
def test_white_residuals_pass(seed):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 100.0, N_RESIDUALS)
    overall, segments = chi2_family(t, rng.standard_normal((N_RESIDUALS, 3)), DiagnosticsConfig())
    assert overall.passed and abs(overall.rms_ratio - 1.0) < 0.02
    assert len(segments) == DiagnosticsConfig().segments
    assert sum(not s.passed for s in segments) <= 1


def test_residuals_above_or_far_below_their_noise_fail():
    rng = np.random.default_rng(0)
    cfg = DiagnosticsConfig()
    r = rng.standard_normal(N_RESIDUALS)
    assert not chi2_test(2.0 * r, 0.0, 1.0, cfg).passed
    assert not chi2_test(0.2 * r, 0.0, 1.0, cfg).passed
    assert chi2_test(1.2 * r, 0.0, 1.0, cfg).passed  # above noise_ratio_max only at 1.5x
    assert chi2_test(0.65 * r, 0.0, 1.0, cfg).passed  # conservative covariances are healthy


@pytest.mark.parametrize("block", [1, 999, 4096, N_RESIDUALS])
def test_block_sums_equal_the_whole_array_tests(block):
    """:class:`Chi2Sums` over blocks gives :func:`chi2_family`'s tests: the same degrees of
    freedom, segments and verdicts, chi-square within CHI2_SUM_REL_TOL; a gap leaves a
    segment empty and a bad stretch spans a block seam."""
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0.0, 100.0, N_RESIDUALS))
    t = t[(t < 19.0) | (t > 31.0)]
    r = rng.standard_normal(len(t))
    r[(t > 60) & (t < 70)] *= 6.0
    want = chi2_family(t, r, DiagnosticsConfig())
    sums = Chi2Sums(t[0], t[-1], DiagnosticsConfig())
    for a in range(0, len(t), block):
        sums.add(t[a : a + block], r[a : a + block])
    got = sums.tests()
    assert len(got[1]) == len(want[1]) == DiagnosticsConfig().segments - 1
    for g, w in zip((got[0], *got[1]), (want[0], *want[1]), strict=True):
        assert (g.dof, g.passed, g.t_start_s, g.t_end_s) == (
            w.dof,
            w.passed,
            w.t_start_s,
            w.t_end_s,
        )
        assert g.chi2 == pytest.approx(w.chi2, rel=CHI2_SUM_REL_TOL, abs=0.0)
        assert g.rms_ratio == pytest.approx(w.rms_ratio, rel=CHI2_SUM_REL_TOL, abs=0.0)
        assert g.p_value == pytest.approx(w.p_value, rel=CHI2_SUM_REL_TOL, abs=P_VALUE_TOL)
    assert not got[0].passed


def test_one_bad_segment_is_found():
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 100.0, N_RESIDUALS)
    r = rng.standard_normal(N_RESIDUALS)
    r[(t > 40) & (t < 50)] *= 6.0
    _, segments = chi2_family(t, r, DiagnosticsConfig())
    bad = [s for s in segments if not s.passed]
    assert len(bad) == 1 and bad[0].t_start_s == pytest.approx(40.0)


def test_config_ranges():
    with pytest.raises(ConfigError, match="scale_factor_bound"):
        DiagnosticsConfig(scale_factor_bound=2.0)
    with pytest.raises(ConfigError, match="alpha"):
        DiagnosticsConfig(alpha=0.0)


@pytest.fixture(scope="module")
def survey():
    log = simulate_log("survey", LOG_S, seed=4, images=False, progress=False)
    return log, truth_fed_rotations(log, seed=4)


@pytest.mark.parametrize("estimator", ["batch", "isam2", "ekf"])
def test_healthy_log_has_no_findings(survey, estimator):
    log, rotations = survey
    result = run_estimator(estimator, log, rotations, RunConfig())
    d = diagnose(result, log, rotations)
    assert d.passed, [f.line for f in d.findings]
    assert {f.family for f in d.families} == {"delta", "epsilon"}
    for fam in d.families:
        assert 0.8 < fam.overall.rms_ratio < 1.2, (fam.family, fam.overall.rms_ratio)


def _wrong_axis(log):
    """The secondary topic replaced by a stream that does not match its axis: the primary x."""
    n = len(log.secondary.t_s)
    wrong = dataclasses.replace(log.secondary, omega_h_radps=log.primary.omega_b_radps[:n, 0])
    return dataclasses.replace(log, secondary=wrong)


COLLAPSE_RUNS = [(e, c) for e in ("batch", "isam2", "fixed-lag", "ekf") for c in (False, True)]
COLLAPSE_RUNS.append(("diacube-only", False))


@pytest.mark.parametrize(("estimator", "camera"), COLLAPSE_RUNS)
def test_collapse_case_is_a_diagnostic_never_a_quiet_estimate(survey, estimator, camera):
    log, rotations = survey
    bad = _wrong_axis(log)
    rotations = rotations if camera else None
    result = run_estimator(estimator, bad, rotations, RunConfig())
    summary = summarize(result, bad, "bad.mcap", rotations=rotations)
    findings = summary["diagnostics"]["findings"]
    assert findings, "a secondary on the wrong axis must not pass silently"
    bound = DiagnosticsConfig().scale_factor_bound / PPM
    s = np.abs(summary["scale_factor_ppm"]["estimate"])
    if (s > bound).any():
        ranged = [f for f in findings if f["kind"] == "range"]
        assert ranged and all(f["severity"] == "error" for f in ranged)
        assert "outside the model's range (|s| <= 30 %)" in ranged[0]["line"]
        assert ranged[0]["line"].endswith("`[sensors.primary]`")
    assert any(f["sensor"] == "secondary gyro" for f in findings)


def test_partial_secondary_spec_falls_back_and_does_not_collapse(survey):
    log, _ = survey
    record = log.sensors.to_metadata()
    record["secondary"] = '{"rate_hz": 200.0}'
    spec = SensorSpec.from_metadata(record)
    result = run_estimator("batch", dataclasses.replace(log, sensors=spec), None, RunConfig())
    d = diagnose(result, log)
    assert d.passed, [f.line for f in d.findings]
    assert np.all(np.abs(result.keyframes.s[-1]) < DiagnosticsConfig().scale_factor_bound)


SCALE_ERROR_SEEDS = (8, 9, 10)


def _large_scale_error_log(seed: int):
    errors = SensorErrors(
        scale_factor_ppm=np.array([LARGE_SCALE_ERROR_PPM, -4000.0, 2500.0]),
        drift_dph=np.array([10.0, -15.0, 5.0]),
        secondary_scale_factor_ppm=3.0,
        secondary_drift_dph=0.005,
        focal_error_ppm=2000.0,
    )
    return simulate_log("survey", LOG_S, seed=seed, images=False, errors=errors, progress=False)


@pytest.mark.parametrize("seed", SCALE_ERROR_SEEDS)
def test_large_scale_error_is_a_prior_conflict_then_fits_the_wider_prior(seed):
    log = _large_scale_error_log(seed)
    result = run_estimator("batch", log, None, RunConfig())
    d = diagnose(result, log)
    conflicts = [f for f in d.findings if f.kind == "prior_conflict"]
    assert any(
        f.sensor == "primary gyro x" and f.key == "[sensors.primary] scale_factor_sigma_ppm"
        for f in conflicts
    ), [f.line for f in d.findings]
    wide = RunConfig(sensor_overrides={"primary": {"scale_factor_sigma_ppm": WIDE_PRIOR_PPM}})
    widened = dataclasses.replace(log, sensors=wide.apply_sensor_overrides(log.sensors))
    result = run_estimator("batch", widened, None, wide)
    s, sigma = result.keyframes.s[-1, 0], np.sqrt(result.keyframes.P_s[-1, 0, 0])
    err_sigmas = abs(s - LARGE_SCALE_ERROR_PPM * PPM) / sigma
    assert err_sigmas < SIGMA_BOUND, (
        f"{s / PPM:.0f} ppm +- {sigma / PPM:.0f}: {err_sigmas:.1f} sigma"
    )
    assert not [f for f in diagnose(result, widened).findings if f.sensor == "primary gyro x"]


@pytest.mark.parametrize("file_backed", [False, True])
def test_keyframe_interpolation_from_the_keyframes_around_equals_the_whole_column(
    file_backed, monkeypatch
):
    """The keyframe states interpolated from the keyframes around a block of times only:
    equal to ``np.interp`` over the whole (strided) column, for times inside, on keyframes,
    before the first and after the last, and a file-backed column left unmapped."""
    from diacube import diagnostics
    from diacube.logs import spill

    rng = np.random.default_rng(3)
    t_kf = np.cumsum(rng.uniform(0.05, 0.15, 5000))
    columns = rng.standard_normal((len(t_kf), 7))
    if file_backed:
        monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
        columns = spill.spilled(columns.shape, [columns])
    values = columns[:, 4]  # a strided view, as a covariance's diagonal or a constant
    blocks = [
        np.sort(rng.uniform(t_kf[100], t_kf[900], 333)),
        t_kf[2000:2100],
        np.array([t_kf[0] - 1.0, t_kf[0]]),
        np.array([t_kf[-1], t_kf[-1] + 2.0]),
        np.array([t_kf[0] - 2.0, t_kf[0] - 1.0]),
        np.array([t_kf[-1] + 1.0, t_kf[-1] + 2.0]),
        np.linspace(t_kf[0] - 1.0, t_kf[-1] + 1.0, 777),
    ]
    for t in blocks:
        got = diagnostics.interp_bracketed(t, t_kf, values, spill.evict)
        assert_array_equal(got, np.interp(t, t_kf, np.array(values)))
        spill.evict(columns)
        assert spill.resident_kib() == 0
    assert_array_equal(diagnostics.interp_bracketed(t_kf[:0], t_kf, values), np.zeros(0))


def test_epsilon_family_by_blocks_equals_the_whole_array_tests(monkeypatch):
    """The epsilon family from blocks of measurements (its integration, rows and sums)
    against the whole-array computation: every measurement's rotations in one call (blocks
    of 999 gyro samples in both), all rows at once, :func:`chi2_family` over them: the same
    degrees of freedom and time segments, chi-square and RMS within
    :data:`CHI2_SUM_REL_TOL`."""
    from diacube import diagnostics
    from diacube.graph.config import SmootherConfig
    from diacube.graph.run import run_batch

    log = simulate_log("survey", LOG_S, 4, images=False, progress=False)
    rotations = truth_fed_rotations(log, 4)
    result = run_batch(log, rotations, SmootherConfig())
    config = DiagnosticsConfig()
    kf, t_p = result.keyframes, result.t_gyro_s
    tau_c = 0.0 if kf.tau_c_s is None else float(kf.tau_c_s[-1])
    ok = rotations.accepted & (rotations.t_test_s > rotations.t_ref_s)
    ok &= (rotations.t_ref_s - tau_c >= t_p[0]) & (rotations.t_test_s - tau_c <= t_p[-1])
    rot = rotations.subset(ok)
    t_i, t_j = rot.t_ref_s - tau_c, rot.t_test_s - tau_c
    monkeypatch.setattr(diagnostics, "INTEGRATION_CHUNK", 999)
    Q_ref, Q_test = diagnostics._Integration(t_p, result.omega_corrected_b_radps).at((t_i, t_j))
    R_nb_i = diagnostics._interpolated(t_p, result.R_nb_gyro, t_i)
    meas = (rot.t_ref_s, rot.t_test_s, rot.theta_meas_c, rot.cov_c_rad2)
    white, norm = diagnostics._epsilon_rows(*meas, Q_ref, Q_test, R_nb_i, kf, log.sensors)
    want_overall, want_segments = chi2_family(rot.t_test_s, white, config)
    monkeypatch.setattr(diagnostics, "QUERY_CHUNK", 37)
    got = diagnostics.epsilon_family(log, result, rotations, config)
    assert len(rot) > 10 * 37
    for g, w in zip((got.overall, *got.segments), (want_overall, *want_segments), strict=True):
        assert g.dof == w.dof and (g.t_start_s, g.t_end_s) == (w.t_start_s, w.t_end_s)
        assert abs(g.chi2 - w.chi2) <= CHI2_SUM_REL_TOL * w.chi2
        assert abs(g.p_value - w.p_value) <= P_VALUE_TOL
    rms_deg = float(np.sqrt(np.mean(norm**2))) / np.deg2rad(1.0)
    assert abs(got.rms - rms_deg) <= CHI2_SUM_REL_TOL * rms_deg
