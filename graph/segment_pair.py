"""The segment-wise batch pass on both cores: the later half of the segments in a forked
second process (docs/design.md §9).

The forward messages ``m_i`` depend only on the segments before the seam and the backward
messages ``b_i`` only on those after it, so one pass splits at the middle seam ``h = n // 2``:
this process runs :func:`~diacube.graph.segments._lower` (forward messages of segments
``0 .. h-1``, then their backward sweep and solves), the second one
:func:`~diacube.graph.segments._upper` (backward messages of segments ``h .. n-1``, then
their forward sweep and solves); the two swap ``m_h-1`` and ``b_h-1`` once per pass. Every
segment's graph holds the same factors, in the same order, as in the one-process pass, so
the step and the marginals are the same numbers. The linearisation point (R, X, C) and the
outputs live in shared mappings of unlinked files (:func:`diacube.logs.spill.zeros`: both
processes read and write the same pages, and each drops its pages after each segment);
the messages, a few keys each, go through a pipe. Each process keeps the preintegration
cache of its own segments. The process is forked once per solve (it starts with the built
problem, whose pages it shares with this one) and ends with it.
"""

import multiprocessing
import signal
from typing import Self

import gtsam
import numpy as np

from diacube.errors import EstimationError
from diacube.graph.layout import STATE_DIM
from diacube.graph.problem import Problem
from diacube.graph.segments import (
    Segmentation,
    SpilledPreintegrations,
    _lower,
    _Pass,
    _Point,
    _upper,
)
from diacube.logs import spill


def shared_zeros(shape: tuple) -> np.ndarray:
    """A zeroed float64 array in a shared mapping of an unlinked file, whatever its size: a
    process forked after its creation writes into the same pages
    (:func:`diacube.logs.spill.zeros`)."""
    return spill.zeros(shape, min_bytes=0)


def can_fork() -> bool:
    """Whether this process may fork the pair's second process: the platform forks (Linux,
    macOS) and this is not itself a ``multiprocessing`` child (a worker of ``compare``'s or
    the benchmarks' pools, whose siblings already use the cores; a daemonic one may not have
    children at all)."""
    return (
        "fork" in multiprocessing.get_all_start_methods()
        and multiprocessing.parent_process() is None
    )


def _serve(conn, problem: Problem, segs: Segmentation, h: int, at: _Point) -> None:
    """The second process: run :func:`_upper` for each pass asked, until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the parent stops this process
    at = _Point(at.R, at.X, at.C, SpilledPreintegrations(), at.out)

    def exchange(message: gtsam.JacobianFactor | None) -> gtsam.JacobianFactor | None:
        other = conn.recv()
        conn.send(("message", message))
        return other

    try:
        while True:
            what, tolerance = conn.recv()
            if what == "stop":
                return
            _upper(problem, segs, h, at, tolerance, exchange)
            conn.send(("done", None))
    except EOFError:
        return  # the parent went away
    except Exception as exc:  # noqa: BLE001 (handed to the parent, raised there)
        try:
            conn.send(("error", exc))
        except Exception:  # noqa: BLE001 (an exception that does not pickle)
            conn.send(("error", RuntimeError(f"{type(exc).__name__}: {exc}")))


class SegmentPair:
    """Runs every pass of a segment-wise solve over two processes (module docstring).

    Attributes:
        R, X, C: the linearisation point, (K, 3, 3), (K, 6), (n_blocks, n_c), shared.
        out: the pass's outputs, shared.
    """

    def __init__(self, problem: Problem, segs: Segmentation) -> None:
        if segs.n < 2:
            raise ValueError("a segment pair needs at least 2 segments")
        self.problem, self.segs, self.h = problem, segs, segs.n // 2
        self.R = shared_zeros((problem.K, 3, 3))
        self.X = shared_zeros((problem.K, STATE_DIM))
        self.C = shared_zeros((problem.n_blocks, problem.layout.dim))
        self.out = _Pass.empty(problem, min_bytes=0)
        self._at = _Point(self.R, self.X, self.C, SpilledPreintegrations(), self.out)
        self._conn = None
        self._process = None

    def __enter__(self) -> Self:
        context = multiprocessing.get_context("fork")
        self._conn, child = context.Pipe()
        upper = _Point(self.R, self.X, self.C, None, self.out)
        self._process = context.Process(
            target=_serve, args=(child, self.problem, self.segs, self.h, upper), daemon=True
        )
        self._process.start()
        child.close()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._conn.send(("stop", None))
                self._process.join()
        finally:
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
            self._conn.close()

    def run(self, tolerance: float | None) -> None:
        """One pass at (R, X, C) into ``out``; this process runs the first ``h`` segments."""
        self._conn.send(("pass", tolerance))
        _lower(self.problem, self.segs, self.h, self._at, tolerance, self._exchange)
        self._reply("done")

    def _exchange(self, message: gtsam.JacobianFactor | None) -> gtsam.JacobianFactor | None:
        try:
            self._conn.send(message)
        except BrokenPipeError:
            pass  # the second process ended: _reply says why
        return self._reply("message")

    def _reply(self, expected: str):
        try:
            what, payload = self._conn.recv()
        except EOFError:
            self._process.join()
            raise EstimationError(
                f"the batch solve's second process ended (exit code {self._process.exitcode})"
            ) from None
        if what == "error":
            raise payload
        if what != expected:
            raise EstimationError(
                f"the batch solve's second process sent {what!r}, not {expected!r}"
            )
        return payload
