"""Cramér-Rao bound of the smoothing problem (diacube.graph.crlb) against the batch smoother."""

import numpy as np
from numpy.testing import assert_allclose

from diacube.graph.config import SmootherConfig
from diacube.graph.crlb import attitude_sigmas_deg, cramer_rao
from diacube.graph.run import run_batch
from diacube.sensors import SensorErrors
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DEG

BOUND_REL_TOL = 0.01
"""On a linear-Gaussian problem the bound equals the batch covariance: 1 %."""
TINY_ERRORS = SensorErrors(
    scale_factor_ppm=np.array([3.0, -2.0, 1.0]),
    drift_dph=np.array([0.01, -0.02, 0.01]),
    secondary_scale_factor_ppm=0.1,
    secondary_drift_dph=0.001,
    focal_error_ppm=2.0,
)
"""Errors so small that the batch estimate sits at the truth: the problem is linear there."""
REL_BOUND_MAX_FRACTION = 0.2
"""The attitude relative to the first keyframe carries none of the initial-attitude prior: on
60 s of survey with the camera its bound is below 0.2 of the prior sigma."""


def _assert_cov_close(got: np.ndarray, want: np.ndarray, name: str) -> None:
    """Entries compared relative to ``sqrt(P_ii P_jj)`` (correlations to 1 %)."""
    scale = np.sqrt(np.outer(np.diag(want), np.diag(want)))
    assert_allclose(got / scale, want / scale, rtol=0, atol=BOUND_REL_TOL, err_msg=name)


def test_bound_equals_the_batch_covariance_on_a_linear_gaussian_toy():
    log = simulate_log(
        "vehicle", 20.0, 4, images=False, progress=False, errors=TINY_ERRORS, noise_free=True
    )
    rotations = truth_fed_rotations(log, 4)
    config = SmootherConfig(robust_loss="none", keyframe_interval_s=0.5)
    bound = cramer_rao(log, rotations, config)
    k = run_batch(log, rotations, config).keyframes
    end = bound.end
    assert end.t_s == k.t_s[-1]
    for got, want, name in (
        (end.P_att_rad2, k.P_att_rad2[-1], "attitude"),
        (end.P_s, k.P_s[-1], "s"),
        (end.P_bg, k.P_bg[-1], "b_g"),
    ):
        _assert_cov_close(got, want, name)
    for got, want, name in (
        (end.var_f_e, k.var_f_e[-1], "f_e"),
        (end.var_s_h, k.var_s_h[-1], "s_h"),
        (end.var_b_h, k.var_b_h[-1], "b_h"),
    ):
        assert_allclose(got, want, rtol=BOUND_REL_TOL, err_msg=name)
    j = int(np.argmin(np.abs(k.t_s - bound.mid_smoothed.t_s)))
    _assert_cov_close(bound.mid_smoothed.P_att_rad2, k.P_att_rad2[j], "mid-log attitude")


def test_the_earth_axis_keeps_its_prior_and_filtering_knows_less_than_smoothing():
    # frames on the gyro grid (no camera latency): the cut log's last keyframe is then the
    # mid-log keyframe itself
    log = simulate_log("survey", 60.0, 2, images=False, progress=False, camera_time_offset_ms=0.0)
    bound = cramer_rao(log, truth_fed_rotations(log, 2))
    prior_deg = log.sensors.initial_attitude_sigma_deg
    for b in (bound.end, bound.mid_smoothed, bound.mid_filtered):
        sig = attitude_sigmas_deg(b)
        assert sig["earth_axis"] >= prior_deg * (1.0 - 1e-9), sig
        P_n = b.P_att_n_rad2
        assert_allclose(P_n, P_n.T, rtol=0, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(P_n) > 0)
    assert bound.mid_filtered.t_s == bound.mid_smoothed.t_s
    filt, smooth = bound.mid_filtered, bound.mid_smoothed
    assert np.all(np.diag(filt.P_s) >= np.diag(smooth.P_s) * (1 - 1e-9))
    assert np.all(np.diag(filt.P_bg) >= np.diag(smooth.P_bg) * (1 - 1e-9))
    assert filt.var_f_e >= smooth.var_f_e * (1 - 1e-9)
    assert np.sqrt(bound.end.P_att_rad2.trace()) / DEG < 2.0 * prior_deg
    rel_deg = np.sqrt(np.trace(bound.end.P_rel_att_rad2)) / DEG
    assert 0.0 < rel_deg < REL_BOUND_MAX_FRACTION * prior_deg, rel_deg
    # a log shorter than two fixed-lag windows: the lagged start is the smoothed one
    end = bound.end
    _assert_cov_close(bound.start_lagged.P_att_rad2, end.P_att0_rad2, "lagged start")
    assert_allclose(end.relative_with_start(end.P_att0_rad2), end.P_rel_att_rad2, atol=1e-18)
    # a start known only from the prior adds the prior's excess over the smoothed start
    P_prior = (prior_deg * DEG) ** 2 * np.eye(3)
    from_prior = end.relative_with_start(P_prior)
    assert np.all(np.linalg.eigvalsh(from_prior - end.P_rel_att_rad2) > -1e-15)
    excess = np.trace(P_prior - end.P_att0_rad2)
    assert excess > 0.0
    assert_allclose(np.trace(from_prior) - np.trace(end.P_rel_att_rad2), excess, rtol=1e-9)
