"""A staring carrier leaves the focal error at its prior: the smoother must neither move it
nor claim information on it (docs/design.md §3, docs/estimator_consistency.md §6)."""

import numpy as np

from diacube.frontend.config import FrontendConfig
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch, run_fixed_lag
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import PPM

SEEDS = (0, 1, 2)
DURATION_S = 40.0
N_SIGMA = 3.0
"""Focal error within this many reported sigmas of the truth."""
PRIOR_FRACTION = 0.95
"""The reported focal sigma stays above this fraction of its prior (sway below 0.1 deg)."""


def test_stare_focal_error_stays_at_its_prior():
    """The residual that scaled the noisy measurement moved f_e by -8 % here (sigma 0.96 %)."""
    for seed in SEEDS:
        log = simulate_log("stare", DURATION_S, seed, images=False, progress=False)
        kf = run_batch(log, truth_fed_rotations(log, seed), SmootherConfig()).keyframes
        prior = log.sensors.camera.focal_error_sigma_ppm * PPM
        sigma = np.sqrt(kf.var_f_e[-1])
        moved = kf.f_e[-1]
        error = kf.f_e[-1] - log.truth.errors.focal_error_ppm * PPM
        assert sigma > PRIOR_FRACTION * prior, (seed, sigma / PPM)
        assert abs(moved) <= N_SIGMA * np.sqrt(prior**2 - sigma**2), (seed, moved / PPM)
        assert abs(error) < N_SIGMA * sigma, (seed, error / PPM, sigma / PPM)


SHARED_SEEDS = (0, 1, 2, 3)
SHARED_DURATION_S = 60.0
OWN_SIGMA_PERP_DEG = 0.00034
OWN_SIGMA_AXIAL_DEG = 0.00086
"""The frontend's own per-frame scatter on stare, 5.9 / 15 urad (docs/estimator_consistency.md
§20), which the shared reference error of ``FrontendConfig`` joins."""
FOCAL_SHARED_TOL_SIGMA = 1.5
"""The focal error with the shared reference error in the rows (and modelled) within this
many of the sigmas the data allow (``sqrt(prior^2 - sigma^2)``, about 1,300 ppm here) of the
same log's without it. Measured: at most 1.03 (-0.01 to 1.03 over seeds 0-3, either sign) since
the latency is no longer pinned by its regressor's noise (docs/estimator_consistency.md §25:
tau_c sigma 3.1 -> 8.6-11 ms here, and the two runs' tau_c differ by up to 4 ms, f_e following
it); 0.07 before, with tau_c 2.5-7.3 sigma off its truth on seeds 0-3. The shared error added to
every covariance as independent moved it by +1,250 to +5,630 ppm, every seed positive."""
BIAS_SE = 3.0
"""The mean move of the focal error from its prior mean within this many standard errors,
each seed's move having the sigma ``sqrt(prior^2 - sigma^2)`` the data allow."""


def _frontend_like(log, seed: int, shared: bool):
    """Truth-fed rows with the frontend's structure on stare: one reference for the whole
    log, its own scatter and, ``shared``, the error all its measurements share. The frames
    start at 0.1 s, so that the reference stays inside the primary span whatever the drawn
    latency."""
    frontend, rate_hz = FrontendConfig(), log.sensors.camera.rate_hz
    extra = {}
    if shared:
        extra = {
            "shared_sigma_perp_deg": frontend.shared_sigma_perp_deg,
            "shared_sigma_axial_deg": frontend.shared_sigma_axial_deg,
        }
    return truth_fed_rotations(
        log, seed, sigma_perp_deg=OWN_SIGMA_PERP_DEG, sigma_axial_deg=OWN_SIGMA_AXIAL_DEG,
        max_reference_age_s=np.inf, max_rotation_deg=180.0,
        t_frames_s=np.arange(1, round(SHARED_DURATION_S * rate_hz)) / rate_hz,
        **extra,
    )  # fmt: skip


