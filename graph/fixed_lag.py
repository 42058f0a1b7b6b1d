"""Fixed-lag smoother: ``gtsam.IncrementalFixedLagSmoother`` over a bounded window (docs/design.md §5).

Same factors, linearisation and relinearisation as :mod:`diacube.graph.isam` (factors
of marginalised keyframes are no longer relinearised: they live on in the marginal); keyframes
not used for ``fixed_lag_s`` are marginalised, so memory and cost per update stay flat over
the log. A keyframe is used by its own update and, as a camera reference, by every update
that adds a measurement against it: its key is then stamped again (the smoother keeps the
newest stamp of a key), and so are the constants of its block. A reference image can serve
longer than the lag (on ``stare`` one reference serves ~30 s): if its keyframe left first,
the marginal would join every keyframe measured against it into one dense clique (stare,
40 s lag: 3 s of solve at 35 s of log, over 100 s at 45 s); kept, the keyframes measured
against it leave before it and their marginal lies on the reference, the first keyframe
after them and the constants. So keyframes do not leave in index order: the window is the
set :attr:`FixedLagGraph.alive`. The constants' timestamp is re-sent with every update
(otherwise they would be marginalised once out of the lag) and ``findUnusedFactorSlots`` is
on (docs/design.md §5 pitfalls). A keyframe's reported estimate is the one it had when it
left the window (lag-smoothed); camera measurements whose reference keyframe already left
the window are rejected and counted.

Keyframes leave in groups: the smoother's stamps are the update times rounded down to a
multiple of ``Q = LEAVE_GROUP_FRACTION * fixed_lag_s``, so a keyframe stays in the window
for more than ``fixed_lag_s`` and less than ``fixed_lag_s + Q`` plus two update spans
(``isam2_update_keyframes`` keyframes) after its last use. Marginalising
re-eliminates the Bayes tree from the leaving keyframes (its leaves) up to the root, i.e. the
whole window; grouped, that cost is paid once per group instead of once per update (600 s
survey log, 120 s: the smoother updates took 5.8 ms per keyframe one by one, 0.43 ms grouped).
Covariances are read at most once per key between two updates.
"""

import dataclasses

import gtsam
import numpy as np

from diacube.graph.isam import IncrementalGraph, linear_isam2_params
from diacube.graph.keys import const_key, state_key
from diacube.graph.problem import Problem
from diacube.graph.solution import Solution, SolutionCollector

LEAVE_GROUP_FRACTION = 0.25
"""Keyframes leave the window in groups spanning this fraction of the lag (module docstring)."""


class FixedLagGraph(IncrementalGraph):
    """IncrementalFixedLagSmoother on linear factors relinearised by :mod:`diacube.graph.isam`, QR."""

    def __init__(self, problem: Problem, on_leave):
        super().__init__(problem)
        params = linear_isam2_params(find_unused_factor_slots=True)
        self.lag = problem.config.fixed_lag_s
        self.smoother = gtsam.IncrementalFixedLagSmoother(self.lag, params)
        self.alive: set[int] = set()  # keyframes whose state is in the window
        self.on_leave = on_leave
        self.t = problem.intervals.t_kf_s
        self.group_s = LEAVE_GROUP_FRACTION * self.lag
        self.stamp = np.zeros(problem.K)  # smoother stamp of each keyframe's key
        self.newest = -1
        self._references: set[int] = set()  # references of this update's camera factors
        self._covariances: dict[int, np.ndarray] = {}

    def add_camera(self, g, ms) -> None:
        cam = self.problem.camera
        self._references.update(int(i) for i in cam.i[ms] if self.available(int(i)))
        super().add_camera(g, ms)

    def update(self, g, values, k, remove):
        stamp_now = np.floor(self.t[k] / self.group_s) * self.group_s
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for key in values.keys():  # noqa: SIM118 (gtsam.Values)
            stamps.insert((key, stamp_now))
        # A camera reference stays as long as the newest measurement against it, constants
        # as long as the newest of their keyframes.
        refs = np.array(sorted(self._references), dtype=int)
        self._references.clear()
        for r in refs:
            stamps.insert((state_key(int(r)), stamp_now))
        self.stamp[refs] = stamp_now
        blocks = self.problem.block
        for block in np.unique(np.concatenate([blocks[self.newest + 1 : k + 1], blocks[refs]])):
            ck = const_key(int(block))
            if not values.exists(ck):
                stamps.insert((ck, stamp_now))
        new = range(self.newest + 1, k + 1)  # the keyframes of this update
        self.stamp[new.start : new.stop] = stamp_now
        self.alive.update(new)
        self.newest = k
        # The keys the smoother marginalises in this update (stamp < newest stamp - lag).
        for j in sorted(j for j in self.alive if self.stamp[j] < stamp_now - self.lag):
            self.freeze_blanket(j)
            self.on_leave(j)
            self.alive.discard(j)
        self._covariances.clear()
        self.smoother.update(g, values, stamps, remove)
        return self.smoother.getISAM2Result()

    def estimate(self, key: int) -> np.ndarray:
        return self.smoother.calculateEstimateVector(key)

    def available(self, k: int) -> bool:
        return k in self.alive or k > self.newest

    def covariance(self, key: int) -> np.ndarray:
        P = self._covariances.get(key)
        if P is None:
            P = self._covariances[key] = self.smoother.marginalCovariance(key)
        return P

    def linearization_point(self) -> gtsam.Values:
        return self.smoother.getLinearizationPoint()

    def delta(self) -> gtsam.VectorValues:
        return self.smoother.getDelta()

    def full_estimate(self) -> gtsam.Values:
        return self.smoother.calculateEstimate()


def solve_fixed_lag(problem: Problem) -> Solution:
    """Run the fixed-lag smoother over the log (causal solution in ``Solution.causal``)."""
    K, n_c = problem.K, problem.layout.dim
    final = SolutionCollector(K, n_c)
    causal = SolutionCollector(K, n_c)
    want_cov = problem.config.causal_covariances

    def read(k, out, with_cov=True):
        R, x = graph.state(k)
        c = graph.constants(k)
        sx, sc = graph.sx, graph.sc
        if with_cov:
            P = graph.covariance(state_key(k)) * np.outer(sx, sx)
            Pc = graph.covariance(const_key(int(problem.block[k]))) * np.outer(sc, sc)
        else:
            P, Pc = np.zeros((6, 6)), np.zeros((n_c, n_c))
        out.put(k, R, x, P, c, Pc)

    graph = FixedLagGraph(problem, lambda k: read(k, final))
    graph.run(lambda k: read(k, causal, want_cov))
    for k in sorted(graph.alive):
        read(k, final)
    return dataclasses.replace(
        final.solution(graph.weights),
        causal=causal.solution(graph.weights),
        rejected_outside_window=graph.rejected_outside_window,
    )
