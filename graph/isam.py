"""iSAM2 smoother: incremental, one keyframe per update (DESIGN §5).

Each new keyframe's factors are linearised at the current estimate (the new attitude
predicted by the gyro factor) and enter ``gtsam.ISAM2`` as ``LinearContainerFactor``s of
built-in ``JacobianFactor``s: every factor is exactly linear in the graph variables, so
iSAM2's relinearisation has nothing to do and is disabled (the 10-64 ppm left by the
default relinearisation thresholds in DESIGN §5 does not arise); what remains is the
linearisation point each factor got when it was added, which the causal estimate makes
close. Factorisation is QR (the HRG-grade delta rows make Cholesky ill-conditioned).
The causal estimate and covariance of each keyframe are read right after its update;
the smoothed ones at the end (full back-substitution).
"""

import gtsam
import numpy as np

import dataclasses

from diacube.factors import so3
from diacube.factors.gyro import Preintegrated
from diacube.graph.batch import Solution
from diacube.graph.keys import CONST_KEY, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.problem import Problem


class IncrementalGraph:
    """Shared incremental machinery of the iSAM2 and fixed-lag smoothers.

    Holds the nominal attitudes; subclasses say how to update and read estimates.
    """

    def __init__(self, problem: Problem):
        self.problem = problem
        self.R_nom = np.empty((problem.K, 3, 3))
        self.sx, self.sc = problem.scale_x, problem.scale_c

    # estimates in SI from graph units
    def state(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Current ``R_nb`` and ``x_k`` (SI) of keyframe k."""
        z = self.estimate(state_key(k))
        x = z * self.sx
        return self.R_nom[k] @ so3.exp(x[ATT]), x

    def constants(self) -> np.ndarray:
        return self.estimate(CONST_KEY) * self.sc

    def lcf(self, factor: gtsam.JacobianFactor, points: dict[int, np.ndarray]):
        values = gtsam.Values()
        for key, z in points.items():
            values.insert(key, z)
        return gtsam.LinearContainerFactor(factor, values)

    def run(self, on_keyframe=None) -> None:
        """Add the keyframes one by one; ``on_keyframe(k)`` after each update."""
        pb = self.problem
        K, chunk = pb.K, max(1, pb.config.isam2_preintegration_chunk)
        cam = pb.camera
        lay = pb.layout
        c = np.zeros(lay.dim)
        x0 = np.zeros(STATE_DIM)
        self.R_nom[0] = pb.R_prior
        g = gtsam.NonlinearFactorGraph()
        z0, zc = x0 / self.sx, c / self.sc
        f_x, f_c = pb.prior_factors(pb.R_prior, x0, c, np.eye(3))
        g.add(self.lcf(f_x, {state_key(0): z0}))
        g.add(self.lcf(f_c, {CONST_KEY: zc}))
        values = gtsam.Values()
        values.insert(state_key(0), z0)
        values.insert(CONST_KEY, zc)
        self.update(g, values, 0)
        if on_keyframe:
            on_keyframe(0)
        m_next = 0
        I3 = np.eye(3)[None]
        for k0 in range(0, K - 1, chunk):
            k1 = min(k0 + chunk, K - 1)
            R_k, x_k = self.state(k0)
            c = self.constants()
            p_pre = lay.p_of(c)
            b_pre = np.repeat(x_k[None, DRIFT], k1 - k0, axis=0)
            pre_all = pb.preintegrate(k0, k1, p_pre, b_pre)
            E_t = np.swapaxes(pb.earth_rotation(pre_all.dT), 1, 2)
            for k in range(k0, k1):
                i = k - k0
                if k > k0:
                    R_k, x_k = self.state(k)
                    c = self.constants()
                pre = _take(pre_all, i)
                du = pre.J_p[0] @ (lay.p_of(c) - p_pre) + pre.J_b[0] @ (x_k[DRIFT] - b_pre[i])
                R_k1 = E_t[i] @ R_k @ pre.dR[0] @ so3.exp(du)
                self.R_nom[k + 1] = R_k1
                x_k1 = np.concatenate([np.zeros(3), x_k[DRIFT]])
                Jr_k = so3.right_jacobian(x_k[ATT])[None]
                R_nom_k_lin = R_k[None]
                ks = np.array([k])
                z_k, z_k1, z_c = x_k / self.sx, x_k1 / self.sx, c / self.sc
                pts = {state_key(k): z_k, state_key(k + 1): z_k1, CONST_KEY: z_c}
                g = gtsam.NonlinearFactorGraph()
                (fg,) = pb.gyro_factors(
                    ks, pre, p_pre, b_pre[i : i + 1], R_nom_k_lin, R_k1[None], x_k[None], c,
                    Jr_k, I3,
                )  # fmt: skip
                g.add(self.lcf(fg, pts))
                (fl,) = pb.link_factors(ks, x_k[None], x_k1[None])
                g.add(self.lcf(fl, {state_key(k): z_k, state_key(k + 1): z_k1}))
                m_end = m_next
                while m_end < len(cam.j) and cam.j[m_end] == k + 1:
                    m_end += 1
                if m_end > m_next:
                    self.add_camera(g, np.arange(m_next, m_end), R_k1, c, pts)
                    m_next = m_end
                values = gtsam.Values()
                values.insert(state_key(k + 1), z_k1)
                self.update(g, values, k + 1)
                if on_keyframe:
                    on_keyframe(k + 1)

    def add_camera(self, g, ms, R_j, c, pts) -> None:
        pb, cam = self.problem, self.problem.camera
        for m in ms:
            i = int(cam.i[m])
            if not self.available(i):
                self.rejected_outside_window += 1
                continue
            R_i, x_i = self.state(i)
            (f,), w = pb.camera_factors(
                np.array([m]), R_i[None], R_j[None], c,
                so3.right_jacobian(x_i[ATT])[None], np.eye(3)[None],
            )  # fmt: skip
            self.weights[m] = w[0]
            points = {state_key(i): x_i / self.sx, CONST_KEY: pts[CONST_KEY]}
            points[state_key(int(cam.j[m]))] = pts[state_key(int(cam.j[m]))]
            g.add(self.lcf(f, points))


def _take(pre: Preintegrated, i: int) -> Preintegrated:
    s = slice(i, i + 1)
    return Preintegrated(pre.dR[s], pre.J_b[s], pre.J_p[s], pre.cov[s], pre.cross_h[s], pre.dT[s])


class Isam2Graph(IncrementalGraph):
    """iSAM2 with exactly linear factors (no relinearisation), QR factorisation."""

    def __init__(self, problem: Problem):
        super().__init__(problem)
        params = gtsam.ISAM2Params()
        params.enableRelinearization = False
        params.setFactorization("QR")
        params.evaluateNonlinearError = False
        params.findUnusedFactorSlots = False
        gauss = gtsam.ISAM2GaussNewtonParams()
        gauss.setWildfireThreshold(problem.config.isam2_wildfire_threshold)
        params.setOptimizationParams(gauss)
        self.isam = gtsam.ISAM2(params)
        self.weights = np.ones(len(problem.camera.i))
        self.rejected_outside_window = 0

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
    causal = _Collector(K, n_c)
    want_cov = problem.config.causal_covariances

    def on_keyframe(k):
        R, x = graph.state(k)
        c = graph.constants()
        P = graph.covariance(state_key(k)) * np.outer(sx, sx) if want_cov else np.zeros((6, 6))
        Pc = graph.covariance(CONST_KEY) * np.outer(sc, sc) if want_cov else np.zeros((n_c, n_c))
        causal.put(k, R, x, P, c, Pc)

    graph.run(on_keyframe)
    best = graph.isam.calculateBestEstimate()
    final = _Collector(K, n_c)
    zc = best.atVector(CONST_KEY)
    Pc = graph.covariance(CONST_KEY) * np.outer(sc, sc)
    for k in range(K - 1, -1, -1):
        x = best.atVector(state_key(k)) * sx
        R = graph.R_nom[k] @ so3.exp(x[ATT])
        P = graph.covariance(state_key(k)) * np.outer(sx, sx)
        final.put(k, R, x, P, zc * sc, Pc)
    return dataclasses.replace(
        final.solution(graph.weights), causal=causal.solution(graph.weights)
    )


class _Collector:
    def __init__(self, K: int, n_c: int):
        self.R = np.zeros((K, 3, 3))
        self.X = np.zeros((K, STATE_DIM))
        self.P = np.zeros((K, STATE_DIM, STATE_DIM))
        self.C = np.zeros((K, n_c))
        self.P_c = np.zeros((K, n_c, n_c))

    def put(self, k, R, x, P, c, P_c) -> None:
        self.R[k], self.X[k], self.P[k], self.C[k], self.P_c[k] = R, x, P, c, P_c

    def solution(self, weights) -> Solution:
        return Solution(self.R, self.X, self.P, self.C, self.P_c, weights)
