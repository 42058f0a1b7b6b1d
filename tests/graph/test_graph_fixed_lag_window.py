"""The fixed-lag window stays bounded: keyframes leave in groups, aged lag to 1.25 lag + 2 updates."""

import numpy as np

from diacube.graph import fixed_lag
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_fixed_lag
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

LAG_S = 10.0
UPDATE_SPAN_S = 1.0
"""Keyframes of one update (10 at 0.1 s) share the stamp of its newest one."""


def test_window_is_bounded_and_keyframes_leave_in_groups(monkeypatch):
    log = simulate_log("survey", 60.0, 3, images=False, progress=False)
    window_keys, ages, leaving_updates, n_keyframes = [], [], set(), []
    update = fixed_lag.FixedLagGraph.update

    def recording_update(self, g, values, k, *rest):
        before = self.oldest
        result = update(self, g, values, k, *rest)
        window_keys.append(self.smoother.getLinearizationPoint().size())
        for j in range(before, self.oldest):
            ages.append(self.t[k] - self.t[j])
        if self.oldest > before:
            leaving_updates.add(k)
        n_keyframes[:] = [self.problem.K]
        return result

    monkeypatch.setattr(fixed_lag.FixedLagGraph, "update", recording_update)
    result = run_fixed_lag(log, truth_fed_rotations(log, 3), SmootherConfig(fixed_lag_s=LAG_S))
    group_s = fixed_lag.LEAVE_GROUP_FRACTION * LAG_S
    assert min(ages) >= LAG_S
    assert max(ages) <= LAG_S + group_s + 2 * UPDATE_SPAN_S
    # one marginalisation per group, not per update
    n_updates = len(window_keys)
    assert len(leaving_updates) <= log.duration_s / group_s + 1 < n_updates / 2
    kf_per_s = n_keyframes[0] / log.duration_s
    bound = (LAG_S + group_s + UPDATE_SPAN_S) * kf_per_s + 10
    assert max(window_keys) <= bound
    half = window_keys[len(window_keys) // 2 :]
    assert max(half) <= max(window_keys[: len(window_keys) // 2]) + 2 * UPDATE_SPAN_S * kf_per_s
    assert np.isfinite(result.keyframes.P_att_rad2).all()
    assert np.isfinite(result.causal.P_att_rad2).all()
