"""Batch smoother: fixed-interval smoothing of the whole log by Gauss-Newton (DESIGN §5).

Our own loop on Python-owned arrays: linearise every factor at the current estimate
(vectorised numpy, :mod:`diacube.graph.problem`), solve the linear graph of built-in
``JacobianFactor``s with GTSAM (COLAMD ordering, multifrontal QR), move the nominal
attitudes ``R_k <- R_k Exp(dtheta_k)`` and the sensor errors, repeat; camera factors are
reweighted (IRLS) at each iteration. Cost is linear in the log length (no Python callback
inside GTSAM). Marginal covariances come from the last linear system.
"""

from dataclasses import dataclass

import gtsam
import numpy as np

from diacube.factors import so3
from diacube.graph.keys import state_key
from diacube.graph.problem import Problem
from diacube.progress import Progress

CHUNK = 2000
"""Intervals linearised per vectorised block (bounds the temporaries)."""


@dataclass(frozen=True, eq=False)
class Solution:
    """Estimate at the keyframes: attitudes (K, 3, 3), states (K, dim), covariances."""

    R_nb: np.ndarray
    X: np.ndarray
    P: np.ndarray
    camera_weights: np.ndarray
    iterations: int = 0


def dead_reckoning(problem: Problem, X: np.ndarray) -> np.ndarray:
    """Attitudes from the prior attitude and the primaries corrected by ``X``: (K, 3, 3)."""
    K = problem.K
    R = np.empty((K, 3, 3))
    R[0] = problem.R_prior
    lay = problem.layout
    for k0 in range(0, K - 1, CHUNK):
        k1 = min(k0 + CHUNK, K - 1)
        pre = problem.preintegrate(k0, k1, lay.p_of(X[k0]), X[k0:k1, lay.drift])
        Et = np.swapaxes(problem.earth_rotation(pre.dT), 1, 2)
        for k in range(k0, k1):
            R[k + 1] = Et[k - k0] @ R[k] @ pre.dR[k - k0]
    return R


def linearize(problem: Problem, R: np.ndarray, X: np.ndarray) -> tuple:
    """All factors at (R, X) with zero dtheta: the linear graph and the camera weights."""
    lay, K = problem.layout, problem.K
    I3 = np.broadcast_to(np.eye(3), (CHUNK, 3, 3))
    g = gtsam.GaussianFactorGraph()
    g.add(problem.prior_factor(R[0], X[0], np.eye(3)))
    for k0 in range(0, K - 1, CHUNK):
        k1 = min(k0 + CHUNK, K - 1)
        ks = np.arange(k0, k1)
        n = len(ks)
        pre = problem.preintegrate(k0, k1, lay.p_of(X[k0]), X[k0:k1, lay.drift])
        for f in problem.gyro_factors(
            ks, pre, lay.p_of(X[k0]), X[k0:k1, lay.drift], R[ks], R[ks + 1], X[ks],
            I3[:n], I3[:n],
        ):  # fmt: skip
            g.add(f)
        for f in problem.link_factors(ks, X[ks], X[ks + 1]):
            g.add(f)
    cam = problem.camera
    weights = np.ones(len(cam.i))
    for m0 in range(0, len(cam.i), CHUNK):
        ms = np.arange(m0, min(m0 + CHUNK, len(cam.i)))
        n = len(ms)
        factors, weights[ms] = problem.camera_factors(
            ms, R[cam.i[ms]], R[cam.j[ms]], X[cam.j[ms]], I3[:n], I3[:n]
        )
        for f in factors:
            g.add(f)
    return g, weights


def solve_batch(problem: Problem, progress: Progress | None = None) -> Solution:
    """Gauss-Newton to convergence, then the marginal covariances of every keyframe state."""
    lay, K = problem.layout, problem.K
    X = np.zeros((K, lay.dim))
    R = dead_reckoning(problem, X)
    scale = problem.prior_sigma_vector()
    keys = [state_key(k) for k in range(K)]
    ordering = None
    it = 0
    for it in range(1, problem.config.batch_max_iterations + 1):
        g, weights = linearize(problem, R, X)
        if ordering is None:
            ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
        delta = g.optimize(ordering)
        D = np.array([delta.at(key) for key in keys]) * scale
        R = R @ so3.exp(D[:, lay.att])
        X[:, 3:] += D[:, 3:]
        if progress is not None:
            progress.advance(1)
        if np.max(np.abs(D) / scale) < problem.config.batch_tolerance:
            break
    g, weights = linearize(problem, R, X)
    marginals = gtsam.Marginals(g, g.optimize(ordering))
    P = np.array([marginals.marginalCovariance(key) for key in keys])
    P *= scale[None, :, None] * scale[None, None, :]
    return Solution(R, X, P, weights, it)
