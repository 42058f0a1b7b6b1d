"""Contract of the filter-family estimators: result shapes, missing sensors, real-log timing."""

import dataclasses
import functools

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from diacube import so3
from diacube.app.config import RunConfig
from diacube.app.registry import ESTIMATORS, get_estimator
from diacube.ekf import run as ekf_run
from diacube.ekf.config import EkfConfig
from diacube.errors import ConfigError, EstimationError
from diacube.sensors import override_spec
from diacube.sim.simulate import simulate_log
from diacube.streams import Log, PrimaryGyro, SecondaryGyro
from diacube.testing import truth_attitude_at, truth_fed_rotations
from diacube.units import DEG, DPH, PPM

DURATION_S = 60.0
SCALE_TOL_PPM = 300.0
"""Scale-factor accuracy after 1 min of survey (prior 5000 ppm)."""
DRIFT_TOL_DPH = 5.0
"""Drift accuracy after 1 min of survey (prior 20 deg/h)."""
ATT_TOL_DEG = 0.6
"""Attitude accuracy over 1 min of survey."""
SPLIT_ATT_TOL_DEG = 0.02
"""Attitude agreement between on-sample and between-sample camera times."""
FILTERS = [name for name, entry in ESTIMATORS.items() if entry.target.startswith("diacube.ekf.")]


@functools.cache
def _case(seed: int = 3, **latency_ms):
    # exact start: ATT_TOL_DEG bounds the error the filters add in a minute, and rotation
    # about the Earth's spin axis is observable only through the initial attitude
    log = simulate_log(
        "survey",
        DURATION_S,
        seed,
        images=False,
        progress=False,
        initial_attitude_sigma_deg=0.0,
        **latency_ms,
    )
    return log, truth_fed_rotations(log, seed)


def _errors(log, result):
    k = result.keyframes
    truth = log.truth.errors
    att = so3.log(np.einsum("kji,kjl->kil", k.R_nb, truth_attitude_at(log, k.t_s)))
    return (
        (truth.scale_factor_ppm * PPM - k.s[-1]) / PPM,
        (truth.drift_dph * DPH - k.b_g_radps[-1]) / DPH,
        np.abs(att).max() / DEG,
    )


@pytest.mark.parametrize("name", FILTERS)
def test_every_filter_estimator_returns_the_result_contract(name):
    log, rotations = _case()
    result = get_estimator(name)(log, rotations, RunConfig())
    n = len(log.primary.t_s)
    assert result.estimator == name
    assert result.causal is result.keyframes
    assert result.R_nb_gyro.shape == (n, 3, 3) and result.omega_fused_b_radps.shape == (n, 3)
    k = result.keyframes
    assert_allclose(np.diff(k.t_s)[:-1], 0.1, rtol=0, atol=1e-9)  # the last ends the log
    assert k.t_s[0] == log.primary.t_s[0] and k.t_s[-1] == log.primary.t_s[-1]
    # full-rate attitude equals the keyframe attitude at the loop instants
    idx = np.searchsorted(log.primary.t_s, k.t_s)
    assert_allclose(result.R_nb_gyro[idx], k.R_nb, rtol=0, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(k.P_att_rad2[-1]) > 0)
    assert result.runtime_s > 0
    if name != "primaries-only":
        ds_ppm, db_dph, att_deg = _errors(log, result)
        scale_tol = SCALE_TOL_PPM if name != "camera-primaries" else 3 * SCALE_TOL_PPM
        assert np.all(np.abs(ds_ppm) < scale_tol), f"{name}: s error {ds_ppm} ppm"
        if name != "diacube-only":
            assert np.all(np.abs(db_dph) < DRIFT_TOL_DPH), f"{name}: drift error {db_dph} deg/h"
            assert att_deg < ATT_TOL_DEG, f"{name}: attitude error {att_deg} deg"


