"""Acceptance tests of the factor-graph smoothers, on simulated logs (images=False)
with truth-fed camera rotations (diacube.testing)."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.stats import chi2

from diacube.errors import EstimationError
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch, run_fixed_lag, run_isam2
from diacube.noise import ProcessNoise
from diacube.sensors import MEMS_TRIAD, SensorErrors, SensorSpec, override_spec
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DPH, PPM

SCALE_TOL_PPM = 1.0
"""Noise-free batch scale-factor tolerance."""
DRIFT_TOL_DPH = 0.01
"""Noise-free batch drift tolerance."""
FOCAL_TOL_PPM = 10.0
"""Noise-free batch focal-error tolerance."""
REDUCTION = 10.0
"""Required reduction of the sigmas from their priors (survey)."""
N_SIGMA = 3.0
"""Errors within this many reported sigmas."""
NEES_SEEDS = 20
NEES_DURATION_S = 20.0
"""NEES: 20 seeds of 20-s survey logs (bias instability off so the truth drift is constant)."""

LOW_NOISE = {
    "primary": {"arw_dprh": 0.002, "bias_instability_dph": 0.0},
    "secondary": {"arw_dprh": 0.0002, "bias_instability_dph": 0.0},
}
"""Noise-free logs: tell the estimator the noise is tiny so priors do not pull."""


def _low_noise(log):
    return dataclasses.replace(log, sensors=override_spec(log.sensors, LOW_NOISE))


def _errors(res, log):
    kf, e = res.keyframes, log.truth.errors
    s_err = kf.s[-1] / PPM - e.scale_factor_ppm
    b_err = kf.b_g_radps[-1] / DPH - e.drift_dph
    return s_err, b_err, np.sqrt(np.diag(kf.P_s[-1])) / PPM, np.sqrt(np.diag(kf.P_bg[-1])) / DPH


def test_noise_free_batch_recovers_truth():
    log = simulate_log("survey", 60.0, 3, images=False, noise_free=True, progress=False)
    rot = truth_fed_rotations(log, 0, sigma_perp_deg=0.0, sigma_axial_deg=0.0)
    res = run_batch(_low_noise(log), rot, SmootherConfig())
    s_err, b_err, _, _ = _errors(res, log)
    f_err = res.keyframes.f_e[-1] / PPM - log.truth.errors.focal_error_ppm
    assert_allclose(s_err, 0, rtol=0, atol=SCALE_TOL_PPM, err_msg=f"s error ppm {s_err}")
    assert_allclose(b_err, 0, rtol=0, atol=DRIFT_TOL_DPH, err_msg=f"b_g error dph {b_err}")
    assert abs(f_err) < FOCAL_TOL_PPM, f"f_e error {f_err} ppm"


@pytest.fixture(scope="module")
def survey_10min():
    log = simulate_log("survey", 600.0, 1, images=False, progress=False)
    return log, truth_fed_rotations(log, 1)


def test_survey_errors_reduced_and_consistent(survey_10min):
    log, rot = survey_10min
    res = run_batch(log, rot, SmootherConfig())
    s_err, b_err, s_sig, b_sig = _errors(res, log)
    spec = log.sensors.primary
    assert np.all(s_sig <= spec.scale_factor_sigma_ppm / REDUCTION), f"s sigma {s_sig}"
    assert np.all(b_sig <= spec.bias_sigma_dph / REDUCTION), f"b_g sigma {b_sig}"
    assert np.all(np.abs(s_err) <= N_SIGMA * s_sig), f"s err {s_err} sigma {s_sig}"
    assert np.all(np.abs(b_err) <= N_SIGMA * b_sig), f"b_g err {b_err} sigma {b_sig}"


def test_nees_consistency_over_seeds():
    sensors = SensorSpec(primary=dataclasses.replace(MEMS_TRIAD, bias_instability_dph=0.0))
    nees = []
    for seed in range(NEES_SEEDS):
        log = simulate_log(
            "survey", NEES_DURATION_S, seed, images=False, sensors=sensors, progress=False
        )
        res = run_batch(log, truth_fed_rotations(log, seed), SmootherConfig())
        kf, e = res.keyframes, log.truth.errors
        err = np.concatenate(
            [kf.s[-1] - e.scale_factor_ppm * PPM, kf.b_g_radps[-1] - e.drift_dph * DPH]
        )
        P = np.zeros((6, 6))
        P[:3, :3], P[3:, 3:] = kf.P_s[-1], kf.P_bg[-1]
        nees.append(err @ np.linalg.solve(P, err))
    mean = np.mean(nees)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * NEES_SEEDS) / NEES_SEEDS
    assert lo <= mean <= hi, f"mean NEES {mean:.2f} outside [{lo:.2f}, {hi:.2f}]"


def test_static_scale_factors_unobservable_drifts_observed():
    log = simulate_log("static", 60.0, 2, images=False, progress=False)
    res = run_batch(log, truth_fed_rotations(log, 2), SmootherConfig())
    _, _, s_sig, b_sig = _errors(res, log)
    spec = log.sensors.primary
    assert np.all(s_sig > 0.5 * spec.scale_factor_sigma_ppm), f"s sigma {s_sig}"
    assert np.all(b_sig < 0.2 * spec.bias_sigma_dph), f"b_g sigma {b_sig}"


@pytest.fixture(scope="module")
def survey_60s():
    log = simulate_log("survey", 60.0, 4, images=False, progress=False)
    return log, truth_fed_rotations(log, 4)


@pytest.mark.parametrize("run", [run_isam2, run_fixed_lag])
def test_incremental_agree_with_batch(survey_60s, run):
    log, rot = survey_60s
    cfg = SmootherConfig(fixed_lag_s=20.0)
    ref = run_batch(log, rot, cfg).keyframes
    res = run(log, rot, cfg)
    kf = res.keyframes
    assert res.causal is not None and len(res.causal.t_s) == len(kf.t_s)
    s_sig = np.sqrt(np.diag(kf.P_s[-1]))
    b_sig = np.sqrt(np.diag(kf.P_bg[-1]))
    assert np.all(np.abs(kf.s[-1] - ref.s[-1]) < s_sig), f"{kf.s[-1]} vs {ref.s[-1]}"
    assert np.all(np.abs(kf.b_g_radps[-1] - ref.b_g_radps[-1]) < b_sig)
    assert np.all(np.isfinite(res.causal.P_s))


def test_missing_sensors():
    short = simulate_log("survey", 10.0, 5, images=False, progress=False)
    no_cam = run_batch(short, None, SmootherConfig())
    assert any("no accepted camera" in w for w in no_cam.warnings)
    assert "f_e" in no_cam.unobservable
    no_sec = run_batch(
        dataclasses.replace(short, secondary=None), truth_fed_rotations(short), SmootherConfig()
    )
    assert any("no secondary" in w for w in no_sec.warnings)
    assert "s_h" in no_sec.unobservable
    with pytest.raises(EstimationError, match="no primary"):
        run_batch(dataclasses.replace(short, primary=None), None, SmootherConfig())


def test_misalignment_estimation_noise_free():
    M = np.zeros((3, 3))
    M[0, 1], M[1, 2], M[2, 0] = 300.0, -200.0, 150.0
    errors = SensorErrors(
        scale_factor_ppm=np.array([3000.0, -2000.0, 1000.0]),
        drift_dph=np.array([10.0, -5.0, 3.0]),
        misalignment_urad=M,
        focal_error_ppm=2000.0,
    )
    log = simulate_log(
        "survey", 60.0, 0, images=False, progress=False, noise_free=True, errors=errors
    )
    rot = truth_fed_rotations(log, 0, sigma_perp_deg=0.0, sigma_axial_deg=0.0)
    smoother = SmootherConfig(estimate_misalignment=True)
    res = run_batch(_low_noise(log), rot, smoother)
    s_err = res.keyframes.s[-1] / PPM - errors.scale_factor_ppm
    assert_allclose(s_err, 0, rtol=0, atol=SCALE_TOL_PPM, err_msg=f"s error ppm {s_err}")


def test_scale_factor_random_walk_lets_the_scale_factor_drift():
    """With a scale-factor random walk the sigmas at the log's two ends grow (each end sees
    less of the other's data) and the estimate may vary along the log; constant otherwise."""
    log = simulate_log("survey", 60.0, 2, images=False, progress=False)
    rot = truth_fed_rotations(log, 0)
    const = run_batch(log, rot, SmootherConfig()).keyframes
    rw_config = SmootherConfig(noise=ProcessNoise(scale_factor_rw_ppm_per_rth=2000.0))
    walk = run_batch(log, rot, rw_config).keyframes
    sig_const = np.sqrt(np.diag(const.P_s[0]))
    sig_walk = np.sqrt(np.diag(walk.P_s[0]))
    assert np.ptp(const.s, axis=0).max() / PPM < 1.0, "constant scale factor must not vary"
    assert (sig_walk > 1.1 * sig_const).all(), f"{sig_walk / PPM} vs {sig_const / PPM} ppm"
    assert np.ptp(walk.s, axis=0).max() / PPM > 1.0
