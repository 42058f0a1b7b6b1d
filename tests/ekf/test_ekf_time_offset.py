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
from diacube.sim.simulate import simulate_log
from diacube.testing import check_offset_trials, rms, time_offset_trial, truth_fed_rotations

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
    return time_offset_trial(log, runner(log, truth_fed_rotations(log, seed), config))


@pytest.fixture(scope="module")
def runs():
    return {off: [_run(run_ekf, off, seed, EkfConfig()) for seed in SEEDS] for off in OFFSETS_MS}


def test_offset_within_3_sigma_and_1_ms(runs):
    for off, trials in runs.items():
        check_offset_trials(trials, SEEDS, off, N_SIGMA, OFFSET_TOL_MS)


def test_accuracy_as_at_zero_offset(runs):
    s_ref, att_ref = rms([t[1] for t in runs[0.0]]), rms([t[2] for t in runs[0.0]])
    for off in OFFSETS_MS[1:]:
        s_rms, att_rms = rms([t[1] for t in runs[off]]), rms([t[2] for t in runs[off]])
        assert s_rms < ACCURACY_RATIO * s_ref, f"{off} ms: s {s_rms:.1f} vs {s_ref:.1f} ppm"
        assert att_rms < ACCURACY_RATIO * att_ref, f"{off} ms: {att_rms} vs {att_ref} deg"


def test_unmodelled_offset_costs_accuracy():
    off = EkfConfig(estimate_camera_time_offset=False)
    ref = _run(run_ekf, 0.0, SEEDS[0], off)
    late = _run(run_ekf, 30.0, SEEDS[0], off)
    assert late[0] is None
    ratio = max(rms(late[1]) / rms(ref[1]), late[2] / ref[2])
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
