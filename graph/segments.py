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
segment's graph and tree and ``2 n`` messages of a few hundred numbers. The preintegration
cache of the batch smoother and, for a long log, the per-keyframe arrays (the linearisation
point, the pass's step and covariances, the solution) are kept in unlinked memory-mapped
files (:mod:`diacube.logs.spill`) whose pages are dropped after each segment.
"""

from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from itertools import pairwise
from typing import Self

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
from diacube.logs import spill
from diacube.logs.spill import evict, spilled

ROW_BLOCK = 4096
"""Keyframes per block of the whole-log updates between passes (the step applied, the
covariances scaled, the constants spread over their keyframes): bounded temporaries, and
each block's pages of the file-backed arrays dropped once done (docs/design.md §9)."""


def row_blocks(n: int) -> list[tuple[int, int]]:
    """``(a, b)`` bounds of consecutive blocks of :data:`ROW_BLOCK` rows covering
    ``0..n-1``; a last block of one row joins the one before (a one-row stack takes
    :mod:`diacube.so3`'s single-element path, whose last bits differ from the stacked one's)."""
    bounds = list(range(0, n, ROW_BLOCK)) + [n]
    if len(bounds) > 2 and bounds[-1] - bounds[-2] == 1:
        del bounds[-2]
    return list(pairwise(bounds))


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
    units), the camera weights. One set serves every pass (each overwrites all of it). Long
    logs keep them in unlinked files (:func:`diacube.logs.spill.zeros`) whose pages are
    dropped after each segment."""

    D: np.ndarray
    DC: np.ndarray
    P: np.ndarray
    P_c: np.ndarray
    weights: np.ndarray

    @classmethod
    def empty(cls, problem: Problem, min_bytes: int | None = None) -> "_Pass":
        """Zeroed outputs, each in an unlinked file from ``min_bytes`` on
        (:func:`diacube.logs.spill.zeros`; 0 for outputs two processes write); unit camera
        weights."""
        K, J, n_c = problem.K, problem.n_blocks, problem.layout.dim

        def zeros(shape: tuple) -> np.ndarray:
            return spill.zeros(shape, min_bytes)

        out = cls(
            zeros((K, STATE_DIM)), zeros((J, n_c)), zeros((K, STATE_DIM, STATE_DIM)),
            zeros((J, n_c, n_c)), zeros((len(problem.camera.i),)),
        )  # fmt: skip
        out.weights[:] = 1.0
        evict(out.weights)
        return out


@dataclass(frozen=True, eq=False)
class _Point:
    """A pass's linearisation point, its preintegration cache and where its outputs go."""

    R: np.ndarray
    X: np.ndarray
    C: np.ndarray
    cache: SpilledPreintegrations
    out: _Pass

    def drop_pages(self) -> None:
        """Drop the resident pages of the point's and the outputs' file-backed arrays (read
        back from their files when next touched): after each segment, memory holds only the
        rows the next one touches (docs/design.md §9)."""
        out = self.out
        for array in (self.R, self.X, self.C, out.D, out.DC, out.P, out.P_c, out.weights):
            evict(array)


Exchange = Callable[[gtsam.JacobianFactor | None], gtsam.JacobianFactor | None]
"""Hands one half's message at the middle seam to the other half and returns the other's."""


def _linearized(problem: Problem, segs: Segmentation, i: int, at: _Point, weights: bool):
    """Segment i's factors linearised at ``at`` (their camera weights stored when
    ``weights``); the pages of the segment's preintegrations and camera rows dropped (both
    file-backed on a long log)."""
    part = segs.parts[i]
    g, w = linearize(problem, at.R, at.X, at.C, at.cache, part)
    at.cache.evict(part)
    for rows in (problem.camera.theta_meas_c, problem.camera.cov_c_rad2):
        evict(rows, part.m0, part.m1)
    if weights:
        at.out.weights[part.m0 : part.m1] = w
    return g


