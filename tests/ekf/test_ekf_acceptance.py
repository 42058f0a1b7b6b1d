"""Acceptance of the EKF baseline and the reference estimators on simulated logs.

Simulated `survey` logs without images; the camera is the truth-fed stand-in
(:func:`diacube.testing.truth_fed_rotations`). Errors are true minus estimated.
"""

import functools

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.ekf import run as ekf_run
from diacube.ekf.config import EkfConfig
from diacube.graph.config import SmootherConfig
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_attitude_at, truth_fed_rotations
from diacube.units import DPH, PPM

DURATION_S = 600.0
SEEDS = (0, 1, 2)
SCALE_TOL_PPM = 10.0
"""Noise-free recovery of the primary scale factors."""
DRIFT_TOL_DPH = 0.05
"""Noise-free recovery of the primary drifts."""
N_SIGMA = 3.0
"""Consistency bound."""
OUTSIDE_FRACTION_MAX = 0.01
"""Largest fraction of (keyframe, axis) errors allowed beyond N_SIGMA over a whole log."""
CORRECTED_FRACTION = 0.1
"""A term is 'corrected' when its final error and sigma fall below this fraction of the prior."""
UNCORRECTED_FRACTION = 0.7
"""A term is 'not corrected' when its final sigma stays above this fraction of the prior."""
EARLY_S = 120.0
"""The batch-vs-EKF comparison window at the start of the log."""
BATCH_EARLY_RATIO_MAX = 0.5
"""Batch attitude RMS over the first EARLY_S over the EKF's, at most."""
CAMERA_SCALE_RATIO_MIN = 2.0
"""camera-primaries scale-factor sigma about the optical axis over the full EKF's, at least."""

ESTIMATORS = {
    "ekf": ekf_run.run_ekf,
    "ekf-fig5": ekf_run.run_ekf_fig5,
    "ekf-fig6": ekf_run.run_ekf_fig6,
    "primaries-only": ekf_run.run_primaries_only,
    "diacube-only": ekf_run.run_diacube_only,
    "camera-primaries": ekf_run.run_camera_primaries,
}


@functools.cache
def _log(seed: int, noise_free: bool):
    log = simulate_log(
        "survey", DURATION_S, seed, images=False, noise_free=noise_free, progress=False
    )
    sigma = {"sigma_perp_deg": 0.0, "sigma_axial_deg": 0.0} if noise_free else {}
    return log, truth_fed_rotations(log, seed, **sigma)


@functools.cache
def _result(name: str, seed: int, noise_free: bool = False):
    log, rotations = _log(seed, noise_free)
    return ESTIMATORS[name](log, rotations, EkfConfig())


def _errors(name: str, seed: int, noise_free: bool = False):
    """Per keyframe: errors and sigmas of s, b_g (body axes) and attitude (right perturbation)."""
    log, _ = _log(seed, noise_free)
    k = _result(name, seed, noise_free).keyframes
    truth = log.truth.errors
    att = so3.log(np.einsum("kji,kjl->kil", k.R_nb, truth_attitude_at(log, k.t_s)))
    return {
        "s": (truth.scale_factor_ppm * PPM - k.s, k.P_s),
        "b_g": (truth.drift_dph * DPH - k.b_g_radps, k.P_bg),
        "att": (att, k.P_att_rad2),
    }


def _sigma(P):
    return np.sqrt(np.einsum("...ii->...i", P))


def test_noise_free_data_recovers_scale_factors_and_drifts():
    """Linearisation and reset are right: the closed loop converges to the truth."""
    name = "ekf"
    errors = _errors(name, 0, noise_free=True)
    ds_ppm = errors["s"][0][-1] / PPM
    db_dph = errors["b_g"][0][-1] / DPH
    assert_allclose(ds_ppm, 0.0, rtol=0, atol=SCALE_TOL_PPM, err_msg=f"{name} s error, ppm")
    assert_allclose(db_dph, 0.0, rtol=0, atol=DRIFT_TOL_DPH, err_msg=f"{name} drift error, deg/h")


