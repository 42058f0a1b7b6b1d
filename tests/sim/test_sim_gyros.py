"""Gyro models: Earth rate in a static log, error-model inversion, seeds, options."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube.errors import ConfigError
from diacube.frames import earth_rate_n
from diacube.sensors import GyroSpec, SensorErrors, SensorSpec
from diacube.sim.gyro_model import (
    bank_corr_times_s,
    bias_instability_sigma_radps,
    correction_matrix,
    draw_errors,
    noise_free_spec,
    quantize,
)
from diacube.sim.simulate import frame_indices, simulate_log
from diacube.units import DEG, DPH, DPRH, PPM

N_SIGMA = 4.0
"""Mean checks hold to this many standard deviations of the mean."""
EXACT_TOL_RADPS = 1e-12
"""Noise-free inversion of the error model: only float rounding remains."""
NOISE_STD_RTOL = 0.03
"""Sample std of the ARW residual vs ARW / sqrt(dt) (120,000 samples: 0.2 % sigma)."""

ZERO_ERRORS = SensorErrors(scale_factor_ppm=np.zeros(3), drift_dph=np.zeros(3))
NO_BIAS_NOISE = SensorSpec(primary=GyroSpec(bias_instability_dph=0.0))


def test_static_primaries_mean_is_earth_rate_within_arw():
    """Zero errors and no bias instability: mean = R_nb^T omega_ie_n, sigma = ARW / sqrt(T)."""
    duration = 600.0
    log = simulate_log(
        "static", duration, 2, images=False, sensors=NO_BIAS_NOISE, errors=ZERO_ERRORS
    )
    expected = log.truth.R_nb[0].T @ earth_rate_n(log.sensors.latitude_deg * DEG)
    sigma = log.sensors.primary.arw_dprh * DPRH / np.sqrt(duration)
    mean = log.primary.omega_b_radps.mean(axis=0)
    assert_allclose(
        mean / DPH,
        expected / DPH,
        rtol=0,
        atol=N_SIGMA * sigma / DPH,
        err_msg=f"static mean vs Earth rate, tol {N_SIGMA} x {sigma / DPH:.3f} deg/h",
    )
    assert np.linalg.norm(expected) / DPH > 10.0 * sigma / DPH  # the check has teeth


def test_static_primaries_mean_includes_drift_with_errors_on():
    duration = 600.0
    log = simulate_log("static", duration, 4, images=False, sensors=NO_BIAS_NOISE)
    errors = log.truth.errors
    earth_b = log.truth.R_nb[0].T @ earth_rate_n(log.sensors.latitude_deg * DEG)
    expected = np.linalg.solve(correction_matrix(errors), earth_b + errors.drift_dph * DPH)
    sigma = log.sensors.primary.arw_dprh * DPRH / np.sqrt(duration)
    mean = log.primary.omega_b_radps.mean(axis=0)
    assert_allclose(mean / DPH, expected / DPH, rtol=0, atol=N_SIGMA * sigma / DPH)
    assert np.abs(errors.drift_dph).max() > N_SIGMA * sigma / DPH


def test_true_errors_give_back_true_rates_noise_free_exactly():
    spec = SensorSpec(
        primary=GyroSpec(misalignment_sigma_urad=500.0), secondary_axis_b=np.array([0.6, 0, 0.8])
    )
    log = simulate_log("survey", 120.0, 5, images=False, sensors=spec, noise_free=True)
    errors = log.truth.errors
    assert np.abs(errors.misalignment_urad).max() > 0.0
    corrected = log.primary.omega_b_radps @ correction_matrix(errors).T - errors.drift_dph * DPH
    assert_allclose(corrected, log.truth.omega_b_radps, rtol=0, atol=EXACT_TOL_RADPS)
    a_b = log.sensors.secondary_axis_b
    corrected_h = (
        1.0 + errors.secondary_scale_factor_ppm * PPM
    ) * log.secondary.omega_h_radps - errors.secondary_drift_dph * DPH
    assert_allclose(corrected_h, log.truth.omega_b_radps @ a_b, rtol=0, atol=EXACT_TOL_RADPS)
    # noise-free keeps the densities in the log's spec (estimators need them)
    assert log.sensors.primary.arw_dprh == spec.primary.arw_dprh


GIVEN_ERRORS = SensorErrors(
    scale_factor_ppm=np.array([4000.0, -3000.0, 5000.0]),
    drift_dph=np.array([15.0, -10.0, 20.0]),
    secondary_scale_factor_ppm=8.0,
    secondary_drift_dph=0.01,
)


def test_true_errors_give_back_true_rates_within_noise():
    log = simulate_log("survey", 600.0, 6, images=False, errors=GIVEN_ERRORS)
    errors, truth, sensors = log.truth.errors, log.truth, log.sensors
    dt = 1.0 / sensors.primary.rate_hz
    residual = (
        log.primary.omega_b_radps @ correction_matrix(errors).T
        - errors.drift_dph * DPH
        - truth.omega_b_radps
    )
    sigma = sensors.primary.arw_dprh * DPRH / np.sqrt(dt)
    assert_allclose(residual.std(axis=0), sigma, rtol=NOISE_STD_RTOL, atol=0)
    members = np.count_nonzero(bank_corr_times_s(sensors.primary.bias_corr_time_s) >= dt)
    bias_sigma = np.sqrt(members) * bias_instability_sigma_radps(sensors.primary)
    mean_sigma = np.hypot(sigma / np.sqrt(len(residual)), bias_sigma)
    assert_allclose(residual.mean(axis=0), 0.0, rtol=0, atol=N_SIGMA * mean_sigma)

    res_h = (
        (1.0 + errors.secondary_scale_factor_ppm * PPM) * log.secondary.omega_h_radps
        - errors.secondary_drift_dph * DPH
        - truth.omega_b_radps @ sensors.secondary_axis_b
    )
    sigma_h = sensors.secondary.arw_dprh * DPRH / np.sqrt(dt)
    assert_allclose(res_h.std(), sigma_h, rtol=NOISE_STD_RTOL, atol=0)
    # the raw rates carry the given scale factors: regression slope of raw error on rate
    raw_err = log.primary.omega_b_radps - truth.omega_b_radps
    w = truth.omega_b_radps - truth.omega_b_radps.mean(axis=0)
    slope = (w * raw_err).sum(axis=0) / (w * w).sum(axis=0)
    slope_se = sigma / np.sqrt((w * w).sum(axis=0))
    s = GIVEN_ERRORS.scale_factor_ppm * PPM
    assert_allclose(slope / PPM, -s / (1.0 + s) / PPM, rtol=0, atol=N_SIGMA * slope_se.max() / PPM)


def test_same_seed_identical_log_different_seed_different_errors():
    a = simulate_log("vehicle", 30.0, 11, images=False)
    b = simulate_log("vehicle", 30.0, 11, images=False)
    c = simulate_log("vehicle", 30.0, 12, images=False)
    assert np.array_equal(a.primary.omega_b_radps, b.primary.omega_b_radps)
    assert np.array_equal(a.secondary.omega_h_radps, b.secondary.omega_h_radps)
    assert np.array_equal(a.truth.R_nb, b.truth.R_nb)
    assert np.array_equal(a.truth.errors.scale_factor_ppm, b.truth.errors.scale_factor_ppm)
    assert not np.any(a.truth.errors.scale_factor_ppm == c.truth.errors.scale_factor_ppm)
    assert not np.any(a.truth.errors.drift_dph == c.truth.errors.drift_dph)
    assert a.truth.errors.focal_error_ppm == b.truth.errors.focal_error_ppm
    assert a.truth.errors.focal_error_ppm != c.truth.errors.focal_error_ppm
    assert not np.array_equal(a.primary.omega_b_radps, c.primary.omega_b_radps)
    assert np.array_equal(a.sensors.initial_q_nb_wxyz, b.sensors.initial_q_nb_wxyz)
    assert np.array_equal(a.truth.R_nb[0], c.truth.R_nb[0])  # the truth does not depend on it
    assert not np.array_equal(a.sensors.initial_q_nb_wxyz, c.sensors.initial_q_nb_wxyz)


def test_noise_free_spec_zeroes_densities_only():
    spec = noise_free_spec(SensorSpec())
    for g in (spec.primary, spec.secondary):
        assert g.arw_dprh == g.bias_instability_dph == g.rate_rw_dph_per_rth == 0.0
    assert spec.camera.pixel_noise_px == 0.0
    assert spec.primary.scale_factor_sigma_ppm == SensorSpec().primary.scale_factor_sigma_ppm


def test_quantization_keeps_the_angle_within_one_lsb():
    rng = np.random.default_rng(0)
    omega = rng.normal(0.0, 0.1, (5000, 3))
    q = 1e-5
    out = quantize(omega, q, 200.0)
    lsb_counts = out * (1.0 / 200.0) / q
    assert_allclose(lsb_counts, np.round(lsb_counts), rtol=0, atol=1e-6)
    angle_err = np.cumsum(out - omega, axis=0) / 200.0
    assert np.abs(angle_err).max() <= 0.5 * q + 1e-12


def test_rates_and_camera_frames_on_gyro_stamps():
    spec = SensorSpec(secondary=dataclasses.replace(SensorSpec().secondary, rate_hz=100.0))
    log = simulate_log("survey", 10.0, images=False, sensors=spec)
    assert len(log.primary.t_s) == 2000 and len(log.secondary.t_s) == 1000
    assert_allclose(log.secondary.t_s, log.primary.t_s[::2], rtol=0, atol=0)
    idx = frame_indices(2000, 200.0, 10.0)
    assert np.array_equal(idx, np.arange(0, 2000, 20))
    bad = SensorSpec(secondary=dataclasses.replace(SensorSpec().secondary, rate_hz=150.0))
    with pytest.raises(ConfigError, match="must divide"):
        simulate_log("survey", 10.0, images=False, sensors=bad)
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        simulate_log("nope", 10.0, images=False)


DRAWS = 4000
"""Error draws for the prior check: sample sigma within 3.3 % (3 x 1/sqrt(2 N)) of the prior."""
DRAW_SIGMA_RTOL = 3.0 / np.sqrt(2.0 * DRAWS)


def test_every_constant_error_is_drawn_from_the_prior_the_estimators_are_told():
    """s, b_g, M, s_h, b_h, f_e, tau_c and tau_h: mean 0 and sigma the data sheet's, per
    seed (a fixed f_e biased every estimator that does not estimate it the same way on
    every seed; the latencies were never drawn)."""
    spec = SensorSpec(primary=GyroSpec(misalignment_sigma_urad=300.0))
    rng = np.random.default_rng(4)
    draws = [draw_errors(spec, rng) for _ in range(DRAWS)]
    off = ~np.eye(3, dtype=bool)
    p, h, cam = spec.primary, spec.secondary, spec.camera
    terms = {
        "s": (np.array([d.scale_factor_ppm for d in draws]), p.scale_factor_sigma_ppm),
        "b_g": (np.array([d.drift_dph for d in draws]), p.bias_sigma_dph),
        "M": (np.array([d.misalignment_urad[off] for d in draws]), p.misalignment_sigma_urad),
        "s_h": (np.array([d.secondary_scale_factor_ppm for d in draws]), h.scale_factor_sigma_ppm),
        "b_h": (np.array([d.secondary_drift_dph for d in draws]), h.bias_sigma_dph),
        "f_e": (np.array([d.focal_error_ppm for d in draws]), cam.focal_error_sigma_ppm),
        "tau_c": (np.array([d.camera_time_offset_ms for d in draws]), cam.time_offset_sigma_ms),
        "tau_h": (np.array([d.secondary_time_offset_ms for d in draws]), h.time_offset_sigma_ms),
    }
    for name, (x, sigma) in terms.items():
        x = x.reshape(DRAWS, -1)
        assert_allclose(x.std(axis=0), sigma, rtol=DRAW_SIGMA_RTOL, atol=0, err_msg=name)
        mean_tol = N_SIGMA * sigma / np.sqrt(DRAWS)
        assert_allclose(x.mean(axis=0), 0.0, rtol=0, atol=mean_tol, err_msg=name)


def test_fixed_focal_error_leaves_the_other_draws_of_the_seed():
    drawn = simulate_log("vehicle", 5.0, 21, images=False, progress=False)
    fixed = simulate_log("vehicle", 5.0, 21, images=False, progress=False, focal_error_ppm=5000.0)
    assert fixed.truth.errors.focal_error_ppm == 5000.0 != drawn.truth.errors.focal_error_ppm
    assert np.array_equal(drawn.truth.errors.scale_factor_ppm, fixed.truth.errors.scale_factor_ppm)
    assert np.array_equal(drawn.primary.omega_b_radps, fixed.primary.omega_b_radps)


def test_simulated_latencies_camera_drawn_secondary_zero_unless_asked():
    """``simulate_log`` draws tau_c per seed (the estimators estimate it by default) and holds
    tau_h at 0 (their default has no tau_h state) unless ``secondary_time_offset_ms=None``;
    the other draws of the seed do not change."""
    logs = [simulate_log("survey", 2.0, seed, images=False, progress=False) for seed in range(8)]
    tau_c = np.array([log.truth.errors.camera_time_offset_ms for log in logs])
    assert len(np.unique(tau_c)) == len(logs) and np.all(np.abs(tau_c) > 0.0)
    assert all(log.truth.errors.secondary_time_offset_ms == 0.0 for log in logs)
    drawn = simulate_log(
        "survey", 2.0, 0, images=False, progress=False, secondary_time_offset_ms=None
    )
    fixed = simulate_log("survey", 2.0, 0, images=False, progress=False, camera_time_offset_ms=7.0)
    assert drawn.truth.errors.secondary_time_offset_ms != 0.0
    assert drawn.truth.errors.camera_time_offset_ms == logs[0].truth.errors.camera_time_offset_ms
    assert fixed.truth.errors.camera_time_offset_ms == 7.0
    assert fixed.truth.errors.focal_error_ppm == logs[0].truth.errors.focal_error_ppm
    assert np.array_equal(fixed.primary.omega_b_radps, logs[0].primary.omega_b_radps)


WANDER_BLOCK_S = 10.0
"""Block length of the low-frequency check of the truth drift."""
LOW_ARW = SensorSpec(primary=GyroSpec(arw_dprh=0.002))
"""Bias instability of the default data sheet, ARW 100 times lower so the wander shows."""


def test_truth_drift_is_the_constant_plus_the_bias_wander():
    """``Truth.b_g_radps`` is the drift the primaries carry at each sample: what is left
    after correcting with it is the white ARW alone (10-s block means at ARW / sqrt(10 s)),
    while the constant drift alone leaves the bias-instability wander in the block means."""
    log = simulate_log(
        "survey", 600.0, 6, images=False, errors=GIVEN_ERRORS, sensors=LOW_ARW, progress=False
    )
    truth, sensors = log.truth, log.sensors
    assert truth.b_g_radps is not None and truth.b_g_radps.shape == (len(truth.t_s), 3)
    corrected = log.primary.omega_b_radps @ correction_matrix(GIVEN_ERRORS).T
    n = round(WANDER_BLOCK_S * sensors.primary.rate_hz)
    m = len(truth.t_s) // n * n

    def block_sd(residual):
        return residual[:m].reshape(-1, n, 3).mean(axis=1).std(axis=0)

    arw_block = sensors.primary.arw_dprh * DPRH / np.sqrt(WANDER_BLOCK_S)
    with_wander = block_sd(corrected - truth.b_g_radps - truth.omega_b_radps)
    with_constant = block_sd(corrected - GIVEN_ERRORS.drift_dph * DPH - truth.omega_b_radps)
    assert_allclose(with_wander, arw_block, rtol=0.2, atol=0)
    assert np.all(with_constant > 3.0 * arw_block), with_constant / arw_block