def _solve_segment(
    problem: Problem, segs: Segmentation, i: int, g, out: _Pass, tolerance: float | None,
    wanted: bool,
) -> bool:  # fmt: skip
    """Eliminate ``g`` (segment i's joint density ``m_i-1 + F_i + b_i``), store the step of
    the keys segment i reports and, while ``wanted``, their marginals; whether the marginals
    are still wanted after it (no step at or above ``tolerance`` so far, :func:`_pass`)."""
    D, DC, P, P_c = out.D, out.DC, out.P, out.P_c
    ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
    tree = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    del g
    home = segs.first_in(i)
    delta = tree.optimize()
    step = {key: delta.at(key) for key in home}
    del delta
    if tolerance is not None and max(np.max(np.abs(d)) for d in step.values()) >= tolerance:
        wanted = False
    marginals = (
        tree_marginals(tree, ordering, KeyDims(problem.layout.dim), set(home)) if wanted else {}
    )
    del tree
    for key, d in step.items():
        sym = gtsam.Symbol(key)
        states = sym.chr() == ord("x")
        (D if states else DC)[sym.index()] = d
        if wanted:
            (P if states else P_c)[sym.index()] = marginals[key]
    del step, marginals
    release_freed_memory()
    return wanted


def _lower(
    problem: Problem, segs: Segmentation, h: int, at: _Point, tolerance: float | None,
    exchange: Exchange,
) -> None:  # fmt: skip
    """Segments ``0 .. h-1`` of a pass: the forward messages ``m_0 .. m_h-1`` (``m_h-1`` only
    when ``h < n``), ``exchange`` of ``m_h-1`` for ``b_h-1``, then the backward sweep from
    ``b_h-1`` down to segment 0, solving each segment. ``h = n`` is the whole pass."""
    forward = []
    for i in range(min(h, segs.n - 1)):
        g = _linearized(problem, segs, i, at, weights=False)
        if forward:
            g.add(forward[-1])
        forward.append(marginal_factor(g, segs.last_in(i), segs.separator(i)))
        del g
        at.drop_pages()
        release_freed_memory()
    future = exchange(forward[-1] if h < segs.n else None)
    wanted = True
    for i in reversed(range(h)):
        g = _linearized(problem, segs, i, at, weights=True)
        if future is not None:
            g.add(future)
        if i > 0:
            future = marginal_factor(g, segs.first_in(i), segs.separator(i - 1))
            g.add(forward[i - 1])
        wanted = _solve_segment(problem, segs, i, g, at.out, tolerance, wanted)
        at.drop_pages()