def test_stare_focal_error_not_moved_by_the_shared_reference_error():
    """The frontend's measurements share their reference's error; handed as ``C + n S`` on
    each row, their scatter is declared ``n`` times too large and the focal error moved by
    +5 of the sigmas the data allow (every seed), since ``f_e`` scales the camera's weight
    on the attitude states. Modelled as the reference's own attitude (factors/shared_reference.py,
    ``smoother.model_shared_reference``), the rows give the focal error of the same log
    without the shared error."""
    moves, allowed = [], []
    for seed in SHARED_SEEDS:
        log = simulate_log("stare", SHARED_DURATION_S, seed, images=False, progress=False)
        config = SmootherConfig(model_shared_reference=True, focal_min_information_fraction=0.0)
        with_shared = run_batch(log, _frontend_like(log, seed, True), config).keyframes
        without = run_batch(log, _frontend_like(log, seed, False), config).keyframes
        prior = log.sensors.camera.focal_error_sigma_ppm * PPM
        diff = with_shared.f_e[-1] - without.f_e[-1]
        data_sigma = np.sqrt(prior**2 - with_shared.var_f_e[-1])
        assert abs(diff) < FOCAL_SHARED_TOL_SIGMA * data_sigma, (seed, diff / data_sigma)
        moves.append(with_shared.f_e[-1])
        allowed.append(prior**2 - with_shared.var_f_e[-1])
    se = np.sqrt(np.mean(allowed) / len(SHARED_SEEDS))
    mean = np.mean(moves)
    assert abs(mean) < BIAS_SE * se, (mean / PPM, se / PPM)


HOLD_SEEDS = (0, 1)


def test_stare_focal_error_held_at_its_prior_where_the_data_barely_inform_it():
    """With the rows as the frontend hands them (``C + n S``) the stare's data carry 0.6 % of
    the prior's information on f_e and moved it by +5 of the sigmas that allows; below
    ``focal_min_information_fraction`` the smoother holds it at its prior and says so."""
    for seed in HOLD_SEEDS:
        log = simulate_log("stare", SHARED_DURATION_S, seed, images=False, progress=False)
        result = run_batch(log, _frontend_like(log, seed, True), SmootherConfig())
        prior = log.sensors.camera.focal_error_sigma_ppm * PPM
        assert result.keyframes.f_e[-1] == 0.0, (seed, result.keyframes.f_e[-1] / PPM)
        assert np.isclose(np.sqrt(result.keyframes.var_f_e[-1]), prior), seed
        assert any(w.startswith("focal error held at its prior") for w in result.warnings)


LAG_SEEDS = (0, 2, 3)
LAG_S = 10.0
"""A short lag, so that on the 60-s log the keyframes measured against the one reference
leave and freeze the reference's linearisation point while its estimate moves on."""
FOCAL_SIGMA_REL_TOL = 0.01
"""Fixed-lag's f_e sigma within this fraction of batch's on the same data (measured: within
1e-5; with the f_e column at the frozen reference's linearisation point 0.67-0.94 of it,
information fractions 0.14-1.26 against batch's 0.003)."""
FOCAL_AGREE_SIGMA = 0.05
"""Fixed-lag's f_e within this many batch sigmas of batch's (measured: 0.001)."""


def test_fixed_lag_focal_sigma_and_hold_as_batch_on_a_stare():
    """The fixed-lag smoother's f_e column is the states' rotation between the two images
    (~1e-4 rad on a stare); taken at a reference keyframe's frozen linearisation point, mrad
    from its estimate, it claimed information the data do not carry, and the hold that batch
    applies did not apply. Taken at the current estimate, both smoothers agree, and both
    hold."""
    unheld = SmootherConfig(fixed_lag_s=LAG_S, focal_min_information_fraction=0.0)
    default = SmootherConfig(fixed_lag_s=LAG_S)
    for seed in LAG_SEEDS:
        log = simulate_log("stare", SHARED_DURATION_S, seed, images=False, progress=False)
        rows = _frontend_like(log, seed, True)
        batch = run_batch(log, rows, unheld).keyframes
        lag = run_fixed_lag(log, rows, unheld).keyframes
        sigma_b, sigma_l = np.sqrt(batch.var_f_e[-1]), np.sqrt(lag.var_f_e[-1])
        assert abs(sigma_l / sigma_b - 1.0) < FOCAL_SIGMA_REL_TOL, (seed, sigma_l / PPM)
        assert abs(lag.f_e[-1] - batch.f_e[-1]) < FOCAL_AGREE_SIGMA * sigma_b, (
            seed, lag.f_e[-1] / PPM, batch.f_e[-1] / PPM,
        )  # fmt: skip
        for run in (run_batch, run_fixed_lag):
            result = run(log, rows, default)
            assert result.keyframes.f_e[-1] == 0.0, (seed, run.__name__)
            assert any(w.startswith("focal error held at its prior") for w in result.warnings)
