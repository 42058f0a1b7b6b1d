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
import os

from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import FrontendTiming, frontend_rows, to_rotations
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


def _run(camera: CameraFrames, segment: Segment, config: FrontendConfig):
    lo, hi = segment.run_start, segment.stop
    part = dataclasses.replace(
        camera, t_s=camera.t_s[lo:hi], data=camera.data[lo:hi], format=camera.format[lo:hi]
    )
    timing = FrontendTiming()
    rows = frontend_rows(part, config, start_index=lo, timing=timing)
    return [r for r in rows if r[0] >= segment.start], timing


_camera: CameraFrames | None = None


def _init_worker_camera(camera: CameraFrames) -> None:
    global _camera
    import cv2

    from diacube.progress import set_quiet

    set_quiet(True)
    cv2.setNumThreads(1)  # one worker per core
    _camera = camera


def _run_in_worker(segment: Segment, config: FrontendConfig):
    return _run(_camera, segment, config)


def run_segmented(
    camera: CameraFrames,
    config: FrontendConfig,
    jobs: int | None = None,
    progress: bool = True,
    timing: FrontendTiming | None = None,
    seam_frames: int = SEAM_FRAMES,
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

    Returns:
        As :func:`~diacube.frontend.pipeline.run_frontend` (module docstring): one row
        per frame after the first.

    Workers are spawned: a script calling this with ``jobs > 1`` needs the
    ``if __name__ == "__main__":`` guard.
    """
    segments = plan_segments(len(camera.t_s), config.segment_frames, seam_frames)
    jobs = min(MAX_JOBS, os.cpu_count() or 1) if jobs is None else jobs
    jobs = max(1, min(jobs, len(segments)))
    timing = FrontendTiming() if timing is None else timing
    bar = Progress("frontend", total=len(camera.t_s)) if progress else contextlib.nullcontext()
    parts: list[list] = [[]] * len(segments)
    with bar:
        if jobs == 1:
            for i, segment in enumerate(segments):
                parts[i], used = _run(camera, segment, config)
                timing.add(used)
                if progress:
                    bar.advance(segment.stop - segment.start)
        else:
            _run_pool(camera, config, segments, jobs, parts, timing, bar if progress else None)
    return to_rotations([row for part in parts for row in part])


def _run_pool(camera, config, segments, jobs, parts, timing, bar) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker_camera,
        initargs=(camera,),
    ) as pool:
        futures = {pool.submit(_run_in_worker, s, config): i for i, s in enumerate(segments)}
        try:
            for future in as_completed(futures):
                i = futures[future]
                parts[i], used = future.result()
                timing.add(used)
                if bar is not None:
                    bar.advance(segments[i].stop - segments[i].start)
        except BaseException:
            for future in futures:
                future.cancel()
            raise
