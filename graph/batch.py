"""Batch smoother: fixed-interval smoothing of the whole log by Gauss-Newton (DESIGN §5).

Our own loop on Python-owned arrays: linearise every factor at the current estimate
(vectorised numpy, :mod:`diacube.graph.problem`), solve the linear graph of built-in
``JacobianFactor``s with GTSAM (COLAMD ordering, multifrontal QR), move the nominal
attitudes ``R_k <- R_k Exp(dtheta_k)``, drifts and constants, repeat; camera factors are
reweighted (IRLS) at each iteration. No Python callback runs inside GTSAM, so the cost
stays close to linear in the log length. Marginal covariances come from the last
linear system.
"""

from dataclasses import dataclass

import gtsam
import numpy as np

from diacube.factors import so3
from diacube.graph.keys import CONST_KEY, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.problem import Problem

CHUNK = 2000
"""Intervals linearised per vectorised block (bounds the temporaries)."""


@dataclass(frozen=True, eq=False)
class Solution:
    """Estimate at the keyframes.

    Attributes:
        R_nb: attitudes (K, 3, 3).
        X: states ``[dtheta, b_g]`` (K, 6), dtheta about ``R_nb`` (zero for batch).
        P: covariances of x_k (K, 6, 6).
        c: constants (n_c,) per keyframe (K, n_c); P_c: (K, n_c, n_c).
        camera_weights: robust weights of the camera measurements at the solution.
        iterations: Gauss-Newton iterations (batch).
        causal: the causal (filtered) solution, for the incremental smoothers.
        rejected_outside_window: camera measurements whose reference left the window.
    """

    R_nb: np.ndarray
    X: np.ndarray
    P: np.ndarray
    c: np.ndarray
    P_c: np.ndarray
    camera_weights: np.ndarray
    iterations: int = 0
    causal: "Solution | None" = None
    rejected_outside_window: int = 0


def dead_reckoning(problem: Problem, X: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Attitudes from the prior attitude and the primaries corrected by (X, c): (K, 3, 3)."""
    K = problem.K
    R = np.empty((K, 3, 3))
    R[0] = problem.R_prior
    p = problem.layout.p_of(c)
    for k0 in range(0, K - 1, CHUNK):
        k1 = min(k0 + CHUNK, K - 1)
        pre = problem.preintegrate(k0, k1, p, X[k0:k1, DRIFT])
        Et = np.swapaxes(problem.earth_rotation(pre.dT), 1, 2)
        for k in range(k0, k1):
            R[k + 1] = Et[k - k0] @ R[k] @ pre.dR[k - k0]
    return R


def linearize(problem: Problem, R: np.ndarray, X: np.ndarray, c: np.ndarray) -> tuple:
    """All factors at (R, X, c) with zero dtheta: the linear graph and the camera weights."""
    K = problem.K
    I3 = np.broadcast_to(np.eye(3), (CHUNK, 3, 3))
    p = problem.layout.p_of(c)
    g = gtsam.GaussianFactorGraph()
    for f in problem.prior_factors(R[0], X[0], c, np.eye(3)):
        g.add(f)
    for k0 in range(0, K - 1, CHUNK):
        k1 = min(k0 + CHUNK, K - 1)
        ks = np.arange(k0, k1)
        n = len(ks)
        pre = problem.preintegrate(k0, k1, p, X[ks, DRIFT])
        for f in problem.gyro_factors(
            ks, pre, p, X[ks, DRIFT], R[ks], R[ks + 1], X[ks], c, I3[:n], I3[:n]
        ):
            g.add(f)
        for f in problem.link_factors(ks, X[ks], X[ks + 1]):
            g.add(f)
    cam = problem.camera
    weights = np.ones(len(cam.i))
    for m0 in range(0, len(cam.i), CHUNK):
        ms = np.arange(m0, min(m0 + CHUNK, len(cam.i)))
        n = len(ms)
        factors, weights[ms] = problem.camera_factors(
            ms, R[cam.i[ms]], R[cam.j[ms]], c, I3[:n], I3[:n]
        )
        for f in factors:
            g.add(f)
    return g, weights


def marginal_covariances(bayes_tree: gtsam.GaussianBayesTree, keys: list[int]) -> np.ndarray:
    """Marginal covariance of each key from the Bayes tree (cached shortcuts), (len, d, d)."""
    out = []
    for key in keys:
        conditional = bayes_tree.marginalFactor(key, gtsam.EliminateQR)
        Rinv = np.linalg.inv(np.array(conditional.R()))
        out.append(Rinv @ Rinv.T)
    return np.array(out)


def solve_batch(problem: Problem) -> Solution:
    """Gauss-Newton to convergence, then the marginal covariances of every keyframe state."""
    K, n_c = problem.K, problem.layout.dim
    X = np.zeros((K, STATE_DIM))
    c = np.zeros(n_c)
    R = dead_reckoning(problem, X, c)
    sx, sc = problem.scale_x, problem.scale_c
    keys = [state_key(k) for k in range(K)]
    ordering = None
    it = 0
    for it in range(1, problem.config.batch_max_iterations + 1):
        g, weights = linearize(problem, R, X, c)
        if ordering is None:
            ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
        delta = g.optimize(ordering, gtsam.EliminateQR)
        D = np.array([delta.at(key) for key in keys])
        dc = delta.at(CONST_KEY)
        R = R @ so3.exp(D[:, ATT] * sx[ATT])
        X[:, DRIFT] += D[:, DRIFT] * sx[DRIFT]
        c = c + dc * sc
        if max(np.max(np.abs(D)), np.max(np.abs(dc))) < problem.config.batch_tolerance:
            break
    g, weights = linearize(problem, R, X, c)
    bt = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    P = marginal_covariances(bt, keys) * sx[None, :, None] * sx[None, None, :]
    P_c = marginal_covariances(bt, [CONST_KEY])[0] * sc[:, None] * sc[None, :]
    return Solution(
        R, X, P, np.repeat(c[None], K, axis=0), np.repeat(P_c[None], K, axis=0), weights, it
    )
