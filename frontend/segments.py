"""The frontend over segments of the log, in a process pool (both cores).

The frontend renews its reference at every frame whose index is a multiple of
``FrontendConfig.segment_frames`` (when that image can be a reference), so what follows such
a boundary frame ``b`` depends on the frames before it only through the rate prediction that
starts the KLT. Segment ``(a, b]`` is therefore run with its own reference chain from
:data:`SEAM_FRAMES` before ``a`` (the warm-up measures the rate; its rows are dropped), takes
frame ``a`` as reference at the boundary like the sequential run does, and keeps the rows of
frames ``a + 1 .. b``. Frame ``k``'s RANSAC draws are seeded by ``(seed, k)``. The result
matches :func:`~diacube.frontend.pipeline.run_frontend` (one chain over the whole log, same
config) row for row, with the same references, up to the KLT's convergence tolerance after
each boundary (docs/frontend.md, "Segments"); it differs more only when a boundary image
cannot become a reference (lens cap, fog): the chains then keep different references.

The segments depend only on the config and the number of frames, not on the number of
workers, so the output is the same with any ``jobs``; workers are spawned and read their
frames from the log file themselves when the frames are streamed
(:mod:`diacube.logs.encoded_frames`).
"""

import contextlib
import dataclasses
import itertools
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Self

import numpy as np

from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import (
    FrontendTiming,
    concatenate_rotations,
    frontend_rows,
    to_rotations,
)
from diacube.progress import Progress
from diacube.relative_rotations import RelativeRotations
from diacube.streams import CameraFrames

SEAM_FRAMES = 10
"""Warm-up frames run before each segment's first boundary (1 s at 10 Hz: the rate
prediction settles after one accepted measurement)."""
MAX_JOBS = 2
"""Worker processes by default (this machine has 2 cores)."""


@dataclasses.dataclass(frozen=True)
class Segment:
    """Rows of frames ``[start, stop)`` of the log, run over ``[run_start, stop)``."""

    start: int
    stop: int
    run_start: int


def plan_segments(n_frames: int, segment_frames: int, seam_frames: int) -> list[Segment]:
    """Segments of ``n_frames`` frames (see the module docstring); one without boundaries."""
    if segment_frames <= 0 or n_frames <= segment_frames + 1:
        return [Segment(0, n_frames, 0)]
    bounds = [0, *range(segment_frames + 1, n_frames, segment_frames), n_frames]
    return [Segment(a, b, max(0, a - 1 - seam_frames)) for a, b in itertools.pairwise(bounds)]


def _frames(camera: CameraFrames, lo: int, hi: int) -> CameraFrames:
    """Frames ``lo .. hi - 1`` of ``camera``."""
    return dataclasses.replace(
        camera, t_s=camera.t_s[lo:hi], data=camera.data[lo:hi], format=camera.format[lo:hi]
    )


def _run(part: CameraFrames, segment: Segment, config: FrontendConfig):
    """The rotations of ``segment`` from ``part``, its frames ``run_start .. stop - 1``
    (arrays, not the rows' objects: docs/design.md §9)."""
    timing = FrontendTiming()
    rows = frontend_rows(part, config, start_index=segment.run_start, timing=timing)
    return to_rotations([r for r in rows if r[0] >= segment.start]), timing


def _init_worker() -> None:
    import cv2

    from diacube.progress import set_quiet

    set_quiet(True)
    cv2.setNumThreads(1)  # one worker per core


def _ready() -> None:
    """A first task: starts a worker (its imports) before any frame is known."""


FramesAt = Callable[[int, int], CameraFrames]
"""``frames(lo, hi)``: frames ``lo .. hi - 1`` of the camera stream being read."""