def test_corrected_and_fused_rates_follow_the_final_estimates():
    log, rotations = _case()
    result = ekf_run.run_ekf_fig5(log, rotations, EkfConfig())
    k = result.keyframes
    expected = (1 + k.s[-1]) * log.primary.omega_b_radps[-1] - k.b_g_radps[-1]
    assert_allclose(result.omega_corrected_b_radps[-1], expected, rtol=0, atol=1e-15)
    truth = log.truth.omega_b_radps
    err_c = np.sqrt(np.mean((result.omega_corrected_b_radps[-2000:] - truth[-2000:]) ** 2))
    err_f = np.sqrt(np.mean((result.omega_fused_b_radps[-2000:] - truth[-2000:]) ** 2))
    assert err_f < err_c, f"fused rate rms {err_f} not below corrected {err_c}"


def test_same_input_gives_identical_results():
    log, rotations = _case()
    a = ekf_run.run_ekf(log, rotations, EkfConfig())
    b = ekf_run.run_ekf(log, rotations, EkfConfig())
    assert_array_equal(a.R_nb_gyro, b.R_nb_gyro)
    assert_array_equal(a.keyframes.P_s, b.keyframes.P_s)


def test_camera_times_between_gyro_samples_are_split_exactly():
    """Frames 2.5 ms off the 200 Hz gyro grid (real logs) give the same accuracy (stamps
    are exposure times here: no camera latency)."""
    log, _ = _case(camera_time_offset_ms=0.0)
    t_frames = np.arange(0.0025, DURATION_S - 0.1, 0.1)
    on = ekf_run.run_ekf(
        log, truth_fed_rotations(log, 5, t_frames_s=t_frames - 0.0025), EkfConfig()
    )
    off = ekf_run.run_ekf(log, truth_fed_rotations(log, 5, t_frames_s=t_frames), EkfConfig())
    assert off.camera.accepted == len(t_frames) - 1
    att_on = _errors(log, on)[2]
    att_off = _errors(log, off)[2]
    assert abs(att_on - att_off) < SPLIT_ATT_TOL_DEG, (att_on, att_off)
    assert len(off.R_nb_gyro) == len(log.primary.t_s)
    # the loop may also close at the camera frames (between gyro samples)
    at_frames = ekf_run.run_ekf(
        log,
        truth_fed_rotations(log, 5, t_frames_s=t_frames),
        EkfConfig(loop_at_camera_frames=True),
    )
    assert np.all(np.isin(np.round(t_frames[1:], 9), np.round(at_frames.keyframes.t_s, 9)))
    assert abs(_errors(log, at_frames)[2] - att_off) < SPLIT_ATT_TOL_DEG


def test_log_without_secondary_runs_with_a_warning_and_lists_what_it_cannot_observe():
    log, rotations = _case()
    no_secondary = dataclasses.replace(log, secondary=None)
    result = ekf_run.run_ekf(no_secondary, rotations, EkfConfig())
    assert any("no secondary gyro" in w for w in result.warnings)
    assert {"s_h", "b_h"} <= set(result.unobservable)
    fig6 = ekf_run.run_ekf_fig6(no_secondary, rotations, EkfConfig())
    assert any("recomposition needs the secondary" in w for w in fig6.warnings)


def test_log_without_camera_or_with_rejected_measurements_counts_them():
    log, rotations = _case()
    result = ekf_run.run_ekf(log, None, EkfConfig())
    assert any("no accepted camera" in w for w in result.warnings)
    assert "f_e" in result.unobservable
    rejected = np.arange(len(rotations)) % 4 == 0
    gated = dataclasses.replace(
        rotations,
        accepted=~rejected,
        reason=tuple("low confidence" if r else "" for r in rejected),
    )
    result = ekf_run.run_ekf(log, gated, EkfConfig())
    assert result.camera.measurements == len(rotations)
    assert result.camera.rejected_by_reason["low confidence"] == rejected.sum()
    # measurements whose reference image was rejected cannot be used either
    assert result.camera.accepted + result.camera.rejected == len(rotations)
    assert result.camera.accepted <= (~rejected).sum()


