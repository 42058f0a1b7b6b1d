"""iSAM2 smoother: incremental, one batch of keyframes per update (docs/design.md §5).

Each new keyframe's factors are linearised and enter ``gtsam.ISAM2`` as
``LinearContainerFactor``s of built-in ``JacobianFactor``s; GTSAM's own relinearisation is
disabled and done here instead, on those linear factors (what GTSAM's relinearisation does,
Kaess et al. 2012 §5): every variable has one linearisation point ``theta`` and every
factor on it is linearised there, so the linear system is one consistent linearisation
(the rotation about the Earth's spin axis keeps exactly its prior information, as in the
batch smoother). Before each update the variables whose estimate moved more than the
threshold ``relinearize_threshold`` (prior sigmas, any component; for a keyframe its
attitude: the drift enters the factors linearly up to the preintegration's first-order
correction; for a constants block ``p`` and ``f_e``: ``s_h`` and ``b_h`` enter linearly)
from ``theta`` get
``theta <- estimate``, and every factor on them that is not exactly linear (gyro, camera,
attitude prior) is linearised again (re-preintegrated at the new point) and replaces the
old one (``removeFactorIndices``). The constants' threshold is
:data:`CONSTANTS_THRESHOLD_RATIO` times larger (they enter nearly linearly), and iSAM2 checks
only the recent keyframes at each update, the whole graph each time it grew by
:data:`FULL_CHECK_FRACTION` and at every update while the old keyframes move beyond the
threshold (:meth:`Isam2Graph.candidates`): so the cost of an update does not grow with the
log through this check once the global attitude has settled (docs/design.md §5). At the end the same is repeated
with the full estimate and the threshold :data:`FINAL_RELINEARIZE_THRESHOLD` until nothing
moves (at most ``batch_max_iterations`` passes), so a large initial error converges to the
batch solution; a pass that replaces most factors starts a new ``gtsam.ISAM2`` from them
(:data:`REBUILD_FRACTION`). Factorisation is QR (the HRG-grade delta rows make
Cholesky ill-conditioned). The causal estimate and covariance of each keyframe are read
right after its update; the smoothed ones at the end (full back-substitution).
"""

import dataclasses
from abc import ABC, abstractmethod
from collections import defaultdict

import gtsam
import numpy as np

from diacube import so3
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.preintegration import PreintegrationCache
from diacube.graph.problem import Problem
from diacube.graph.solution import Solution, SolutionCollector

CONSTANTS_THRESHOLD_RATIO = 3.0
"""During the run a constants block is relinearised when its ``p`` or ``f_e`` moved more than
this many times ``relinearize_threshold`` (the final passes use one threshold for all). Both
enter their factors almost linearly: ``p`` through the preintegration's first-order correction
``u = J_p dp`` (second-order remainder ``|u|^2 / 2``: 0.05 rad per interval and a prior sigma
of 5000 ppm give 3e-8 rad against a 1e-5 rad gyro sigma), ``f_e`` through
``F^-1 = 1 / (1 + f_e)`` (remainder ``|Log D| df^2``). At the attitude threshold the tied
blocks (``const_link_sigma_rel``) crossed it together and every factor of the log was
linearised again: stare 600 s, 440 of ~500 factors per update replaced from 2 minutes on."""
RECENT_CHECK_S = 20.0
"""iSAM2 checks the keyframes of the last this many seconds (and every camera reference of
the last update, and the constants blocks) for relinearisation at every update; the whole
graph only when it grew by :data:`FULL_CHECK_FRACTION` since the last whole check. Reading
every estimate is O(log length) per update (GTSAM copies its whole delta), the recent ones
O(1); what the whole checks find is the slow, global motion (the attitude of old keyframes
following the constants), which the final passes converge in any case."""
FULL_CHECK_FRACTION = 0.1
"""Whole-graph relinearisation check once the number of keyframes grew by this fraction
since the last one (amortised O(1) per keyframe, :data:`RECENT_CHECK_S`)."""
REBUILD_FRACTION = 0.5
"""An update replacing more than this fraction of iSAM2's factors (the final passes replace
nearly all) starts a new ``gtsam.ISAM2`` from the factors instead: one batch elimination
(survey 1200 s, 36,000 factors: 0.9 s) instead of removing and re-eliminating them
incrementally (2.0 s per pass)."""
FINAL_RELINEARIZE_THRESHOLD = 0.01
"""Threshold of the final relinearisation passes, prior sigmas: the run's threshold keeps
the per-update cost low; the end of the log is where the smoothed estimate must match the
batch solution (with a 1 deg attitude prior, 120 s survey: the run's 0.3 alone left the
scale factors 0.25 sigma from batch, 0.03 leaves 0.07 sigma in two passes, 0.01 0.003 sigma
in six; with the 10 deg prior on 60 s survey, 0.03 left f_e 0.26 batch sigma from batch,
whose f_e sigma is 1.2 % of its prior, 0.01 leaves 0.08)."""


