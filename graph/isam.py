"""iSAM2 smoother: incremental, one keyframe per update (docs/design.md §5).

Each new keyframe's factors are linearised at the current estimate (the new attitude
predicted by the gyro factor) and enter ``gtsam.ISAM2`` as ``LinearContainerFactor``s of
built-in ``JacobianFactor``s: every factor is exactly linear in the graph variables, so
iSAM2's relinearisation has nothing to do and is disabled (the 10-64 ppm left by the
default relinearisation thresholds in docs/design.md §5 does not arise); what remains is the
linearisation point each factor got when it was added, which the causal estimate makes
close. Factorisation is QR (the HRG-grade delta rows make Cholesky ill-conditioned).
The causal estimate and covariance of each keyframe are read right after its update;
the smoothed ones at the end (full back-substitution).
"""

import dataclasses
from abc import ABC, abstractmethod

import gtsam
import numpy as np

from diacube import so3
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.problem import Problem
from diacube.graph.solution import Solution, SolutionCollector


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
    """Shared incremental machinery of the iSAM2 and fixed-lag smoothers.

    Holds the nominal attitudes and adds the keyframes (:meth:`run`); a subclass implements
    the four abstract methods: how the graph is updated and how estimates are read.
    """

    def __init__(self, problem: Problem):
        self.problem = problem
        self.R_nom = np.empty((problem.K, 3, 3))
        self.sx, self.sc = problem.scale_x, problem.scale_c
        self.weights = np.ones(len(problem.camera.i))
        self.camera_added = 0
        self.rejected_outside_window = 0

    @abstractmethod
    def update(self, g: gtsam.NonlinearFactorGraph, values: gtsam.Values, k: int) -> None:
        """Add the factors ``g`` and new variables ``values`` of keyframes up to ``k``."""

    @abstractmethod
    def estimate(self, key: int) -> np.ndarray:
        """Current estimate of variable ``key``, graph units."""

    @abstractmethod
    def available(self, k: int) -> bool:
        """Whether keyframe ``k``'s state is still in the graph (a camera reference may use it)."""

    @abstractmethod
    def covariance(self, key: int) -> np.ndarray:
        """Current marginal covariance of variable ``key``, graph units."""

    def state(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Current ``R_nb`` and ``x_k`` (SI) of keyframe k."""
        z = self.estimate(state_key(k))
        x = z * self.sx
        return self.R_nom[k] @ so3.exp(x[ATT]), x

    def constants(self, k: int) -> np.ndarray:
        """Current constants (SI) of keyframe k's block."""
        return self.estimate(const_key(int(self.problem.block[k]))) * self.sc

    def lcf(self, factor: gtsam.JacobianFactor, points: dict[int, np.ndarray]):
        values = gtsam.Values()
        for key, z in points.items():
            values.insert(key, z)
        return gtsam.LinearContainerFactor(factor, values)

    def run(self, on_keyframe=None) -> None:
        """Add the keyframes in batches of ``isam2_update_keyframes``; ``on_keyframe(k)`` after.

        Each batch is linearised at the estimate of its first keyframe, the new attitudes
        predicted by the preintegrated gyro (dead reckoning from that estimate).
        """
        pb = self.problem
        K, chunk = pb.K, max(1, pb.config.isam2_update_keyframes)
        cam, lay, block = pb.camera, pb.layout, pb.block
        sx, sc = self.sx, self.sc
        c = np.zeros(lay.dim)
        x0 = np.zeros(STATE_DIM)
        self.R_nom[0] = pb.R_prior
        g = gtsam.NonlinearFactorGraph()
        f_x, f_c = pb.prior_factors(pb.R_prior, x0, c, np.eye(3))
        g.add(self.lcf(f_x, {state_key(0): x0 / sx}))
        g.add(self.lcf(f_c, {const_key(0): c / sc}))
        values = gtsam.Values()
        values.insert(state_key(0), x0 / sx)
        values.insert(const_key(0), c / sc)
        self.update(g, values, 0)
        if on_keyframe:
            on_keyframe(0)
        m_next = 0
        for k0 in range(0, K - 1, chunk):
            k1 = min(k0 + chunk, K - 1)
            ks = np.arange(k0, k1)
            n = len(ks)
            R_0, x_0 = self.state(k0)
            c = self.constants(k0)
            z_c = c / sc
            p_pre = lay.p_of(c)
            b_pre = np.repeat(x_0[None, DRIFT], n, axis=0)
            pre = pb.preintegrate(k0, k1, p_pre, b_pre)
            E_t = np.swapaxes(pb.earth_rotation(pre.dT), 1, 2)
            R = np.empty((n + 1, 3, 3))
            R[0] = R_0
            for i in range(n):
                R[i + 1] = E_t[i] @ R[i] @ pre.dR[i]
            self.R_nom[k0 + 1 : k1 + 1] = R[1:]
            X = np.zeros((n + 1, STATE_DIM))
            X[0] = x_0
            X[1:, DRIFT] = x_0[DRIFT]
            Z = X / sx
            Jr = np.repeat(np.eye(3)[None], n + 1, axis=0)
            Jr[0] = so3.right_jacobian(x_0[ATT])
            g = gtsam.NonlinearFactorGraph()
            values = gtsam.Values()
            for k in range(k0 + 1, k1 + 1):
                values.insert(state_key(k), Z[k - k0])
                if block[k] != block[k - 1]:
                    ck, ck1 = const_key(int(block[k - 1])), const_key(int(block[k]))
                    (fc,) = pb.const_link_factors(np.array([block[k - 1]]), c[None], c[None])
                    g.add(self.lcf(fc, {ck: z_c, ck1: z_c}))
                    values.insert(ck1, z_c)
            C = np.repeat(c[None], n, axis=0)
            gyro = pb.gyro_factors(ks, pre, p_pre, b_pre, R[:-1], R[1:], X[:-1], C, Jr[:-1], Jr[1:])
            links = pb.link_factors(ks, X[:-1], X[1:])
            for i, (fg, fl) in enumerate(zip(gyro, links, strict=True)):
                k = k0 + i
                a, b = state_key(k), state_key(k + 1)
                g.add(self.lcf(fg, {a: Z[i], b: Z[i + 1], const_key(int(block[k])): z_c}))
                g.add(self.lcf(fl, {a: Z[i], b: Z[i + 1]}))
            m_end = m_next
            while m_end < len(cam.j) and cam.j[m_end] <= k1:
                m_end += 1
            if m_end > m_next:
                self.add_camera(g, np.arange(m_next, m_end), k0, R, X, Jr, c)
                m_next = m_end
            self.update(g, values, k1)
            if on_keyframe:
                for k in range(k0 + 1, k1 + 1):
                    on_keyframe(k)

    def add_camera(self, g, ms, k0, R, X, Jr, c) -> None:
        """Camera factors with test keyframes in this batch (``R, X, Jr`` from ``k0`` on)."""
        pb, cam, sx = self.problem, self.problem.camera, self.sx
        keep = []
        for m in ms:
            if self.available(int(cam.i[m])):
                keep.append(m)
            else:
                self.rejected_outside_window += 1
        if not keep:
            return
        ms = np.array(keep)
        n = len(ms)
        R_i, X_i, Jr_i = np.empty((n, 3, 3)), np.empty((n, STATE_DIM)), np.empty((n, 3, 3))
        for a, m in enumerate(ms):
            i = int(cam.i[m])
            if i >= k0:
                R_i[a], X_i[a], Jr_i[a] = R[i - k0], X[i - k0], Jr[i - k0]
            else:
                R_i[a], X_i[a] = self.state(i)
                Jr_i[a] = so3.right_jacobian(X_i[a, ATT])
        jl = cam.j[ms] - k0
        robust = self.camera_added >= pb.config.robust_warmup_measurements
        factors, w = pb.camera_factors(
            ms, R_i, R[jl], np.repeat(c[None], n, axis=0), Jr_i, Jr[jl], robust=robust
        )
        self.weights[ms] = w
        self.camera_added += n
        z_c = c / self.sc
        for a, (f, m) in enumerate(zip(factors, ms, strict=True)):
            i, j = int(cam.i[m]), int(cam.j[m])
            points = {state_key(i): X_i[a] / sx, state_key(j): X[j - k0] / sx}
            points[const_key(int(pb.block[j]))] = z_c
            g.add(self.lcf(f, points))


class Isam2Graph(IncrementalGraph):
    """iSAM2 with exactly linear factors (no relinearisation), QR factorisation."""

    def __init__(self, problem: Problem):
        super().__init__(problem)
        params = linear_isam2_params(find_unused_factor_slots=False)
        gauss = gtsam.ISAM2GaussNewtonParams()
        gauss.setWildfireThreshold(problem.config.isam2_wildfire_threshold)
        params.setOptimizationParams(gauss)
        self.isam = gtsam.ISAM2(params)

    def update(self, g, values, k) -> None:
        self.isam.update(g, values)

    def estimate(self, key: int) -> np.ndarray:
        return self.isam.calculateEstimateVector(key)

    def available(self, k: int) -> bool:
        return True

    def covariance(self, key: int) -> np.ndarray:
        return self.isam.marginalCovariance(key)


def solve_isam2(problem: Problem) -> Solution:
    """Run iSAM2 over the log; the causal solution is in ``Solution.causal``."""
    graph = Isam2Graph(problem)
    K, n_c = problem.K, problem.layout.dim
    sx, sc = graph.sx, graph.sc
    causal = SolutionCollector(K, n_c)
    want_cov = problem.config.causal_covariances

    def on_keyframe(k):
        R, x = graph.state(k)
        c = graph.constants(k)
        ck = const_key(int(problem.block[k]))
        P = graph.covariance(state_key(k)) * np.outer(sx, sx) if want_cov else np.zeros((6, 6))
        Pc = graph.covariance(ck) * np.outer(sc, sc) if want_cov else np.zeros((n_c, n_c))
        causal.put(k, R, x, P, c, Pc)

    graph.run(on_keyframe)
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
