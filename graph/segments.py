"""The batch smoother's Gauss-Newton step and marginals, one segment of the log in memory at a
time (docs/design.md §9).

The factors are split by time into segments ``F_0 .. F_n-1`` (:class:`Segmentation`). The
variables two segments share form the separator ``S_i`` between the factors up to segment i
and those after it: keys with ``first <= i < last``, ``first`` and ``last`` being the first
and the last segment with a factor on the key (the seam state, the constants block across
the seam, every camera reference keyframe measured across it). For the linearised
(Gaussian) problem at one point, with ``m_i`` the marginal on ``S_i`` of ``F_0 .. F_i`` and
``b_i`` that of ``F_i+1 .. F_n-1`` (Schur complements, two-filter smoothing):

    m_i = marg_{S_i} (m_i-1 + F_i),        b_i-1 = marg_{S_i-1} (F_i + b_i),

and the joint density of segment i's variables given all the data is ``m_i-1 + F_i + b_i``:
eliminating that graph gives the exact part of the whole log's Gauss-Newton step and the
exact marginal covariances of its variables (:func:`diacube.graph.marginals.tree_marginals`).
One pass is a forward sweep (messages ``m``) and a backward sweep (messages ``b``, then the
solve of each segment); each sweep linearises every segment once, so a Gauss-Newton
iteration costs two linearisations and three eliminations of the log, in memory one
segment's graph and tree, the keyframe arrays and ``2 n`` messages of a few hundred numbers.
The preintegration cache of the batch smoother is kept in unlinked memory-mapped files
(:mod:`diacube.logs.spill`) whose pages are dropped after each segment.
"""

from dataclasses import dataclass, fields, replace

import gtsam
import numpy as np