class SegmentPool:
    """The segments of :func:`run_segmented`, each started as soon as its frames are known.

    While the log is read, :meth:`offer` is told how many of its first frames are final
    (``diacube.logs.reader.open_log``'s ``on_camera``); every segment that ends before
    them (all but the last of :func:`plan_segments` over the frames known) goes to a
    worker right away, whatever the log's final length: the segments before the last
    depend only on their own frames. The workers are spawned at the first such segment, so
    a log of one segment never starts them. :meth:`finish` runs the rest on the final
    stream; a segment whose streamed frames differ from the final ones (their times or
    the intrinsics) is run again. Leaving the ``with`` block on an error cancels what is
    queued and stops the workers.

    Args:
        config: frontend options.
        jobs: worker processes; default ``min(MAX_JOBS, cpu count)``; 1 runs every segment
            in this process, in :meth:`finish`.
        seam_frames: see :data:`SEAM_FRAMES`.
    """

    def __init__(
        self, config: FrontendConfig, jobs: int | None = None, seam_frames: int = SEAM_FRAMES
    ):
        self.config, self.seam_frames = config, seam_frames
        self.jobs = min(MAX_JOBS, os.cpu_count() or 1) if jobs is None else max(1, jobs)
        self._pool = None
        self._sent: list[tuple[Segment, CameraFrames, Future]] = []

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(failed=exc_type is not None)

    def close(self, failed: bool = False) -> None:
        """Stop the workers (at once when ``failed``: queued segments are cancelled and
        running ones killed)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if failed:
            for _, _, future in self._sent:
                future.cancel()
            for process in list(getattr(pool, "_processes", {}).values()):
                process.kill()
        pool.shutdown(wait=True, cancel_futures=failed)

    def offer(self, n_known: int, frames: FramesAt) -> None:
        """Start every segment that ends before the first ``n_known`` frames' end."""
        if self.jobs == 1:
            return
        final = plan_segments(n_known, self.config.segment_frames, self.seam_frames)[:-1]
        for segment in final[len(self._sent) :]:
            self._submit(segment, frames(segment.run_start, segment.stop))

    def _submit(self, segment: Segment, part: CameraFrames) -> None:
        if self._pool is None:
            self._pool = _start_pool(self.jobs)
        self._sent.append((segment, part, self._pool.submit(_run, part, segment, self.config)))

    def finish(
        self, camera: CameraFrames, progress: bool = True, timing: FrontendTiming | None = None
    ) -> RelativeRotations:
        """The rotations of the whole stream ``camera`` (as :func:`run_segmented`)."""
        segments = plan_segments(len(camera.t_s), self.config.segment_frames, self.seam_frames)
        timing = FrontendTiming() if timing is None else timing
        jobs = min(self.jobs, len(segments))
        parts: list[RelativeRotations | None] = [None] * len(segments)
        pending: dict[Future, int] = {}
        for i, (segment, part, future) in enumerate(self._sent):
            same = segment == segments[i]
            if same and _same_frames(part, _frames(camera, segment.run_start, segment.stop)):
                pending[future] = i
            else:
                future.cancel()  # streamed from what the end of the read changed: rerun
        started = set(pending.values())
        bar = Progress("frontend", total=len(camera.t_s)) if progress else None
        with bar or contextlib.nullcontext():
            for i, segment in enumerate(segments):
                if i in started:
                    continue
                part = _frames(camera, segment.run_start, segment.stop)
                if jobs == 1:
                    parts[i], used = _run(part, segment, self.config)
                    timing.add(used)
                    if bar is not None:
                        bar.advance(segment.stop - segment.start)
                    continue
                if self._pool is None:
                    self._pool = _start_pool(jobs)
                pending[self._pool.submit(_run, part, segment, self.config)] = i
            for future in as_completed(pending):
                i = pending[future]
                parts[i], used = future.result()
                timing.add(used)
                if bar is not None:
                    bar.advance(segments[i].stop - segments[i].start)
        return concatenate_rotations(parts)


def _start_pool(jobs: int) -> ProcessPoolExecutor:
    """A pool of ``jobs`` spawned frontend workers, each started at once."""
    pool = ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
    )
    for _ in range(jobs):
        pool.submit(_ready)
    return pool


def _same_frames(a: CameraFrames, b: CameraFrames) -> bool:
    """Whether two frame ranges have the same times, formats and intrinsics."""
    ia, ib = a.info, b.info
    return (
        np.array_equal(a.t_s, b.t_s)
        and a.format == b.format
        and (ia.width_px, ia.height_px, ia.distortion_model)
        == (ib.width_px, ib.height_px, ib.distortion_model)
        and np.array_equal(ia.K, ib.K)
        and np.array_equal(ia.D, ib.D)
    )


def run_segmented(
    camera: CameraFrames,
    config: FrontendConfig,
    jobs: int | None = None,
    progress: bool = True,
    timing: FrontendTiming | None = None,
    seam_frames: int = SEAM_FRAMES,
    pool: SegmentPool | None = None,
) -> RelativeRotations:
    """Relative rotations of every test image, the segments run in ``jobs`` processes.

    Args:
        camera: encoded frames (in memory, or streamed from the log file).
        config: frontend options.
        jobs: worker processes; default ``min(MAX_JOBS, cpu count)``; 1 runs the segments
            in this process (same output).
        progress: show a progress bar (on a terminal, unless --quiet).
        timing: accumulates the workers' decode and processing times.
        seam_frames: see :data:`SEAM_FRAMES`.
        pool: a :class:`SegmentPool` (of ``config``) already fed while the log was read:
            it runs what is left (``jobs`` and ``seam_frames`` are then its own).

    Returns:
        As :func:`~diacube.frontend.pipeline.run_frontend` (module docstring): one row
        per frame after the first.

    Workers are spawned: a script calling this with ``jobs > 1`` needs the
    ``if __name__ == "__main__":`` guard.
    """
    if pool is not None:
        return pool.finish(camera, progress, timing)
    with SegmentPool(config, jobs, seam_frames) as own:
        return own.finish(camera, progress, timing)
