"""Batch smoother: fixed-interval smoothing of the whole log by Gauss-Newton (docs/design.md §5).

Our own loop on Python-owned arrays: linearise every factor at the current estimate
(vectorised numpy, :mod:`diacube.graph.problem`), solve the linear graph of built-in
``JacobianFactor``s with GTSAM (COLAMD ordering, multifrontal QR), move the nominal
attitudes ``R_k <- R_k Exp(dtheta_k)``, drifts and constants, repeat; camera factors are
reweighted (IRLS) at each iteration. No Python callback runs inside GTSAM, so the cost
stays close to linear in the log length. Marginal covariances come from the last
linear system's Bayes tree (:mod:`diacube.graph.marginals`).
"""

import ctypes
from dataclasses import dataclass

import gtsam
import numpy as np

from diacube import so3
from diacube.graph.keys import const_key, reference_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.marginals import tree_marginals
from diacube.graph.problem import Problem
from diacube.graph.solution import Solution
from diacube.logs.spill import evict

CHUNK = 2000
"""Intervals linearised per vectorised block (bounds the temporaries)."""
REPREINTEGRATE_SIGMA = 0.01
"""Preintegrate again when p or b_g moved more than this many prior sigmas."""


def dead_reckoning(
    problem: Problem, X: np.ndarray, C: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """Attitudes from the prior attitude and the primaries corrected by (X, C): (K, 3, 3),
    into ``out`` when given (the pages of file-backed ``out`` and ``X`` are dropped chunk by
    chunk, :func:`diacube.logs.spill.evict`)."""
    K = problem.K
    R = np.empty((K, 3, 3)) if out is None else out
    R[0] = problem.R_prior
    for k0 in range(0, K - 1, CHUNK):
        k1 = min(k0 + CHUNK, K - 1)
        p = problem.layout.p_of(C[problem.block[k0]])
        pre = problem.preintegrate(k0, k1, p, X[k0:k1, DRIFT])
        Et = np.swapaxes(problem.earth_rotation(pre.dT), 1, 2)
        for k in range(k0, k1):
            R[k + 1] = Et[k - k0] @ R[k] @ pre.dR[k - k0]
        evict(R, k0, k1)
        evict(X, k0, k1)
    return R


@dataclass(frozen=True)
class FactorRange:
    """The factors of a contiguous part of the log: gyro and drift-walk factors of intervals
    ``k0..k1-1``, camera measurements ``m0..m1-1`` (sorted by test keyframe), constants
    links ``j0..j1-1`` (block j to j+1) and, when ``prior``, the priors on x_0 and c_0."""

    k0: int
    k1: int
    m0: int
    m1: int
    j0: int
    j1: int
    prior: bool


def whole_log(problem: Problem) -> FactorRange:
    """Every factor of ``problem``."""
    return FactorRange(0, problem.K - 1, 0, len(problem.camera.i), 0, problem.n_blocks - 1, True)


def linearize(
    problem: Problem,
    R: np.ndarray,
    X: np.ndarray,
    C: np.ndarray,
    cache: dict | None = None,
    part: FactorRange | None = None,
    G: np.ndarray | None = None,
) -> tuple:
    """The factors of ``part`` (default: all) at (R, X, C) with zero dtheta: the linear graph
    and the camera weights of measurements ``part.m0..m1-1``.

    Args:
        R: attitudes (K, 3, 3); X: states (K, 6); C: constants per block (n_blocks, n_c).
        G: the reference images' attitudes (n_ref, 3, 3) when ``problem.shared_reference``
            (whole log only): the camera rows are taken from them, and the factors tying
            them to their keyframes are added.
        cache: preintegrations per chunk, reused while (p, b_g) moved less than
            ``REPREINTEGRATE_SIGMA`` prior sigmas since they were computed (the gyro
            factor's first-order correction covers the difference exactly to first order).
        part: the factors to linearise; chunks of ``CHUNK`` intervals start at ``part.k0``.
    """
    part = whole_log(problem) if part is None else part
    block = problem.block
    cache = {} if cache is None else cache
    sx, sc = problem.scale_x, problem.scale_c
    I3 = np.broadcast_to(np.eye(3), (CHUNK, 3, 3))
    g = gtsam.GaussianFactorGraph()
    if part.prior:
        for f in problem.prior_factors(R[0], X[0], C[0], np.eye(3)):
            g.add(f)
    js = np.arange(part.j0, part.j1)
    for f in problem.const_link_factors(js, C[js], C[js + 1]):
        g.add(f)
    lay = problem.layout
    for k0 in range(part.k0, part.k1, CHUNK):
        k1 = min(k0 + CHUNK, part.k1)
        ks = np.arange(k0, k1)
        n = len(ks)
        c_now, b_now = C[block[k0]], X[ks, DRIFT]
        hit = cache.get(k0)
        if (
            hit is None
            or np.max(np.abs(c_now[lay.p_active] - hit[0][lay.p_active]) / sc[lay.p_active])
            > REPREINTEGRATE_SIGMA
            or np.max(np.abs(b_now - hit[1]) / sx[DRIFT]) > REPREINTEGRATE_SIGMA
        ):
            hit = (c_now.copy(), b_now.copy(), problem.preintegrate(k0, k1, lay.p_of(c_now), b_now))
            cache[k0] = hit
        c_pre, b_pre, pre = hit
        for f in problem.gyro_factors(
            ks, pre, lay.p_of(c_pre), b_pre, R[ks], R[ks + 1], X[ks], C[block[ks]], I3[:n], I3[:n]
        ):
            g.add(f)
        for f in problem.link_factors(ks, X[ks], X[ks + 1]):
            g.add(f)
    cam = problem.camera
    if problem.shared_reference:
        for r0 in range(0, cam.n_ref, CHUNK):
            rs = np.arange(r0, min(r0 + CHUNK, cam.n_ref))
            n = len(rs)
            for f in problem.shared_reference_factors(rs, R[cam.ref_k[rs]], G[rs], I3[:n], I3[:n]):
                g.add(f)
    weights = np.ones(part.m1 - part.m0)
    for m0 in range(part.m0, part.m1, CHUNK):
        ms = np.arange(m0, min(m0 + CHUNK, part.m1))
        n = len(ms)
        b_reg = (X[cam.i[ms], DRIFT], X[cam.j[ms], DRIFT])
        R_i = G[cam.ref[ms]] if problem.shared_reference else R[cam.i[ms]]
        factors, weights[ms - part.m0] = problem.camera_factors(
            ms, R_i, R[cam.j[ms]], C[block[cam.j[ms]]], I3[:n], I3[:n], b_reg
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


def release_freed_memory() -> None:
    """Hand the heap pages freed by the elimination back to the system (glibc
    ``malloc_trim``; nothing elsewhere). GTSAM's many small allocations leave the heap
    fragmented, so without it the tree's pages stay resident and the full-rate outputs and
    the summary after the solve add to them instead of reusing them (docs/design.md §9)."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return
    libc.malloc_trim(0)


def solve_batch(problem: Problem) -> Solution:
    """Gauss-Newton to convergence, then the marginal covariances of every keyframe state.

    Memory: one linear graph and one Bayes tree at a time (the previous iteration's are
    released before the next linearisation); the marginals come from one top-down pass
    over the last tree (:func:`diacube.graph.marginals.tree_marginals`), which is released
    before returning.
    """
    K, n_c, J = problem.K, problem.layout.dim, problem.n_blocks
    X = np.zeros((K, STATE_DIM))
    C = np.zeros((J, n_c))
    R = dead_reckoning(problem, X, C)
    shared = problem.shared_reference
    G = R[problem.camera.ref_k] if shared else None
    sx, sc = problem.scale_x, problem.scale_c
    keys = [state_key(k) for k in range(K)]
    ckeys = [const_key(j) for j in range(J)]
    rkeys = [reference_key(r) for r in range(problem.camera.n_ref)] if shared else []
    ordering = None
    cache: dict = {}
    iterations = 0
    converged = False
    for it in range(1, problem.config.batch_max_iterations + 1):
        iterations = it
        g = bt = None
        g, weights = linearize(problem, R, X, C, cache, G=G)
        if ordering is None:
            ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
        bt = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
        delta = bt.optimize()
        D = np.array([delta.at(key) for key in keys])
        DC = np.array([delta.at(key) for key in ckeys])
        DG = np.array([delta.at(key) for key in rkeys]).reshape(-1, 3)
        del delta
        R = R @ so3.exp(D[:, ATT] * sx[ATT])
        X[:, DRIFT] += D[:, DRIFT] * sx[DRIFT]
        C = C + DC * sc
        if shared:
            G = G @ so3.exp(DG * sx[ATT])
        step = max(np.max(np.abs(D)), np.max(np.abs(DC)), np.max(np.abs(DG), initial=0.0))
        converged = step < problem.config.batch_tolerance
        if converged:
            break
    if not converged:
        g = bt = None
        g, weights = linearize(problem, R, X, C, cache, G=G)
        bt = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    # converged: the last linear system (increment below tolerance) gives the covariances
    del g
    dims = dict.fromkeys(keys, STATE_DIM) | dict.fromkeys(ckeys, n_c)
    marginals = tree_marginals(bt, ordering, dims | dict.fromkeys(rkeys, 3), set(dims))
    del bt
    release_freed_memory()
    P = np.array([marginals[key] for key in keys]) * sx[None, :, None] * sx[None, None, :]
    P_c = np.array([marginals[key] for key in ckeys]) * sc[None, :, None] * sc[None, None, :]
    del marginals
    block = problem.block
    return Solution(R, X, P, C[block], P_c[block], weights, iterations)