def _upper(
    problem: Problem, segs: Segmentation, h: int, at: _Point, tolerance: float | None,
    exchange: Exchange,
) -> None:  # fmt: skip
    """Segments ``h .. n-1`` (``1 <= h < n``) of a pass, the mirror of :func:`_lower`: the
    backward messages ``b_n-2 .. b_h-1``, ``exchange`` of ``b_h-1`` for ``m_h-1``, then the
    forward sweep from ``m_h-1`` up to the last segment, solving each. A segment's joint
    graph holds its factors, ``b_i`` and ``m_i-1`` in the order of :func:`_lower`'s."""
    backward = {}
    future = None
    for i in reversed(range(h, segs.n)):
        g = _linearized(problem, segs, i, at, weights=False)
        if future is not None:
            g.add(future)
        future = backward[i - 1] = marginal_factor(g, segs.first_in(i), segs.separator(i - 1))
        del g
        at.drop_pages()
        release_freed_memory()
    previous = exchange(future)
    wanted = True
    for i in range(h, segs.n):
        factors = _linearized(problem, segs, i, at, weights=True)
        if i < segs.n - 1:
            g = gtsam.GaussianFactorGraph()
            g.push_back(factors)
            g.add(previous)
            ahead = marginal_factor(g, segs.last_in(i), segs.separator(i))
            del g
            factors.add(backward[i])
        factors.add(previous)
        wanted = _solve_segment(problem, segs, i, factors, at.out, tolerance, wanted)
        at.drop_pages()
        if i < segs.n - 1:
            previous = ahead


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
    into ``out``, in this process. With a ``tolerance``, the marginals are left out from the
    first segment whose step exceeds it on (the backward sweep's order): the pass is then not
    the last one of the Gauss-Newton loop, whose covariances are those of its last linear
    system."""
    _lower(problem, segs, segs.n, _Point(R, X, C, cache, out), tolerance, lambda message: None)


class _OneProcess:
    """Every pass in this process (:func:`_pass`); the interface of
    :class:`diacube.graph.segment_pair.SegmentPair`."""

    def __init__(self, problem: Problem, segs: Segmentation) -> None:
        self.problem, self.segs = problem, segs
        self.R = spill.zeros((problem.K, 3, 3))
        self.X = spill.zeros((problem.K, STATE_DIM))
        self.C = np.zeros((problem.n_blocks, problem.layout.dim))
        self.out = _Pass.empty(problem)
        self.cache = SpilledPreintegrations()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def run(self, tolerance: float | None) -> None:
        """One pass at (R, X, C) into ``out``."""
        _pass(self.problem, self.segs, self.R, self.X, self.C, self.cache, self.out, tolerance)


def solve_segmented(problem: Problem, segs: Segmentation) -> Solution:
    """Gauss-Newton to convergence as :func:`diacube.graph.batch.solve_batch` (same
    initialisation, update, stopping rule and covariances of the last linear system), each
    step and its marginals computed segment by segment (:func:`_pass`); with
    ``smoother.batch_jobs = 2`` and at least 2 segments, the later half of the segments of
    every pass in a forked second process (:mod:`diacube.graph.segment_pair`, the same
    numbers)."""
    from diacube.graph.segment_pair import SegmentPair, can_fork

    pair = problem.config.batch_jobs > 1 and segs.n > 1 and can_fork()
    tolerance = problem.config.batch_tolerance
    iterations = 0
    with SegmentPair(problem, segs) if pair else _OneProcess(problem, segs) as passes:
        R, X, C, step = passes.R, passes.X, passes.C, passes.out
        dead_reckoning(problem, X, C, out=R)
        for it in range(1, problem.config.batch_max_iterations + 1):
            iterations = it
            passes.run(tolerance)
            if _apply_step(problem, R, X, C, step) < tolerance:
                break
        else:
            passes.run(None)
    return _solution(problem, R, X, C, step, iterations)


def _apply_step(problem: Problem, R: np.ndarray, X: np.ndarray, C: np.ndarray, step: _Pass):
    """``R_k <- R_k Exp(dtheta_k)``, ``b_g += db_g``, ``c += dc`` (graph units times the prior
    sigmas) in blocks of :data:`ROW_BLOCK` keyframes, each block's pages dropped once done;
    the largest absolute entry of the step (graph units). Every row is updated by the same
    operations as a whole-array update, so the numbers are the same to the bit."""
    sx, sc = problem.scale_x, problem.scale_c
    largest = []
    for a, b in row_blocks(problem.K):
        D = step.D[a:b]
        R[a:b] = R[a:b] @ so3.exp(D[:, ATT] * sx[ATT])
        X[a:b, DRIFT] += D[:, DRIFT] * sx[DRIFT]
        largest.append(np.max(np.abs(D)))
        for array in (R, X, step.D):
            evict(array, a, b)
    C += step.DC * sc
    return max(np.max(largest), np.max(np.abs(step.DC)))


def _solution(
    problem: Problem, R: np.ndarray, X: np.ndarray, C: np.ndarray, step: _Pass, iterations: int
) -> Solution:
    """The :class:`Solution` at the last point: the covariances scaled from graph units in
    place and the constants of each block spread over its keyframes, block by block
    (:data:`ROW_BLOCK`) into arrays a long log keeps in unlinked files
    (:func:`diacube.logs.spill.empty`), each block's pages dropped once written."""
    sx, sc = problem.scale_x, problem.scale_c
    K, n_c, block = problem.K, problem.layout.dim, problem.block
    P = step.P
    P_block = step.P_c * sc[None, :, None] * sc[None, None, :]
    c = spill.empty((K, n_c))
    P_c = spill.empty((K, n_c, n_c))
    for a, b in row_blocks(K):
        P[a:b] *= sx[None, :, None] * sx[None, None, :]
        c[a:b] = C[block[a:b]]
        P_c[a:b] = P_block[block[a:b]]
        for array in (P, c, P_c):
            evict(array, a, b)
    for array in (R, X, P, c, P_c, step.weights):
        evict(array)
    return Solution(R, X, P, c, P_c, step.weights, iterations)