@pytest.mark.parametrize("seed", SEEDS)
def test_ekf_errors_lie_within_three_sigma_on_survey(seed):
    for term, (err, P) in _errors("ekf", seed).items():
        ratio = np.abs(err) / _sigma(P)
        assert np.all(ratio[-1] < N_SIGMA), f"seed {seed} {term}: final |err|/sigma {ratio[-1]}"
        outside = float(np.mean(ratio > N_SIGMA))
        assert outside <= OUTSIDE_FRACTION_MAX, (
            f"seed {seed} {term}: {outside:.3%} of errors beyond {N_SIGMA} sigma "
            f"(max {ratio.max():.2f}), allowed {OUTSIDE_FRACTION_MAX:.0%}"
        )


@pytest.mark.parametrize("name", ["ekf-fig5", "ekf-fig6"])
def test_fig5_fig6_errors_lie_within_three_sigma(name):
    log, _ = _log(0, False)
    k = _result(name, 0).keyframes
    for term, (err, P) in _errors(name, 0).items():
        ratio = np.abs(err) / _sigma(P)
        assert np.all(ratio[-1] < N_SIGMA), f"{name} {term}: final |err|/sigma {ratio[-1]}"
        assert float(np.mean(ratio > N_SIGMA)) <= OUTSIDE_FRACTION_MAX, f"{name} {term}"
    truth = log.truth.errors
    for value, var, true in (
        (k.s_h, k.var_s_h, truth.secondary_scale_factor_ppm * PPM),
        (k.f_e, k.var_f_e, truth.focal_error_ppm * PPM),
    ):
        assert abs(true - value[-1]) < N_SIGMA * np.sqrt(var[-1])


# --- the patent's closing table, asserted on computed figures --------------------------------


def _final(name: str, seed: int = 0):
    """Final errors and sigmas of s and b_g, with the priors, and the directions of interest."""
    log, _ = _log(seed, False)
    errors = _errors(name, seed)
    spec = log.sensors
    return {
        "ds": errors["s"][0][-1],
        "P_s": errors["s"][1][-1],
        "db": errors["b_g"][0][-1],
        "P_bg": errors["b_g"][1][-1],
        "s_prior": spec.primary.scale_factor_sigma_ppm * PPM,
        "b_prior": spec.primary.bias_sigma_dph * DPH,
        "a": spec.secondary_axis_b,
        "R_bc": spec.R_bc,
    }


def _along(v, P, u):
    """Error and sigma of the combination ``u . v``."""
    return float(u @ v), float(np.sqrt(u @ P @ u))


def _scale_about(ds, P_s, axis):
    """Scale-factor error and sigma for rotations about a unit ``axis``: ``sum axis_i^2 ds_i``."""
    return _along(ds, P_s, axis**2)


def test_table_primaries_only_leaves_scale_factor_and_drift_uncorrected():
    f = _final("primaries-only")
    log, _ = _log(0, False)
    truth = log.truth.errors
    assert_allclose(f["ds"], truth.scale_factor_ppm * PPM, rtol=0, atol=1e-12)
    assert_allclose(f["db"], truth.drift_dph * DPH, rtol=0, atol=1e-15)
    assert_allclose(_sigma(f["P_s"]), f["s_prior"], rtol=1e-9, atol=0)
    assert np.all(_sigma(f["P_bg"]) >= f["b_prior"])


def test_table_diacube_only_corrects_scale_factor_but_one_drift_axis_only():
    f = _final("diacube-only")
    sig_s = _sigma(f["P_s"])
    assert np.all(np.abs(f["ds"]) < CORRECTED_FRACTION * f["s_prior"]), f["ds"] / PPM
    assert np.all(sig_s < CORRECTED_FRACTION * f["s_prior"]), sig_s / PPM
    err_a, sig_a = _along(f["db"], f["P_bg"], f["a"])
    assert (
        abs(err_a) < CORRECTED_FRACTION * f["b_prior"] and sig_a < CORRECTED_FRACTION * f["b_prior"]
    )
    for u in (f["R_bc"][:, 0], f["R_bc"][:, 1]):  # perpendicular to the secondary axis
        _, sig_u = _along(f["db"], f["P_bg"], u)
        assert sig_u > UNCORRECTED_FRACTION * f["b_prior"], f"drift sigma {sig_u / DPH} deg/h"
    assert "b_g_perp_secondary_axis" in _result("diacube-only", 0).unobservable