def linear_isam2_params(find_unused_factor_slots: bool) -> gtsam.ISAM2Params:
    """ISAM2 parameters for exactly linear factors: no relinearisation, QR factorisation
    (Cholesky fails on the badly conditioned high-grade secondary gyro rows)."""
    params = gtsam.ISAM2Params()
    params.enableRelinearization = False
    params.setFactorization("QR")
    params.evaluateNonlinearError = False
    params.findUnusedFactorSlots = find_unused_factor_slots
    return params


class IncrementalGraph(ABC):
    """Incremental machinery of the iSAM2 smoother.

    Holds the nominal attitudes, the linearisation point ``theta`` of every variable (graph
    units) and which factor sits at which graph index, and adds the keyframes
    (:meth:`run`); a subclass implements the abstract methods: how the graph is updated
    (returning the ``ISAM2Result`` of the factors it was given) and which marginals it
    keeps, and sets ``solver`` (the ``gtsam.ISAM2`` estimates are read from).
    """

    solver: gtsam.ISAM2

    def __init__(self, problem: Problem):
        self.problem = problem
        self.R_nom = np.empty((problem.K, 3, 3))
        self.sx, self.sc = problem.scale_x, problem.scale_c
        self.weights = np.ones(len(problem.camera.i))
        self.robust = np.ones(len(problem.camera.i), dtype=bool)
        self.camera_added = 0
        self.theta_x = np.full((problem.K, STATE_DIM), np.nan)
        self.theta_c = np.full((problem.n_blocks, problem.layout.dim), np.nan)
        self.inserted_x = np.full((problem.K, STATE_DIM), np.nan)
        self.inserted_c = np.full((problem.n_blocks, problem.layout.dim), np.nan)
        self.index_of: dict[tuple[str, int], int] = {}
        self.by_key: dict[int, set[tuple[str, int]]] = defaultdict(set)
        self.pre = PreintegrationCache(problem)
        self.relinearized = 0
        self._pending: list[tuple[str, int] | None] = []
        self._points: dict[int, np.ndarray] = {}  # linearisation points of the pending factors

    @abstractmethod
    def update(
        self, g: gtsam.NonlinearFactorGraph, values: gtsam.Values, k: int, remove: list[int]
    ) -> list[int]:
        """Add the factors ``g`` and new variables ``values`` of keyframes up to ``k``,
        removing the factors at graph indices ``remove``; the graph indices of ``g``'s
        factors."""

    @abstractmethod
    def covariance(self, key: int) -> np.ndarray:
        """Current marginal covariance of variable ``key``, graph units."""

    def estimate(self, key: int) -> np.ndarray:
        """Current estimate of variable ``key``, graph units."""
        return self.solver.calculateEstimateVector(key)

    def linearization_point(self) -> gtsam.Values:
        """The values the variables in the graph were inserted at (iSAM2's own theta)."""
        return self.solver.getLinearizationPoint()

    def delta(self) -> gtsam.VectorValues:
        """iSAM2's current delta from :meth:`linearization_point` (wildfire-updated)."""
        return self.solver.getDelta()

    def full_estimate(self) -> gtsam.Values:
        """The fully back-substituted estimate of every variable in the graph."""
        return self.solver.calculateEstimate()

    def state(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Current ``R_nb`` and ``x_k`` (SI) of keyframe k."""
        z = self.estimate(state_key(k))
        x = z * self.sx
        return self.R_nom[k] @ so3.exp(x[ATT]), x

    def constants(self, k: int) -> np.ndarray:
        """Current constants (SI) of keyframe k's block."""
        return self.estimate(const_key(int(self.problem.block[k]))) * self.sc

    def lin_state(self, ks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``R_nb``, ``x`` (SI) and ``Jr(dtheta)`` of keyframes ``ks`` (an index or an array)
        at their linearisation points."""
        x = self.theta_x[ks] * self.sx
        return self.R_nom[ks] @ so3.exp(x[..., ATT]), x, so3.right_jacobian(x[..., ATT])

    def insert(self, values: gtsam.Values, key: int, z: np.ndarray) -> None:
        """A new variable, linearised where it is inserted."""
        values.insert(key, z)
        kind, index = _split_key(key)
        theta, inserted = (
            (self.theta_x, self.inserted_x) if kind == "x" else (self.theta_c, self.inserted_c)
        )
        theta[index] = inserted[index] = z

    def add(self, g, factor, points: dict[int, np.ndarray], record=None) -> None:
        """Add ``factor`` (linearised at ``points``) to the linear graph ``g``; ``record``
        (kind, id) names a factor that is not exactly linear, to be relinearised when one of
        its keys moves. Every point is the key's ``theta`` (:meth:`submit` wraps them)."""
        g.add(factor)
        self._points.update(points)
        self._pending.append(record)
        if record is not None:
            for key in points:
                self.by_key[key].add(record)

    def submit(self, g: gtsam.GaussianFactorGraph, values: gtsam.Values, k: int, remove) -> None:
        """Update with the factors of ``g``, each wrapped in a ``LinearContainerFactor`` at
        its linearisation point (the whole graph in one call), and remember their graph
        indices (:meth:`commit`)."""
        theta = gtsam.Values()
        for key, z in self._points.items():
            theta.insert(key, z)
        self._points = {}
        nonlinear = gtsam.LinearContainerFactor.ConvertLinearGraph(g, theta)
        self.commit(self.update(nonlinear, values, k, remove))

    def commit(self, indices: list[int]) -> None:
        """Remember the graph index of each factor of the last update."""
        for record, index in zip(self._pending, indices, strict=True):
            if record is not None:
                self.index_of[record] = int(index)
        self._pending = []

    def estimates(self, full: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Indices and estimates (graph units) of the variables in the graph:
        ``(blocks, z_c, keyframes, z_x)``; ``full``: back-substituted, else the linearisation
        point plus iSAM2's current (partially updated, wildfire) delta."""
        keys = np.array(list(self.linearization_point().keys()), dtype=np.uint64)
        is_c = (keys >> np.uint64(56)) == np.uint64(ord("c"))
        index = (keys & np.uint64((1 << 56) - 1)).astype(np.int64)
        blocks, ks = index[is_c], index[~is_c]
        n_c = self.problem.layout.dim
        if full:
            est = self.full_estimate()
            z_c = np.array([est.atVector(const_key(int(j))) for j in blocks]).reshape(-1, n_c)
            z_x = np.array([est.atVector(state_key(int(k))) for k in ks]).reshape(-1, STATE_DIM)
            return blocks, z_c, ks, z_x
        delta = self.delta().vector()
        z_c = delta[: len(blocks) * n_c].reshape(-1, n_c) + self.inserted_c[blocks]
        z_x = delta[len(blocks) * n_c :].reshape(-1, STATE_DIM) + self.inserted_x[ks]
        return blocks, z_c, ks, z_x

    def relinearize(self, g, full: bool = False) -> list[int]:
        """Move the linearisation point of every variable whose estimate left it by more than
        the threshold, add the factors on those variables linearised again to ``g`` and
        return the graph indices of the factors they replace (module docstring); ``full``:
        with the full estimate and :data:`FINAL_RELINEARIZE_THRESHOLD`."""
        pb = self.problem
        cfg = pb.config
        thr = cfg.relinearize_threshold
        if full:
            thr = min(thr, FINAL_RELINEARIZE_THRESHOLD)
        thr_c = thr if full else CONSTANTS_THRESHOLD_RATIO * thr
        blocks, z_c, ks, z_x = self.estimates(full) if full else self.candidates()
        nonlinear = self.nonlinear_constants
        moved_c = np.max(np.abs(z_c - self.theta_c[blocks])[:, nonlinear], axis=1) > thr_c
        moved_x = np.max(np.abs(z_x - self.theta_x[ks])[:, ATT], axis=1) > thr
        if not (moved_c.any() or moved_x.any()):
            return []
        self.theta_c[blocks[moved_c]] = z_c[moved_c]
        self.theta_x[ks[moved_x]] = z_x[moved_x]
        records: set[tuple[str, int]] = set()
        moved = [const_key(int(j)) for j in blocks[moved_c]]
        moved += [state_key(int(k)) for k in ks[moved_x]]
        for key in moved:
            records |= self.by_key[key]
        remove = []
        kept: dict[str, list[int]] = defaultdict(list)
        for record in records:
            remove.append(self.index_of.pop(record))
            kept[record[0]].append(record[1])
        self.relinearized += len(remove)
        if kept["prior"]:
            self.add_prior(g)
        gyro = np.array(sorted(kept["gyro"]), dtype=int)
        estimate_x = None
        if len(gyro):
            estimate_x = self.theta_x.copy()
            if not np.isin(np.union1d(gyro, gyro + 1), ks).all():  # e.g. a whole block moved
                _, _, ks, z_x = self.estimates(full)
            estimate_x[ks] = z_x
        self.add_gyro(g, gyro, estimate_x)
        self.add_camera_at_theta(g, np.array(sorted(kept["camera"]), dtype=int))
        return remove

    def candidates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The variables checked for relinearisation between updates, as
        :meth:`estimates`: every variable in the graph (its partial estimate)."""
        return self.estimates(full=False)

    @property
    def nonlinear_constants(self) -> np.ndarray:
        """Constants the factors depend on nonlinearly: the primaries' ``p`` (through the
        preintegration) and ``f_e`` (camera); ``s_h``, ``b_h`` enter the delta rows linearly."""
        lay = self.problem.layout
        cols = list(lay.p_active)
        if lay.focal:
            cols.append(lay.f_e)
        return np.array(cols, dtype=int)

    def record_keys(self, record: tuple[str, int]) -> tuple[int, ...]:
        """Graph keys of a relinearisable factor."""
        kind, n = record
        pb = self.problem
        if kind == "prior":
            return (state_key(0),)
        if kind == "gyro":
            return state_key(n), state_key(n + 1), const_key(int(pb.block[n]))
        i, j = int(pb.camera.i[n]), int(pb.camera.j[n])
        return state_key(i), state_key(j), const_key(int(pb.block[j]))

    def add_prior(self, g) -> None:
        """Attitude/drift prior on x_0 at its linearisation point (the constants' prior is
        exactly linear and added once)."""
        pb = self.problem
        R_0, x_0, Jr_0 = self.lin_state(0)
        f_x, _ = pb.prior_factors(R_0, x_0, self.theta_c[0] * self.sc, Jr_0)
        self.add(g, f_x, {state_key(0): self.theta_x[0]}, ("prior", 0))

    def add_gyro(self, g, ks: np.ndarray, estimate_x: np.ndarray | None = None) -> None:
        """Gyro factors of intervals ``ks`` at the linearisation points of their keys (runs
        of consecutive intervals of one constants block at once, :class:`PreintegrationCache`).

        ``estimate_x`` (K, 6), graph units: the current state estimates, at which the
        p-regressor of the measurement-space rows is evaluated
        (:meth:`diacube.graph.problem.Problem.gyro_factors`). It is the rotation between the
        two keyframes, and their linearisation points need not agree on it: a neighbour that
        moved less than the threshold (or a frozen one) keeps an older point,
        off by up to the threshold, against a rotation of ~1e-5 rad per interval on a
        staring carrier (fixed-lag, stare 90 s, 12 seeds: s sigma 4533 ppm against a
        4999 ppm bound, s ANEES 5.5, with the regressor at the linearisation points)."""
        if len(ks) == 0:
            return
        pb = self.problem
        lay, block = pb.layout, pb.block
        cut = np.flatnonzero((np.diff(ks) != 1) | (np.diff(block[ks]) != 0)) + 1
        for run in np.split(ks, cut):
            k0, k1 = int(run[0]), int(run[-1]) + 1
            j = int(block[k0])
            z_c = self.theta_c[j]
            c = z_c * self.sc
            p = lay.p_of(c)
            R, X, Jr = self.lin_state(np.arange(k0, k1 + 1))
            b = X[:-1, DRIFT]
            pre, p_pre, b_pre = self.pre.get(run, p, b)
            C = np.repeat(c[None], len(run), axis=0)
            R_reg = None
            if estimate_x is not None:
                z = estimate_x[k0 : k1 + 1, ATT] * self.sx[ATT]
                R_est = self.R_nom[k0 : k1 + 1] @ so3.exp(z)
                R_reg = (R_est[:-1], R_est[1:])
            factors = pb.gyro_factors(
                run, pre, p_pre, b_pre, R[:-1], R[1:], X[:-1], C, Jr[:-1], Jr[1:], R_reg
            )
            for k, f in zip(run, factors, strict=True):
                points = {
                    state_key(int(k)): self.theta_x[k],
                    state_key(int(k) + 1): self.theta_x[k + 1],
                    const_key(j): z_c,
                }
                self.add(g, f, points, ("gyro", int(k)))

    def regressor_drift(self, ks: np.ndarray) -> np.ndarray:
        """Current drift estimates (n, 3), rad/s, of keyframes ``ks`` for the camera rows'
        latency regressor (:meth:`diacube.graph.problem.Problem.camera_factors`); a keyframe
        not in the graph yet takes the newest one's. A linearisation point's drift is where
        the keyframe was inserted: only the attitudes and the nonlinear constants move it
        (:meth:`relinearize`). On the EuRoC static start (drift 0.08 rad/s), tau_c with
        the linearisation points' drifts: -0.50 ms, with the estimates -0.58 ms, batch
        -0.58 ms."""
        unique, inverse = np.unique(np.minimum(ks, max(self.newest, 0)), return_inverse=True)
        drifts = [self.estimate(state_key(int(k)))[DRIFT] * self.sx[DRIFT] for k in unique]
        return np.reshape(drifts, (len(unique), 3))[inverse]

    def add_camera_at_theta(self, g, ms: np.ndarray) -> None:
        """Camera factors of measurements ``ms`` at the linearisation points of their keys,
        each with the robust weighting it was added with."""
        pb, cam = self.problem, self.problem.camera
        for robust in (False, True):
            sel = ms[self.robust[ms] == robust]
            if len(sel) == 0:
                continue
            R_i, _, Jr_i = self.lin_state(cam.i[sel])
            R_j, _, Jr_j = self.lin_state(cam.j[sel])
            blocks = pb.block[cam.j[sel]]
            factors, w = pb.camera_factors(
                sel,
                R_i,
                R_j,
                self.theta_c[blocks] * self.sc,
                Jr_i,
                Jr_j,
                (self.regressor_drift(cam.i[sel]), self.regressor_drift(cam.j[sel])),
                robust=robust,
            )
            self.weights[sel] = w
            for f, m, jb in zip(factors, sel, blocks, strict=True):
                i, j = int(cam.i[m]), int(cam.j[m])
                points = {
                    state_key(i): self.theta_x[i],
                    state_key(j): self.theta_x[j],
                    const_key(int(jb)): self.theta_c[jb],
                }
                self.add(g, f, points, ("camera", int(m)))

    def run(self, on_update=None) -> None:
        """Add the keyframes in batches of ``isam2_update_keyframes``; after each update
        ``on_update(ks)`` with the keyframes it added (an index array).

        Each batch first relinearises what moved (:meth:`relinearize`); its keyframes are
        then linearised at the point of its first keyframe, the new attitudes predicted
        by the preintegrated gyro (dead reckoning from that point). At the end the
        relinearisation is repeated with the full estimate until nothing moves.
        """
        pb = self.problem
        K, chunk = pb.K, max(1, pb.config.isam2_update_keyframes)
        cam, lay, block = pb.camera, pb.layout, pb.block
        sx, sc = self.sx, self.sc
        self.R_nom[0] = pb.R_prior
        g = gtsam.GaussianFactorGraph()
        values = gtsam.Values()
        self.insert(values, state_key(0), np.zeros(STATE_DIM))
        self.insert(values, const_key(0), np.zeros(lay.dim))
        _, f_c = pb.prior_factors(pb.R_prior, np.zeros(STATE_DIM), np.zeros(lay.dim), np.eye(3))
        self.add(g, f_c, {const_key(0): self.theta_c[0]})
        self.add_prior(g)
        self.submit(g, values, 0, [])
        if on_update:
            on_update(np.arange(1))
        m_next = 0
        for k0 in range(0, K - 1, chunk):
            k1 = min(k0 + chunk, K - 1)
            ks = np.arange(k0, k1)
            n = len(ks)
            g = gtsam.GaussianFactorGraph()
            remove = self.relinearize(g)
            R_0, x_0, _ = self.lin_state(k0)
            z_c = self.theta_c[block[k0]]
            c = z_c * sc
            b_0 = np.repeat(x_0[None, DRIFT], n, axis=0)
            pre = self.pre.preintegrate(k0, k1, lay.p_of(c), b_0)
            E_t = np.swapaxes(pb.earth_rotation(pre.dT), 1, 2)
            R = R_0
            values = gtsam.Values()
            for i, k in enumerate(range(k0 + 1, k1 + 1)):
                R = E_t[i] @ R @ pre.dR[i]
                self.R_nom[k] = R
                z = np.zeros(STATE_DIM)
                z[DRIFT] = x_0[DRIFT] / sx[DRIFT]
                self.insert(values, state_key(k), z)
                if block[k] != block[k - 1]:
                    ck, ck1 = const_key(int(block[k - 1])), const_key(int(block[k]))
                    self.insert(values, ck1, z_c)
                    (fc,) = pb.const_link_factors(np.array([block[k - 1]]), c[None], c[None])
                    self.add(g, fc, {ck: z_c, ck1: z_c})
            self.add_gyro(g, ks)
            links = pb.link_factors(ks, self.theta_x[ks] * sx, self.theta_x[ks + 1] * sx)
            for k, fl in zip(ks, links, strict=True):
                points = {
                    state_key(int(k)): self.theta_x[k],
                    state_key(int(k) + 1): self.theta_x[k + 1],
                }
                self.add(g, fl, points)
            m_end = m_next
            while m_end < len(cam.j) and cam.j[m_end] <= k1:
                m_end += 1
            if m_end > m_next:
                self.add_camera(g, np.arange(m_next, m_end))
                m_next = m_end
            self.submit(g, values, k1, remove)
            if on_update:
                on_update(np.arange(k0 + 1, k1 + 1))
        self.converge(K - 1)

    def converge(self, k: int) -> None:
        """Relinearise with the full estimate (at :data:`FINAL_RELINEARIZE_THRESHOLD`) and
        update until nothing moves, at most ``batch_max_iterations`` passes; ``k`` is the
        newest keyframe in the graph."""
        for _ in range(self.problem.config.batch_max_iterations):
            g = gtsam.GaussianFactorGraph()
            remove = self.relinearize(g, full=True)
            if not remove:
                break
            self.submit(g, gtsam.Values(), k, remove)

    def add_camera(self, g, ms) -> None:
        """New camera factors (test keyframes in this batch); the first
        ``robust_warmup_measurements`` get unit weight."""
        pb = self.problem
        self.robust[ms] = self.camera_added >= pb.config.robust_warmup_measurements
        self.camera_added += len(ms)
        self.add_camera_at_theta(g, ms)


def _split_key(key: int) -> tuple[str, int]:
    return chr(key >> 56), key & ((1 << 56) - 1)


class Isam2Graph(IncrementalGraph):
    """iSAM2 with exactly linear factors (no relinearisation), QR factorisation."""

    def __init__(self, problem: Problem):
        super().__init__(problem)
        params = linear_isam2_params(find_unused_factor_slots=False)
        gauss = gtsam.ISAM2GaussNewtonParams()
        gauss.setWildfireThreshold(problem.config.isam2_wildfire_threshold)
        params.setOptimizationParams(gauss)
        self.params = params
        self.isam = self.solver = gtsam.ISAM2(params)
        self.newest = -1
        self.n_factors = 0  # factors in the graph
        self._covariances: dict[int, np.ndarray] = {}  # read since the last update
        self.checked_all_at = 0  # keyframes in the graph at the last whole check
        self.global_motion = False  # the last whole check found old keyframes beyond it
        self._references: np.ndarray = np.zeros(0, dtype=int)
        t = problem.intervals.t_kf_s
        self._recent_from = np.searchsorted(t, t - RECENT_CHECK_S)  # first recent keyframe

    def update(self, g, values, k, remove):
        self.newest = k
        self._covariances.clear()
        self.n_factors += g.size() - len(remove)
        if len(remove) > REBUILD_FRACTION * self.n_factors:
            return self.rebuild(g, values, remove)
        return list(self.isam.update(g, values, remove).getNewFactorsIndices())

    def rebuild(self, g, values, remove) -> list[int]:
        """A new ``gtsam.ISAM2`` on the factors kept and those of ``g`` (one batch
        elimination, :data:`REBUILD_FRACTION`); every recorded graph index is renumbered."""
        old = self.isam.getFactorsUnsafe()
        removed = set(map(int, remove))
        kept = [i for i in range(old.size()) if old.exists(i) and i not in removed]
        renumber = {i: n for n, i in enumerate(kept)}
        self.index_of = {record: renumber[i] for record, i in self.index_of.items()}
        graph = gtsam.NonlinearFactorGraph()
        for i in kept:
            graph.add(old.at(i))
        n_kept = graph.size()
        graph.push_back(g)
        theta = self.isam.getLinearizationPoint()
        theta.insert(values)
        self.isam = self.solver = gtsam.ISAM2(self.params)
        self.isam.update(graph, theta)
        return list(range(n_kept, n_kept + g.size()))

    def add_camera(self, g, ms) -> None:
        self._references = np.unique(self.problem.camera.i[ms]) if len(ms) else self._references
        super().add_camera(g, ms)

    def candidates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The keyframes of the last :data:`RECENT_CHECK_S` before the newest, the camera
        references of the last update and their constants blocks (read key by key); every
        variable once the graph grew by :data:`FULL_CHECK_FRACTION` since the last time,
        and again at every update while the last whole check found a keyframe older than
        the recent ones beyond the threshold (``global_motion``: the old attitudes are
        following a global rotation, and relinearising the recent ones alone puts one
        chain at two points, docs/estimator_consistency.md §24)."""
        n = self.newest + 1
        if self.global_motion or n >= (1.0 + FULL_CHECK_FRACTION) * self.checked_all_at:
            self.checked_all_at = n
            blocks, z_c, ks, z_x = self.estimates(full=False)
            old = ks < self._recent_from[self.newest]
            moved = np.abs(z_x[old][:, ATT] - self.theta_x[ks[old]][:, ATT])
            thr = self.problem.config.relinearize_threshold
            self.global_motion = bool(moved.size) and bool(moved.max() > thr)
            return blocks, z_c, ks, z_x
        ks = np.union1d(np.arange(self._recent_from[self.newest], n), self._references)
        blocks = np.unique(self.problem.block[ks])
        z_c = np.array([self.estimate(const_key(int(j))) for j in blocks])
        z_x = np.array([self.estimate(state_key(int(k))) for k in ks])
        return blocks, z_c.reshape(len(blocks), -1), ks, z_x.reshape(len(ks), STATE_DIM)

    def covariance(self, key: int) -> np.ndarray:
        """Read once per key between two updates (an update's keyframes share a block)."""
        P = self._covariances.get(key)
        if P is None:
            P = self._covariances[key] = self.isam.marginalCovariance(key)
        return P


def solve_isam2(problem: Problem) -> Solution:
    """Run iSAM2 over the log; the causal solution is in ``Solution.causal``."""
    graph = Isam2Graph(problem)
    K, n_c = problem.K, problem.layout.dim
    sx, sc = graph.sx, graph.sc
    causal = SolutionCollector(K, n_c)
    want_cov = problem.config.causal_covariances

    def on_update(ks):
        for k in map(int, ks):
            R, x = graph.state(k)
            c = graph.constants(k)
            ck = const_key(int(problem.block[k]))
            P = graph.covariance(state_key(k)) * np.outer(sx, sx) if want_cov else np.zeros((6, 6))
            Pc = graph.covariance(ck) * np.outer(sc, sc) if want_cov else np.zeros((n_c, n_c))
            causal.put(k, R, x, P, c, Pc)

    graph.run(on_update)
    best = graph.isam.calculateBestEstimate()
    final = SolutionCollector(K, n_c)
    P_c = {}
    for k in range(K - 1, -1, -1):
        x = best.atVector(state_key(k)) * sx
        R = graph.R_nom[k] @ so3.exp(x[ATT])
        P = graph.covariance(state_key(k)) * np.outer(sx, sx)
        j = int(problem.block[k])
        if j not in P_c:
            P_c[j] = graph.covariance(const_key(j)) * np.outer(sc, sc)
        final.put(k, R, x, P, best.atVector(const_key(j)) * sc, P_c[j])
    return dataclasses.replace(final.solution(graph.weights), causal=causal.solution(graph.weights))
