"""iSAM2's relinearisation check while the global attitude moves (diacube.graph.isam,
docs/estimator_consistency.md §24): from a 10 deg initial-attitude prior the old keyframes'
attitudes follow a global rotation; a whole-graph check that finds one of them beyond the
threshold is repeated at the next update instead of waiting for the graph to grow by 10 %
(relinearising only the recent keyframes put the chain at two points and Gauss-Newton
diverged: an overflow in ``so3``, vehicle 600 s seed 1). Truth-fed camera, vehicle log.
"""

import numpy as np
import pytest

from diacube.graph import isam
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch, run_isam2
from diacube.metrics import attitude_error_n, ned_covariance_rad2
from diacube.sim.scenarios import get_scenario
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

SCENARIO, DURATION_S, SEED = "vehicle", 120.0, 1
PRIOR_SIGMA_DEG = 10.0
AGREE_SIGMA = 0.2
"""Largest |iSAM2 - batch| at the end, in batch sigmas (issue acceptance)."""


@pytest.fixture(scope="module")
def trial():
    log = simulate_log(
        SCENARIO,
        DURATION_S,
        SEED,
        images=False,
        progress=False,
        initial_attitude_sigma_deg=PRIOR_SIGMA_DEG,
    )
    outages = get_scenario(SCENARIO).outage_windows_s(DURATION_S)
    return log, truth_fed_rotations(log, SEED, outages_s=outages)


def test_a_whole_check_that_finds_old_keyframes_moved_is_repeated(trial, monkeypatch):
    log, rot = trial
    checks: list[tuple[bool, bool]] = []  # (whole, found old keyframes beyond the threshold)
    candidates = isam.Isam2Graph.candidates

    def spy(self):
        out = candidates(self)
        checks.append((len(out[2]) == self.newest + 1, self.global_motion))
        return out

    monkeypatch.setattr(isam.Isam2Graph, "candidates", spy)
    kf = run_isam2(log, rot, SmootherConfig()).keyframes
    found = [i for i, (whole, moved) in enumerate(checks[:-1]) if whole and moved]
    assert found, "no whole check found an old keyframe beyond the threshold: case too easy"
    assert all(checks[i + 1][0] for i in found)
    ref = run_batch(log, rot, SmootherConfig()).keyframes
    P_n = ned_covariance_rad2(ref.R_nb[-1], ref.P_att_rad2[-1])
    d_att = attitude_error_n(kf.R_nb[-1], ref.R_nb[-1]) / np.sqrt(np.diag(P_n))
    d_s = (kf.s[-1] - ref.s[-1]) / np.sqrt(np.diag(ref.P_s[-1]))
    d_bg = (kf.b_g_radps[-1] - ref.b_g_radps[-1]) / np.sqrt(np.diag(ref.P_bg[-1]))
    d_fe = (kf.f_e[-1] - ref.f_e[-1]) / np.sqrt(ref.var_f_e[-1])
    for name, d in (("attitude", d_att), ("s", d_s), ("b_g", d_bg), ("f_e", d_fe)):
        assert np.all(np.abs(d) < AGREE_SIGMA), f"isam2 - batch, {name}: {d} sigma"