from diacube import so3
from diacube.factors.gyro import Preintegrated
from diacube.graph.batch import (
    CHUNK,
    FactorRange,
    dead_reckoning,
    linearize,
    release_freed_memory,
)
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.marginals import KeyDims, marginal_factor, tree_marginals
from diacube.graph.problem import Problem
from diacube.graph.solution import Solution
from diacube.logs.spill import evict, spilled


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Segments of a problem's factors and the segments each key appears in.

    Attributes:
        parts: the factors of each segment, in time order.
        state_first, state_last: first and last segment with a factor on x_k, (K,).
        const_first, const_last: the same for the constants block j, (n_blocks,).
    """

    parts: tuple[FactorRange, ...]
    state_first: np.ndarray
    state_last: np.ndarray
    const_first: np.ndarray
    const_last: np.ndarray

    @property
    def n(self) -> int:
        return len(self.parts)

    def _keys(self, states: np.ndarray, consts: np.ndarray) -> list[int]:
        return [state_key(int(k)) for k in np.flatnonzero(states)] + [
            const_key(int(j)) for j in np.flatnonzero(consts)
        ]

    def separator(self, i: int) -> list[int]:
        """Keys shared by segments ``<= i`` and ``> i``: ``S_i``."""
        return self._keys(
            (self.state_first <= i) & (self.state_last > i),
            (self.const_first <= i) & (self.const_last > i),
        )

    def last_in(self, i: int) -> list[int]:
        """Keys whose last factor is in segment i (the forward sweep eliminates them there)."""
        return self._keys(self.state_last == i, self.const_last == i)

    def first_in(self, i: int) -> list[int]:
        """Keys whose first factor is in segment i (the backward sweep eliminates them there;
        segment i's solve reports them)."""
        return self._keys(self.state_first == i, self.const_first == i)


def segment_problem(problem: Problem, segment_s: float) -> Segmentation:
    """Split ``problem`` into ``round(duration / segment_s)`` (at least one) segments of equal
    duration, at keyframes; every factor goes to the segment of its latest interval (a camera
    factor to that of its test keyframe, a constants link to that of the interval before the
    first keyframe of its later block)."""
    t = problem.intervals.t_kf_s
    n_int = problem.K - 1
    n = max(1, round((t[-1] - t[0]) / segment_s))
    cuts = np.searchsorted(t, t[0] + (t[-1] - t[0]) * np.arange(1, n) / n)
    bounds = np.unique(np.concatenate([[0], np.clip(cuts, 1, n_int - 1), [n_int]]))
    n = len(bounds) - 1

    def seg(k: np.ndarray) -> np.ndarray:
        return np.searchsorted(bounds, k, side="right") - 1

    cam, block = problem.camera, problem.block
    J = problem.n_blocks
    link_seg = seg(np.searchsorted(block, np.arange(1, J)) - 1)
    cam_seg = seg(cam.j - 1)
    parts = []
    for i in range(n):
        m0, m1 = np.searchsorted(cam_seg, [i, i + 1])
        j0, j1 = np.searchsorted(link_seg, [i, i + 1])
        parts.append(
            FactorRange(
                int(bounds[i]), int(bounds[i + 1]), int(m0), int(m1), int(j0), int(j1), i == 0
            )
        )
    s_first = np.full(problem.K, n, dtype=int)
    s_last = np.full(problem.K, -1, dtype=int)
    c_first = np.full(J, n, dtype=int)
    c_last = np.full(J, -1, dtype=int)
    ks = np.arange(n_int)
    uses = (
        (s_first, s_last, ks, seg(ks)),
        (s_first, s_last, ks + 1, seg(ks)),
        (s_first, s_last, cam.i, cam_seg),
        (s_first, s_last, cam.j, cam_seg),
        (s_first, s_last, np.array([0]), np.array([0])),
        (c_first, c_last, block[ks], seg(ks)),
        (c_first, c_last, block[cam.j], cam_seg),
        (c_first, c_last, np.arange(J - 1), link_seg),
        (c_first, c_last, np.arange(1, J), link_seg),
        (c_first, c_last, np.array([0]), np.array([0])),
    )
    for first, last, idx, s in uses:
        np.minimum.at(first, idx, s)
        np.maximum.at(last, idx, s)
    return Segmentation(tuple(parts), s_first, s_last, c_first, c_last)


class SpilledPreintegrations(dict):
    """The batch preintegration cache (``{k0: (c, b_g, Preintegrated)}``,
    :func:`diacube.graph.batch.linearize`) with the arrays in unlinked memory-mapped files
    (:func:`diacube.logs.spill.spilled`): :meth:`evict` drops their pages after use."""

    def __setitem__(self, k0: int, hit: tuple) -> None:
        c, b, pre = hit
        arrays = {f.name: spilled(getattr(pre, f.name).shape, [getattr(pre, f.name)], 0)
                  for f in fields(Preintegrated)}  # fmt: skip
        super().__setitem__(k0, (c, spilled(b.shape, [b], 0), replace(pre, **arrays)))

    def evict(self, part: FactorRange) -> None:
        """Drop the resident pages of the chunks of ``part``."""
        for k0 in range(part.k0, part.k1, CHUNK):
            if k0 in self:
                _, b, pre = self[k0]
                evict(b)
                for f in fields(Preintegrated):
                    evict(getattr(pre, f.name))


@dataclass(frozen=True, eq=False)
class _Pass:
    """Outputs of one pass at its linearisation point, filled in place: the Gauss-Newton step
    ``D`` (K, 6), ``DC`` (n_blocks, n_c) and the marginal covariances ``P``, ``P_c`` (graph
    units), the camera weights. One set serves every pass (each overwrites all of it)."""

    D: np.ndarray
    DC: np.ndarray
    P: np.ndarray
    P_c: np.ndarray
    weights: np.ndarray

    @classmethod
    def empty(cls, problem: Problem) -> "_Pass":
        K, J, n_c = problem.K, problem.n_blocks, problem.layout.dim
        return cls(
            np.zeros((K, STATE_DIM)), np.zeros((J, n_c)), np.zeros((K, STATE_DIM, STATE_DIM)),
            np.zeros((J, n_c, n_c)), np.ones(len(problem.camera.i)),
        )  # fmt: skip


def _pass(
    problem: Problem,
    segs: Segmentation,
    R: np.ndarray,
    X: np.ndarray,
    C: np.ndarray,
    cache: SpilledPreintegrations,
    out: _Pass,
    tolerance: float | None = None,
) -> None:
    """Step and marginals of the whole log at (R, X, C), segment by segment (module doc),
    into ``out``. With a ``tolerance``, the marginals are left out from the first segment
    whose step exceeds it on (the backward sweep's order): the pass is then not the last
    one of the Gauss-Newton loop, whose covariances are those of its last linear system."""
    D, DC, P, P_c, weights = out.D, out.DC, out.P, out.P_c, out.weights
    n_c = problem.layout.dim
    wanted = True
    forward = []
    for i, part in enumerate(segs.parts[:-1]):
        g, _ = linearize(problem, R, X, C, cache, part)
        cache.evict(part)
        if forward:
            g.add(forward[-1])
        forward.append(marginal_factor(g, segs.last_in(i), segs.separator(i)))
        del g
        release_freed_memory()
    future = None
    for i in reversed(range(segs.n)):
        part = segs.parts[i]
        g, weights[part.m0 : part.m1] = linearize(problem, R, X, C, cache, part)
        cache.evict(part)
        if future is not None:
            g.add(future)
        if i > 0:
            future = marginal_factor(g, segs.first_in(i), segs.separator(i - 1))
            g.add(forward[i - 1])
        ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
        tree = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
        del g
        home = segs.first_in(i)
        delta = tree.optimize()
        step = {key: delta.at(key) for key in home}
        del delta
        if tolerance is not None and max(np.max(np.abs(d)) for d in step.values()) >= tolerance:
            wanted = False
        marginals = tree_marginals(tree, ordering, KeyDims(n_c), set(home)) if wanted else {}
        del tree
        for key, d in step.items():
            sym = gtsam.Symbol(key)
            states = sym.chr() == ord("x")
            (D if states else DC)[sym.index()] = d
            if wanted:
                (P if states else P_c)[sym.index()] = marginals[key]
        del step, marginals
        release_freed_memory()


def solve_segmented(problem: Problem, segs: Segmentation) -> Solution:
    """Gauss-Newton to convergence as :func:`diacube.graph.batch.solve_batch` (same
    initialisation, update, stopping rule and covariances of the last linear system), each
    step and its marginals computed segment by segment (:func:`_pass`)."""
    J, n_c = problem.n_blocks, problem.layout.dim
    X = np.zeros((problem.K, STATE_DIM))
    C = np.zeros((J, n_c))
    R = dead_reckoning(problem, X, C)
    sx, sc = problem.scale_x, problem.scale_c
    cache = SpilledPreintegrations()
    iterations = 0
    step = _Pass.empty(problem)
    for it in range(1, problem.config.batch_max_iterations + 1):
        iterations = it
        _pass(problem, segs, R, X, C, cache, step, problem.config.batch_tolerance)
        R = R @ so3.exp(step.D[:, ATT] * sx[ATT])
        X[:, DRIFT] += step.D[:, DRIFT] * sx[DRIFT]
        C = C + step.DC * sc
        if max(np.max(np.abs(step.D)), np.max(np.abs(step.DC))) < problem.config.batch_tolerance:
            break
    else:
        _pass(problem, segs, R, X, C, cache, step)
    P = step.P
    P *= sx[None, :, None] * sx[None, None, :]
    P_c = step.P_c * sc[None, :, None] * sc[None, None, :]
    block = problem.block
    return Solution(R, X, P, C[block], P_c[block], step.weights, iterations)
