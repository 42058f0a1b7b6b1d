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
boolean mask :attr:`FixedLagGraph.in_window`. The constants' timestamp is re-sent with every update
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

What is marginalised can no longer be relinearised, and the keys next to a marginalised
keyframe keep their linearisation point from then on (:meth:`IncrementalGraph.freeze_blanket`).
So before a group leaves, the window is relinearised with the full estimate until nothing
moves (:data:`LEAVE_RELINEARIZE_THRESHOLD`, :meth:`FixedLagGraph.before_update`), and camera
factors are weighed by the robust loss at the current estimate (to first order), not at
their linearisation point (:meth:`FixedLagGraph.camera_weight_shift`): from a 10 deg
initial-attitude prior the end was 1.4 batch sigma from batch, now within 0.3 but f_e
0.46-0.73 with a drawn camera latency (the blanket frozen while the window's attitude still
moves by degrees, docs/design.md §5).

Estimates and covariances are read at most once per key between two updates, the estimates of
the whole window at once (:meth:`FixedLagGraph.current`, also the latency regressor's drifts,
:meth:`FixedLagGraph.regressor_drift`), those of an update's keyframes or of a leaving group
together (:meth:`FixedLagGraph.read`).
"""

import dataclasses

import gtsam
import numpy as np

from diacube import so3
from diacube.graph.isam import IncrementalGraph, linear_isam2_params
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.problem import Problem
from diacube.graph.solution import Solution, SolutionCollector

LEAVE_GROUP_FRACTION = 0.5
"""Keyframes leave the window in groups spanning this fraction of the lag (module docstring)."""
LEAVE_RELINEARIZE_THRESHOLD = 0.03
"""Prior sigmas: before keyframes leave, the window is relinearised at this threshold until
nothing moves (:meth:`FixedLagGraph.before_update`); 0.01 (the final passes') cost 2.26
against 1.69 ms CPU per keyframe on 600 s survey and left f_e from the 10 deg prior no
closer to batch (60 s survey, 20 s lag: 0.32 against 0.25 batch sigma)."""


class FixedLagGraph(IncrementalGraph):
    """IncrementalFixedLagSmoother on linear factors relinearised by :mod:`diacube.graph.isam`, QR."""

    def __init__(self, problem: Problem, on_leave):
        super().__init__(problem)
        params = linear_isam2_params(find_unused_factor_slots=True)
        self.lag = problem.config.fixed_lag_s
        self.smoother = self.solver = gtsam.IncrementalFixedLagSmoother(self.lag, params)
        self.in_window = np.zeros(problem.K, dtype=bool)  # keyframes whose state is in the window
        self.first = 0  # no keyframe before this one is in the window
        self.on_leave = on_leave
        self.t = problem.intervals.t_kf_s
        self.group_s = LEAVE_GROUP_FRACTION * self.lag
        self.stamp = np.zeros(problem.K)  # smoother stamp of each keyframe's key
        self.newest = -1
        self._references: set[int] = set()  # references of this update's camera factors
        self._covariances: dict[int, np.ndarray] = {}
        self._partial: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._snapshot: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._sxx, self._scc = np.outer(self.sx, self.sx), np.outer(self.sc, self.sc)

    def add_camera(self, g, ms) -> None:
        cam = self.problem.camera
        self._references.update(int(i) for i in cam.i[ms] if self.available(int(i)))
        super().add_camera(g, ms)

    def stamp_at(self, k: int) -> float:
        """The smoother stamp of an update whose newest keyframe is ``k``."""
        return float(np.floor(self.t[k] / self.group_s) * self.group_s)

    def leaving(self, stamp_now: float) -> np.ndarray:
        """Keyframes in the window whose stamp is older than ``stamp_now - lag``."""
        span = slice(self.first, self.newest + 1)
        old = self.in_window[span] & (self.stamp[span] < stamp_now - self.lag)
        return self.first + np.flatnonzero(old)

    def before_update(self, k0: int, k1: int) -> None:
        """Before keyframes leave, converge the window (:meth:`IncrementalGraph.converge`):
        their marginal is then taken at the relinearised point, not at the point their
        factors were first linearised at (from a 10 deg initial-attitude prior, far away)."""
        if len(self.leaving(self.stamp_at(k1))):
            self.converge(k0, LEAVE_RELINEARIZE_THRESHOLD)

    def update(self, g, values, k, remove):
        stamp_now = self.stamp_at(k)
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
        self.in_window[new.start : new.stop] = True
        self.newest = k
        # The keys the smoother marginalises in this update (stamp < newest stamp - lag).
        leaving = self.leaving(stamp_now)
        if len(leaving):
            for j in leaving:
                self.freeze_blanket(int(j))
            self.on_leave(leaving)
            self.in_window[leaving] = False
            self.first += int(np.argmax(self.in_window[self.first : k + 1]))
        self._covariances.clear()
        self._snapshot = self._partial = None
        self.smoother.update(g, values, stamps, remove)
        return list(self.smoother.getISAM2Result().getNewFactorsIndices())

    def camera_weight_shift(self, ms: np.ndarray) -> list[np.ndarray]:
        """Robust weights at the current estimate (keyframes not in the graph yet: at their
        linearisation point), to first order from the factors' own rows
        (:meth:`diacube.graph.problem.Problem.camera_factors`). Weighed at the linearisation
        point instead, as iSAM2 does, the weights of the factors that are marginalised stay
        there for good, and the keys of marginalised keyframes keep their linearisation
        point, frozen: from a 10 deg initial-attitude prior, valid measurements became
        outliers (120 s survey: 212 of 1200 down-weighted, to 0.005, against 39 by batch,
        and 0.8 sigma from batch at the end)."""
        pb = self.problem
        row_c, z_c, row_x, z_x = self.current()

        def shift_x(k):
            return np.where((row_x[k] >= 0)[:, None], z_x[row_x[k]] - self.theta_x[k], 0.0)

        blocks = pb.block[pb.camera.j[ms]]
        at = row_c[blocks]
        shift_c = np.where((at >= 0)[:, None], z_c[at] - self.theta_c[blocks], 0.0)
        return [shift_x(pb.camera.i[ms]), shift_x(pb.camera.j[ms]), shift_c]

    def regressor_drift(self, ks: np.ndarray) -> np.ndarray:
        """As :meth:`IncrementalGraph.regressor_drift`, from the window's estimates read once
        per update (:meth:`current`, the same values) instead of key by key."""
        _, _, row_x, z_x = self.current()
        k = np.minimum(ks, max(self.newest, 0))
        z = np.where((row_x[k] >= 0)[:, None], z_x[row_x[k]], self.theta_x[k])
        return z[:, DRIFT] * self.sx[DRIFT]

    def estimates(self, full: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`IncrementalGraph.estimates`; the partial (wildfire) ones are read once
        between two updates (their back-substitution is the cost)."""
        if full:
            return super().estimates(full)
        if self._partial is None:
            self._partial = super().estimates(full)
        return self._partial

    def current(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Current estimates (graph units) of every keyframe and constants block in the
        window: ``(row of each block, z_c, row of each keyframe, z_x)``, rows -1 outside;
        the same values as :meth:`estimate` (linearisation point plus delta)."""
        if self._snapshot is None:
            blocks, z_c, ks, z_x = self.estimates(full=False)
            row_c = np.full(self.problem.n_blocks, -1)
            row_x = np.full(self.problem.K, -1)
            row_c[blocks] = np.arange(len(blocks))
            row_x[ks] = np.arange(len(ks))
            self._snapshot = row_c, z_c, row_x, z_x
        return self._snapshot

    def available(self, k: int) -> bool:
        return k > self.newest or bool(self.in_window[k])

    def covariance(self, key: int) -> np.ndarray:
        P = self._covariances.get(key)
        if P is None:
            P = self._covariances[key] = self.smoother.marginalCovariance(key)
        return P

    def read(self, ks: np.ndarray, out: SolutionCollector, with_cov: bool = True) -> None:
        """Put the current estimates (SI) and, ``with_cov``, marginal covariances of
        keyframes ``ks`` into ``out`` (zeros without)."""
        pb = self.problem
        row_c, z_c, row_x, z_x = self.current()
        blocks = pb.block[ks]
        x = z_x[row_x[ks]] * self.sx
        c = z_c[row_c[blocks]] * self.sc
        R = self.R_nom[ks] @ so3.exp(x[:, ATT])
        ck = [const_key(int(j)) for j in blocks]
        n, n_c = len(ks), pb.layout.dim
        P, P_c = np.zeros((n, STATE_DIM, STATE_DIM)), np.zeros((n, n_c, n_c))
        if with_cov:
            P = np.array([self.covariance(state_key(int(k))) for k in ks]) * self._sxx
            P_c = np.array([self.covariance(key) for key in ck]) * self._scc
        out.put(ks, R, x, P, c, P_c)


def solve_fixed_lag(problem: Problem) -> Solution:
    """Run the fixed-lag smoother over the log (causal solution in ``Solution.causal``)."""
    K, n_c = problem.K, problem.layout.dim
    final = SolutionCollector(K, n_c)
    causal = SolutionCollector(K, n_c)
    want_cov = problem.config.causal_covariances
    graph = FixedLagGraph(problem, lambda ks: graph.read(ks, final))
    graph.run(lambda ks: graph.read(ks, causal, want_cov))
    graph.read(np.flatnonzero(graph.in_window), final)
    return dataclasses.replace(
        final.solution(graph.weights),
        causal=causal.solution(graph.weights),
        rejected_outside_window=graph.rejected_outside_window,
    )
