"""Truth integration: exact consistency with the docs/design.md §2 kinematics, scenario motions."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.frames import earth_rate_n, quat_wxyz_from_matrix
from diacube.sim.profile import Pause, RateProfile, Turn
from diacube.sim.scenarios import SCENARIOS, get_scenario, list_scenarios
from diacube.sim.simulate import simulate_log
from diacube.sim.truth import cumulative_products, integrate_truth
from diacube.units import DEG

ATT_TOL_RAD = 1e-9
"""Integrating the true rates must reproduce the truth attitude to this."""
ORTHO_TOL = 1e-12
"""Max |R^T R - I| of the truth attitudes."""
TURN_ANGLE_TOL_RAD = 1e-9
"""Sub-stepped integration of a single-axis turn vs its closed-form angle."""
STARE_MAX_DEG = 0.1
"""stare: largest rotation within any 10 s window."""
CAMERA_RATE_MAX_DPS = 30.0
"""Rotation rates the 10 Hz frontend can follow."""


def _integrate(R0: np.ndarray, omega_b: np.ndarray, omega_ie_n: np.ndarray, dt: float):
    """R[k+1] = Exp(-omega_ie_n dt) R[k] Exp(omega_b[k] dt), sample by sample (docs/design.md §2)."""
    E_T = so3.exp(-omega_ie_n * dt)
    steps = so3.exp(omega_b * dt)
    out = np.empty((len(omega_b) + 1, 3, 3))
    out[0] = R = R0
    for k, D in enumerate(steps):
        R = E_T @ R @ D
        out[k + 1] = R
    return out


def _small_angles(M: np.ndarray) -> np.ndarray:
    """Rotation angles of near-identity matrices (N, 3, 3) from their antisymmetric part."""
    assert (np.trace(M, axis1=1, axis2=2) > 2.0).all(), "rotation far from identity"
    A = 0.5 * (M - np.swapaxes(M, 1, 2))
    return np.linalg.norm(np.stack([A[:, 2, 1], A[:, 0, 2], A[:, 1, 0]], axis=1), axis=1)


def test_integrating_true_rates_reproduces_truth_over_10_min_survey():
    log = simulate_log("survey", 600.0, seed=3, images=False, progress=False)
    truth = log.truth
    dt = 1.0 / log.sensors.primary.rate_hz
    omega_ie_n = earth_rate_n(log.sensors.latitude_deg * DEG)
    R = _integrate(truth.R_nb[0], truth.omega_b_radps[:-1], omega_ie_n, dt)
    err = _small_angles(np.swapaxes(R, 1, 2) @ truth.R_nb)
    assert err.max() < ATT_TOL_RAD, f"max attitude error {err.max():.2e} rad >= {ATT_TOL_RAD}"
    ortho = np.abs(np.swapaxes(truth.R_nb, 1, 2) @ truth.R_nb - np.eye(3)).max()
    assert ortho < ORTHO_TOL, f"orthogonality error {ortho:.1e}"
    assert np.ptp(np.linalg.norm(truth.omega_b_radps, axis=1)) > 20.0 * DEG, "survey must move"


def test_substepped_turn_matches_closed_form_angle():
    """A 60 deg raised-cosine turn about x: the rate is sub-stepped, the angle is exact."""
    profile = RateProfile((Turn((1.0, 0.0, 0.0), 60.0, 5.0), Pause(1.0)))
    tr = integrate_truth(profile, np.eye(3), np.zeros(3), 200.0, 1000)
    angle = so3.log(tr.R_nb[-1])
    # midpoint rule error of the 1 kHz sub-steps on a raised cosine: O(h^2), below 1e-9 rad
    assert_allclose(angle, [60.0 * DEG, 0.0, 0.0], rtol=0, atol=TURN_ANGLE_TOL_RAD)


def test_cumulative_products_match_sequential_products():
    rng = np.random.default_rng(0)
    d = so3.quat_exp(rng.normal(0.0, 0.05, (1234, 3)))
    q0 = so3.quat_exp(np.array([0.3, -0.2, 0.1]))
    out = cumulative_products(q0, d)
    q = q0
    for k in range(len(d)):
        w0, v0 = q[0], q[1:]
        w1, v1 = d[k, 0], d[k, 1:]
        q = np.concatenate([[w0 * w1 - v0 @ v1], w0 * v1 + w1 * v0 + np.cross(v0, v1)])
    assert_allclose(so3.quat_log(out[-1]), so3.quat_log(q), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_runs_and_stays_camera_friendly(name):
    log = simulate_log(name, 90.0, seed=1, images=False, progress=False)
    assert len(log.primary.t_s) == 90 * 200
    assert len(log.secondary.t_s) == 90 * 200
    omega_ie = earth_rate_n(log.sensors.latitude_deg * DEG)
    rel = np.linalg.norm(log.truth.omega_b_radps, axis=1) - np.linalg.norm(omega_ie)
    assert rel.max() / DEG < CAMERA_RATE_MAX_DPS, f"{name}: {rel.max() / DEG:.1f} deg/s"
    assert np.isfinite(log.primary.omega_b_radps).all()


def test_static_truth_is_constant_and_stare_moves_less_than_0p1_deg_in_10_s():
    static = simulate_log("static", 60.0, images=False, progress=False)
    assert np.array_equal(static.truth.R_nb[0], static.truth.R_nb[-1])
    stare = simulate_log("stare", 300.0, images=False, progress=False)
    q = quat_wxyz_from_matrix(stare.truth.R_nb[::10])  # 20 Hz: the sway is below 1 Hz
    window = 10 * 20
    worst = 0.0
    for start in range(len(q) - window):
        cos_half = np.clip(np.abs(q[start + 1 : start + window + 1] @ q[start]), 0.0, 1.0)
        worst = max(worst, 2.0 * np.arccos(cos_half.min()))
    assert worst / DEG < STARE_MAX_DEG, f"stare moved {worst / DEG:.3f} deg in 10 s"
    assert worst > 0.0


def test_scenario_registry_and_effects():
    names = [n for n, _ in list_scenarios()]
    assert names == ["static", "survey", "stare", "vehicle", "degraded"]
    degraded = get_scenario("degraded")
    effects = degraded.camera_effects(300.0)
    kinds = {e.kind for e in effects}
    assert {"fog", "low_texture", "lens_cap", "occluder", "motion_blur"} <= kinds
    assert max(e.t_end_s for e in effects) <= 300.0
    assert min(e.t_start_s for e in effects if e.t_start_s > 120.0) == pytest.approx(130.0)
    assert get_scenario("survey").camera_effects(300.0) == ()