def test_secondary_with_its_own_stamps_and_a_gap():
    """A secondary at 100 Hz with a 2 s gap: delta resampled exactly, gap skipped with a warning."""
    log, rotations = _case()
    t_h, w_h = log.secondary.t_s[::2], log.secondary.omega_h_radps.reshape(-1, 2).mean(axis=1)
    keep = (t_h < 50.0) | (t_h > 52.0)
    log100 = dataclasses.replace(
        log, secondary=SecondaryGyro(t_s=t_h[keep], omega_h_radps=w_h[keep])
    )
    result = ekf_run.run_diacube_only(log100, rotations, EkfConfig())
    assert any("secondary gyro missing" in w for w in result.warnings)
    ds_ppm, _, _ = _errors(log100, result)
    assert np.all(np.abs(ds_ppm) < SCALE_TOL_PPM), ds_ppm


def test_no_primaries_is_an_estimation_error():
    log, rotations = _case()
    with pytest.raises(EstimationError, match="no primary gyro"):
        ekf_run.run_ekf(dataclasses.replace(log, primary=None), rotations, EkfConfig())
    bad = Log(sensors=log.sensors, primary=PrimaryGyro(np.array([0.0, 0.0]), np.zeros((2, 3))))
    with pytest.raises(EstimationError, match="not strictly increasing"):
        ekf_run.run_ekf(bad, None, EkfConfig())
    with pytest.raises(ConfigError, match="loop_rate_hz"):
        ekf_run.run_ekf(log, None, EkfConfig(loop_rate_hz=0.0))


def test_initial_attitude_missing_warns_and_sensor_overrides_apply():
    log, _ = _case()
    no_q = dataclasses.replace(
        log, sensors=dataclasses.replace(log.sensors, initial_q_nb_wxyz=None)
    )
    result = ekf_run.run_primaries_only(no_q, None, EkfConfig())
    assert any("no initial attitude" in w for w in result.warnings)
    assert_allclose(result.R_nb_gyro[0], np.eye(3), rtol=0, atol=0)
    sigma0 = np.sqrt(np.diag(result.keyframes.P_att_rad2[0])) / DEG
    assert_allclose(sigma0, EkfConfig().unknown_attitude_sigma_deg, rtol=1e-12, atol=0)
    wide = dataclasses.replace(
        log, sensors=override_spec(log.sensors, {"primary": {"scale_factor_sigma_ppm": 1000.0}})
    )
    k = ekf_run.run_primaries_only(wide, None, EkfConfig()).keyframes
    assert_allclose(np.sqrt(np.diag(k.P_s[-1])) / PPM, 1000.0, rtol=1e-9, atol=0)


def test_ekf_section_of_a_run_config_sets_the_filter_options(tmp_path):
    from diacube.app.config import load_config

    path = tmp_path / "run.toml"
    path.write_text("[ekf]\nloop_rate_hz = 5.0\nloop_at_camera_frames = true\nmax_clones = 2\n")
    config = load_config(path)
    assert config.ekf == EkfConfig(loop_rate_hz=5.0, loop_at_camera_frames=True, max_clones=2)
    log, rotations = _case()
    k = ekf_run.run_ekf(log, rotations, config.ekf).keyframes
    assert len(k.t_s) >= DURATION_S * 5.0
    path.write_text("[ekf]\nloop_rate = 5.0\n")
    with pytest.raises(ConfigError, match="unknown key 'loop_rate'"):
        load_config(path)


def test_reference_share_correlates_measurements_through_the_clone():
    """A shared reference error weakens what one reference's measurements tell together."""
    log, rotations = _case()
    base = ekf_run.run_camera_primaries(log, rotations, EkfConfig()).keyframes
    shared = ekf_run.run_camera_primaries(
        log, rotations, EkfConfig(camera_reference_share=0.5)
    ).keyframes
    assert np.all(np.diag(shared.P_bg[-1]) > np.diag(base.P_bg[-1]))
    with pytest.raises(ConfigError, match="camera_reference_share"):
        ekf_run.run_ekf(log, rotations, EkfConfig(camera_reference_share=1.0))
