"""Camera time offset estimated by the smoothers (docs/design.md §3, factors/time_offset.py).

Survey logs (60 s: one pass of the six there-and-back turns, up to 24 deg/s) simulated with
camera latencies of 0, 5 and 30 ms (``simulate_log(camera_time_offset_ms=...)``), full
gyro noise, truth-fed camera rotations at the exposure times (diacube.testing), the same
seeds at every offset. Acceptance: the estimated offset within 3 sigma and 1 ms of the
truth; scale factors and attitude as accurate as at 0 ms (within 1.2x, RMS over seeds).
"""

import numpy as np
import pytest

from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch, run_fixed_lag, run_isam2
from diacube.metrics import attitude_error_n, average_nees_interval
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DEG, PPM

DURATION_S = 60.0
SEEDS = (1, 2, 3)
OFFSETS_MS = (0.0, 5.0, 30.0)
OFFSET_TOL_MS = 1.0
"""The estimate within this of the truth (and within N_SIGMA sigma)."""
N_SIGMA = 3.0
ACCURACY_RATIO = 1.2
"""Scale-factor and attitude RMS errors at an offset, relative to those at 0 ms."""
UNMODELLED_RATIO = 1.5
"""Without the offset variable, 30 ms costs at least this much attitude or scale accuracy."""

RUNNERS = {"batch": run_batch, "isam2": run_isam2}


def _run(runner, offset_ms: float, seed: int, config: SmootherConfig):
    log = simulate_log(
        "survey", DURATION_S, seed, images=False, progress=False, camera_time_offset_ms=offset_ms
    )
    res = runner(log, truth_fed_rotations(log, seed), config)
    kf = res.keyframes
    s_err_ppm = kf.s[-1] / PPM - log.truth.errors.scale_factor_ppm
    att_deg = np.linalg.norm(attitude_error_n(res.R_nb_gyro, log.truth.R_nb), axis=1) / DEG
    tau = None if kf.tau_c_s is None else (kf.tau_c_s[-1] * 1e3, np.sqrt(kf.var_tau_c[-1]) * 1e3)
    return tau, s_err_ppm, float(np.sqrt(np.mean(att_deg**2)))


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


@pytest.fixture(scope="module", params=sorted(RUNNERS))
def runs(request):
    runner = RUNNERS[request.param]
    out = {off: [_run(runner, off, seed, SmootherConfig()) for seed in SEEDS] for off in OFFSETS_MS}
    return request.param, out


def test_offset_within_3_sigma_and_1_ms(runs):
    name, out = runs
    for off, trials in out.items():
        for seed, ((est, sigma), _, _) in zip(SEEDS, trials, strict=True):
            where = f"{name}, {off} ms, seed {seed}: {est:.3f} +- {sigma:.3f} ms"
            assert abs(est - off) < N_SIGMA * sigma, where
            assert abs(est - off) < OFFSET_TOL_MS, where
        nees = np.mean([((est - off) / sigma) ** 2 for (est, sigma), _, _ in trials])
        lo, hi = average_nees_interval(len(SEEDS), 1)
        assert lo <= nees <= hi, f"{off} ms: average NEES {nees:.3f} outside [{lo:.3f}, {hi:.3f}]"


def test_accuracy_as_at_zero_offset(runs):
    name, out = runs
    s_ref = _rms([t[1] for t in out[0.0]])
    att_ref = _rms([t[2] for t in out[0.0]])
    for off in OFFSETS_MS[1:]:
        s_rms = _rms([t[1] for t in out[off]])
        att_rms = _rms([t[2] for t in out[off]])
        assert s_rms < ACCURACY_RATIO * s_ref, f"{name} {off} ms: s {s_rms:.1f} vs {s_ref:.1f} ppm"
        assert att_rms < ACCURACY_RATIO * att_ref, f"{name} {off} ms: {att_rms} vs {att_ref} deg"


def test_unmodelled_offset_costs_accuracy():
    """The same 30 ms without the offset variable: the test above can fail."""
    off = SmootherConfig(estimate_camera_time_offset=False)
    ref = [_run(run_batch, 0.0, seed, off) for seed in SEEDS]
    late = [_run(run_batch, 30.0, seed, off) for seed in SEEDS]
    assert late[0][0] is None
    s_ratio = _rms([t[1] for t in late]) / _rms([t[1] for t in ref])
    att_ratio = _rms([t[2] for t in late]) / _rms([t[2] for t in ref])
    assert max(s_ratio, att_ratio) > UNMODELLED_RATIO, (s_ratio, att_ratio)


def test_fixed_lag_estimates_the_offset():
    (est, sigma), _, _ = _run(run_fixed_lag, 30.0, SEEDS[0], SmootherConfig())
    assert abs(est - 30.0) < min(N_SIGMA * sigma, OFFSET_TOL_MS), (est, sigma)


@pytest.mark.parametrize("seed", SEEDS[:2])
def test_secondary_offset_switchable(seed):
    """A 10 ms secondary latency (and 5 ms camera): estimated within 3 sigma and 1 ms when
    switched on; left out, it pulls the camera offset off by more than 1 ms."""
    log = simulate_log(
        "survey", DURATION_S, seed, images=False, progress=False,
        camera_time_offset_ms=5.0, secondary_time_offset_ms=10.0,
    )  # fmt: skip
    rot = truth_fed_rotations(log, seed)
    kf = run_batch(log, rot, SmootherConfig(estimate_secondary_time_offset=True)).keyframes
    est, sigma = kf.tau_h_s[-1] * 1e3, np.sqrt(kf.var_tau_h[-1]) * 1e3
    assert abs(est - 10.0) < min(N_SIGMA * sigma, OFFSET_TOL_MS), (est, sigma)
    assert abs(kf.tau_c_s[-1] * 1e3 - 5.0) < OFFSET_TOL_MS
    without = run_batch(log, rot, SmootherConfig()).keyframes
    assert without.tau_h_s is None
    assert abs(without.tau_c_s[-1] * 1e3 - 5.0) > OFFSET_TOL_MS
