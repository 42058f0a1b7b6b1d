"""The fixed-lag window stays bounded: keyframes leave in groups, a lag to a lag plus a
group after their last use (their own time, or the newest camera measurement against them
for a reference), and a long-lived camera reference no longer makes the window dense."""

import time

import numpy as np

from diacube.estimator_base import REFERENCE_OUTSIDE_WINDOW
from diacube.factors.keyframes import keyframe_index
from diacube.graph import fixed_lag
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch, run_fixed_lag
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

LAG_S = 10.0
KEYFRAME_S = 0.1
"""Keyframe spacing of the simulated logs (a camera frame every 0.1 s)."""
STORAGE_DURATION_S = 120.0
"""Long enough that the window's span is under half the log."""
STARE_DURATION_S = 70.0
STARE_LAG_S = 20.0
STARE_OVER_BATCH_MAX = 10.0
"""Fixed-lag over batch wall time on a stare log whose references live 30 s, longer than the
lag (before: 35 s of log past a 40 s lag took over 20x batch, growing without bound)."""


def _recorded(monkeypatch):
    """Per group: the window's keyframes when it is solved, and the keyframes leaving."""
    records = {"window": [], "leaving": []}
    step = fixed_lag.FixedLagWindow.step

    def recording_step(self, k, *rest):
        solve = self.solve

        def recording_solve(*args):
            records["window"].append(len(self.window_keyframes()))
            return solve(*args)

        self.solve = recording_solve
        before = self.in_window.copy()
        step(self, k, *rest)
        del self.solve
        records["leaving"].append((k, np.flatnonzero(before & ~self.in_window).tolist()))

    monkeypatch.setattr(fixed_lag.FixedLagWindow, "step", recording_step)
    return records


def _last_use_s(t_kf: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Time of each keyframe's last use: itself, or its newest camera measurement."""
    last = t_kf.copy()
    np.maximum.at(last, i, t_kf[j])
    return last


def test_window_is_bounded_and_keyframes_leave_in_groups(monkeypatch):
    log = simulate_log("survey", 60.0, 3, images=False, progress=False)
    rec = _recorded(monkeypatch)
    rot = truth_fed_rotations(log, 3)
    result = run_fixed_lag(log, rot, SmootherConfig(fixed_lag_s=LAG_S))
    t_kf = result.keyframes.t_s
    i, j = keyframe_index(t_kf, rot.t_ref_s), keyframe_index(t_kf, rot.t_test_s)
    last = _last_use_s(t_kf, i, j)
    ages = [t_kf[k] - last[m] for k, gone in rec["leaving"] for m in gone]
    group_s = fixed_lag.LEAVE_GROUP_FRACTION * LAG_S
    assert min(ages) >= LAG_S
    assert max(ages) <= LAG_S + group_s + KEYFRAME_S
    # every keyframe leaves once, the last window reports the rest
    left = [m for _, gone in rec["leaving"] for m in gone]
    assert len(left) == len(set(left)) and max(left) < len(t_kf) - 1
    # one solve and one marginalisation per group
    assert len(rec["leaving"]) <= log.duration_s / group_s + 1
    kf_per_s = len(t_kf) / log.duration_s
    window = rec["window"]
    # the keyframes of lag + group, and a few references older than that still measured
    assert max(window) <= (LAG_S + group_s + KEYFRAME_S) * kf_per_s + 10
    half = window[len(window) // 2 :]
    assert max(half) <= max(window[: len(window) // 2]) + 5  # does not grow (references)
    assert REFERENCE_OUTSIDE_WINDOW not in result.camera.rejected_by_reason
    assert np.isfinite(result.keyframes.P_att_rad2).all()
    assert np.isfinite(result.causal.P_att_rad2).all()


def test_window_storage_spans_the_window_not_the_log(monkeypatch):
    """The per-keyframe, per-interval and per-block arrays hold rows from the window's
    first keyframe to its newest only: after a group left, at most the keyframes of a lag
    plus a group (and a few references); before, those and the new group; their buffers at
    most twice that, whatever the log's length."""
    log = simulate_log("survey", STORAGE_DURATION_S, 3, images=False, progress=False)
    before, after, allocated = [], [], []
    release = fixed_lag.FixedLagWindow._release

    def recording_release(self):
        stores = [self.theta_x, self.z_x, self.R_nom, self.last_use_s, *self.pre.store.values()]
        stores += [self.pre.p, self.pre.b]
        before.append(max(rows.hi - rows.lo for rows in stores))
        allocated.append(max(rows.nbytes // rows[rows.lo].nbytes for rows in stores))
        release(self)
        after.append(max(rows.hi - rows.lo for rows in stores))
        assert all(rows.lo == self.first for rows in stores)
        assert self.theta_c.lo == self.z_c.lo == self.problem.block[self.first]

    monkeypatch.setattr(fixed_lag.FixedLagWindow, "_release", recording_release)
    result = run_fixed_lag(log, truth_fed_rotations(log, 3), SmootherConfig(fixed_lag_s=LAG_S))
    kf_per_s = len(result.keyframes.t_s) / log.duration_s
    group_s = fixed_lag.LEAVE_GROUP_FRACTION * LAG_S
    window = (LAG_S + group_s + KEYFRAME_S) * kf_per_s + 10
    assert len(after) >= 4 and window + group_s * kf_per_s < len(result.keyframes.t_s) / 2
    assert max(after) <= window
    assert max(before) <= window + group_s * kf_per_s
    assert max(allocated) <= 2 * (window + group_s * kf_per_s)


def test_long_lived_reference_stays_and_the_cost_stays_bounded(monkeypatch):
    """On stare one reference image serves 30 s of frames: the reference keyframe stays in
    the window while measured against, the keyframes measured against it leave before it,
    every keyframe leaves exactly once and the run costs a bounded multiple of batch. The
    focal error is estimated: held (the data carry 0.5 % of its prior's information here), both
    smoothers would solve the log twice."""
    log = simulate_log("stare", STARE_DURATION_S, 1, images=False, progress=False)
    rot = truth_fed_rotations(log, 1)
    cfg = SmootherConfig(fixed_lag_s=STARE_LAG_S, focal_min_information_fraction=0.0)
    t0 = time.perf_counter()
    run_batch(log, rot, cfg)
    t_batch = time.perf_counter() - t0
    rec = _recorded(monkeypatch)
    t0 = time.perf_counter()
    result = run_fixed_lag(log, rot, cfg)
    t_fixed = time.perf_counter() - t0
    t_kf = result.keyframes.t_s
    i, j = keyframe_index(t_kf, rot.t_ref_s), keyframe_index(t_kf, rot.t_test_s)
    assert np.ptp(t_kf[j] - t_kf[i]) > STARE_LAG_S, "references must outlive the lag"
    left = [m for _, gone in rec["leaving"] for m in gone]
    assert len(left) == len(set(left))
    last = _last_use_s(t_kf, i, j)
    ages = [t_kf[k] - last[m] for k, gone in rec["leaving"] for m in gone]
    assert min(ages) >= STARE_LAG_S
    assert REFERENCE_OUTSIDE_WINDOW not in result.camera.rejected_by_reason
    assert t_fixed < STARE_OVER_BATCH_MAX * t_batch, f"{t_fixed:.1f} s vs batch {t_batch:.1f} s"
    assert np.isfinite(result.keyframes.P_att_rad2).all()