def test_table_camera_primaries_corrects_drift_but_scale_factor_less_than_full():
    """Camera + primaries: drifts on all axes; the scale factor about the optical axis stays
    several times worse than with the secondary gyro (the camera's relative rotations are
    limited to a quarter of the field of view and the optical axis is its noisiest)."""
    f = _final("camera-primaries")
    full = _final("ekf")
    sig_b = _sigma(f["P_bg"])
    assert np.all(np.abs(f["db"]) < CORRECTED_FRACTION * f["b_prior"]), f["db"] / DPH
    assert np.all(sig_b < CORRECTED_FRACTION * f["b_prior"]), sig_b / DPH
    _, sig_axis = _scale_about(f["ds"], f["P_s"], f["a"])
    _, sig_axis_full = _scale_about(full["ds"], full["P_s"], full["a"])
    assert sig_axis > CAMERA_SCALE_RATIO_MIN * sig_axis_full, (sig_axis / PPM, sig_axis_full / PPM)


@pytest.mark.parametrize("name", ["ekf", "ekf-fig5", "ekf-fig6"])
def test_table_full_estimators_correct_scale_factor_and_drift(name):
    f = _final(name)
    assert np.all(np.abs(f["ds"]) < CORRECTED_FRACTION * f["s_prior"]), f["ds"] / PPM
    assert np.all(_sigma(f["P_s"]) < CORRECTED_FRACTION * f["s_prior"])
    assert np.all(np.abs(f["db"]) < CORRECTED_FRACTION * f["b_prior"]), f["db"] / DPH
    assert np.all(_sigma(f["P_bg"]) < CORRECTED_FRACTION * f["b_prior"])
    # the fig. 4 EKF only considers s_h, b_h and f_e: they stay at their priors
    kept = ("s_h", "b_h", "f_e") if name == "ekf" else ()
    assert _result(name, 0).unobservable == kept


# --- batch smoother vs EKF ---------------------------------------------------------


@functools.cache
def _batch(seed: int):
    from diacube.graph.run import run_batch

    log, rotations = _log(seed, False)
    return run_batch(log, rotations, SmootherConfig())


def _attitude_error_from_start(log, k):
    """Attitude error with the estimate's initial offset removed (aligned at the first keyframe).

    The absolute attitude is observable only through the initial prior (plus a little
    gyrocompassing through the camera), so a smoother may shift the whole trajectory by a
    constant rotation within that prior; the filter cannot move its past. What the smoother
    carries back is the attitude change since the start.
    """
    R_true = truth_attitude_at(log, k.t_s)
    align = R_true[0] @ k.R_nb[0].T
    return so3.log(np.einsum("kji,kjl->kil", align @ k.R_nb, R_true))


def test_batch_attitude_error_over_the_first_two_minutes_is_at_most_half_the_ekfs():
    log, _ = _log(0, False)
    rms = {}
    for name, result in (("ekf", _result("ekf", 0)), ("batch", _batch(0))):
        k = result.keyframes
        early = k.t_s <= k.t_s[0] + EARLY_S
        rms[name] = float(np.sqrt(np.mean(_attitude_error_from_start(log, k)[early] ** 2)))
    assert rms["batch"] <= BATCH_EARLY_RATIO_MAX * rms["ekf"], (
        f"attitude RMS over the first {EARLY_S:.0f} s (rad): batch {rms['batch']:.3g}, "
        f"EKF {rms['ekf']:.3g}, allowed ratio {BATCH_EARLY_RATIO_MAX}"
    )


def test_batch_and_ekf_agree_within_their_sigmas_at_the_end():
    ekf = _result("ekf", 0).keyframes
    batch = _batch(0).keyframes
    assert abs(ekf.t_s[-1] - batch.t_s[-1]) < 1e-9
    for name, a, Pa, b, Pb in (
        ("s", ekf.s[-1], ekf.P_s[-1], batch.s[-1], batch.P_s[-1]),
        ("b_g", ekf.b_g_radps[-1], ekf.P_bg[-1], batch.b_g_radps[-1], batch.P_bg[-1]),
        (
            "att",
            np.zeros(3),
            ekf.P_att_rad2[-1],
            so3.log(ekf.R_nb[-1].T @ batch.R_nb[-1]),
            batch.P_att_rad2[-1],
        ),
    ):
        sigma = np.sqrt(np.diag(Pa) + np.diag(Pb))
        assert np.all(np.abs(a - b) < N_SIGMA * sigma), f"{name}: {np.abs(a - b) / sigma} sigmas"
