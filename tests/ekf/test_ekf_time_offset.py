"""Camera time offset as a state of the EKF (docs/design.md §3, ekf/updates.py).

The same cases as tests/graph/test_graph_time_offset.py: 60 s survey logs with camera
latencies of 0, 5 and 30 ms, full gyro noise, truth-fed camera rotations, three seeds.
Acceptance: the estimated offset within 3 sigma and 1 ms of the truth; scale factors and
attitude as accurate as at 0 ms (within 1.2x, RMS over seeds).
"""

import numpy as np
import pytest

from diacube.ekf.config import EkfConfig
from diacube.ekf.run import run_ekf, run_ekf_fig5
from diacube.metrics import attitude_error_n, average_nees_interval
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DEG, PPM

DURATION_S = 60.0
SEEDS = (1, 2, 3)
OFFSETS_MS = (0.0, 5.0, 30.0)
OFFSET_TOL_MS = 1.0
N_SIGMA = 3.0
ACCURACY_RATIO = 1.2
UNMODELLED_RATIO = 1.5
"""Without the state, 30 ms costs at least this much attitude or scale accuracy."""


def _run(runner, offset_ms: float, seed: int, config: EkfConfig):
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


@pytest.fixture(scope="module")
def runs():
    return {off: [_run(run_ekf, off, seed, EkfConfig()) for seed in SEEDS] for off in OFFSETS_MS}


def test_offset_within_3_sigma_and_1_ms(runs):
    for off, trials in runs.items():
        for seed, ((est, sigma), _, _) in zip(SEEDS, trials, strict=True):
            where = f"{off} ms, seed {seed}: {est:.3f} +- {sigma:.3f} ms"
            assert abs(est - off) < N_SIGMA * sigma, where
            assert abs(est - off) < OFFSET_TOL_MS, where
        nees = np.mean([((est - off) / sigma) ** 2 for (est, sigma), _, _ in trials])
        lo, hi = average_nees_interval(len(SEEDS), 1)
        assert lo <= nees <= hi, f"{off} ms: average NEES {nees:.3f} outside [{lo:.3f}, {hi:.3f}]"


def test_accuracy_as_at_zero_offset(runs):
    s_ref, att_ref = _rms([t[1] for t in runs[0.0]]), _rms([t[2] for t in runs[0.0]])
    for off in OFFSETS_MS[1:]:
        s_rms, att_rms = _rms([t[1] for t in runs[off]]), _rms([t[2] for t in runs[off]])
        assert s_rms < ACCURACY_RATIO * s_ref, f"{off} ms: s {s_rms:.1f} vs {s_ref:.1f} ppm"
        assert att_rms < ACCURACY_RATIO * att_ref, f"{off} ms: {att_rms} vs {att_ref} deg"


def test_unmodelled_offset_costs_accuracy():
    off = EkfConfig(estimate_camera_time_offset=False)
    ref = _run(run_ekf, 0.0, SEEDS[0], off)
    late = _run(run_ekf, 30.0, SEEDS[0], off)
    assert late[0] is None
    ratio = max(_rms(late[1]) / _rms(ref[1]), late[2] / ref[2])
    assert ratio > UNMODELLED_RATIO, ratio


def test_fig5_estimates_the_offset():
    (est, sigma), _, _ = _run(run_ekf_fig5, 30.0, SEEDS[0], EkfConfig())
    assert abs(est - 30.0) < min(N_SIGMA * sigma, OFFSET_TOL_MS), (est, sigma)


@pytest.mark.parametrize("runner", [run_ekf, run_ekf_fig5])
def test_secondary_offset_switchable(runner):
    """10 ms secondary and 5 ms camera latency: the secondary's estimated within 3 sigma and
    1 ms when switched on; left out, it pulls the camera offset off by more than 1 ms."""
    log = simulate_log(
        "survey", DURATION_S, SEEDS[0], images=False, progress=False,
        camera_time_offset_ms=5.0, secondary_time_offset_ms=10.0,
    )  # fmt: skip
    rot = truth_fed_rotations(log, SEEDS[0])
    kf = runner(log, rot, EkfConfig(estimate_secondary_time_offset=True)).keyframes
    est, sigma = kf.tau_h_s[-1] * 1e3, np.sqrt(kf.var_tau_h[-1]) * 1e3
    assert abs(est - 10.0) < min(N_SIGMA * sigma, OFFSET_TOL_MS), (est, sigma)
    assert abs(kf.tau_c_s[-1] * 1e3 - 5.0) < OFFSET_TOL_MS
    without = runner(log, rot, EkfConfig()).keyframes
    assert without.tau_h_s is None
    assert abs(without.tau_c_s[-1] * 1e3 - 5.0) > OFFSET_TOL_MS
