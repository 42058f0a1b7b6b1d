"""Run pipeline shared by ``diacube smooth``, ``compare`` and ``demo``.

log file -> (config, topic map) -> typed :class:`~diacube.streams.Log` -> image
frontend through its cache (logs with a camera) -> estimator(s) (docs/design.md §4). Several
estimators run in a process pool; the frontend runs once, before, and its measurements
are shared. Outputs are written all-or-nothing (:func:`atomic_dir`,
:func:`diacube.atomic.atomic_path`).
"""

import contextlib
import dataclasses
import os
import shutil
import signal
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from diacube.app.config import RunConfig, load_config
from diacube.app.registry import ESTIMATORS, get_estimator
from diacube.atomic import current_umask
from diacube.errors import ConfigError, LogFormatError
from diacube.relative_rotations import RelativeRotations
from diacube.results import EstimationResult
from diacube.streams import Log

MAX_WORKERS = 2
"""Process-pool size cap for ``compare`` (this machine has 2 cores)."""

NEEDS_SECONDARY = frozenset({"diacube-only", "ekf-fig6"})
"""Estimators that only make sense with a secondary gyro (skipped by default without one)."""

NEEDS_CAMERA = frozenset({"camera-primaries"})
"""Estimators that only make sense with a camera (skipped by default without one)."""


@dataclass(frozen=True, eq=False)
class PreparedLog:
    """A log ready for the estimators.

    Attributes:
        log_path: the log's path as given by the user.
        log: the typed log, with the config's sensor overrides applied.
        config: the run configuration.
        rotations: camera relative rotations from the frontend, or None without camera.
    """

    log_path: str
    log: Log
    config: RunConfig
    rotations: RelativeRotations | None


def check_estimators(names: Sequence[str]) -> list[str]:
    """``names`` validated against the registry (ConfigError naming the choices)."""
    if not names:
        raise ConfigError("no estimator given", field="--estimators")
    for name in names:
        get_estimator(name)
    duplicates = sorted({n for n in names if list(names).count(n) > 1})
    if duplicates:
        raise ConfigError(f"estimator listed twice: {', '.join(duplicates)}", field="--estimators")
    return list(names)


def applicable_estimators(log: Log) -> list[str]:
    """Every registered estimator that uses the sensors present in ``log`` (compare's
    default): without a secondary gyro those of :data:`NEEDS_SECONDARY` are left out,
    without a camera those of :data:`NEEDS_CAMERA`."""
    names = []
    for name in ESTIMATORS:
        if name in NEEDS_SECONDARY and log.secondary is None:
            continue
        if name in NEEDS_CAMERA and log.camera is None:
            continue
        names.append(name)
    return names


def prepare_log(
    log_path: str | Path,
    *,
    config_path: str | Path | None = None,
    topics_path: str | Path | None = None,
    topic_overrides: Sequence[str] | None = None,
    progress: bool = True,
    on_read: Callable[[Log], None] | None = None,
) -> PreparedLog:
    """Read the config and the log, apply the sensor overrides (the one place they are
    applied: the frontend, the estimators and the summary all see them), run the frontend
    (cached).

    Args:
        log_path: MCAP log.
        config_path: run config TOML (default: all defaults).
        topics_path: topic map file (TOML/YAML), see :mod:`diacube.logs.topics`.
        topic_overrides: ``role=/name`` items (``--topic``).
        progress: show the frontend's progress.
        on_read: called with the log as read (sensor overrides applied), before the
            frontend runs (the CLI prints the reader's warnings there).

    Raises:
        ConfigError, LogFormatError: one-line user errors.
    """
    from diacube.logs import spill
    from diacube.logs.reader import open_log
    from diacube.logs.topics import resolve_topic_map

    config = load_config(config_path) if config_path is not None else RunConfig()
    topics = resolve_topic_map(topics_path, list(topic_overrides or []))
    if not Path(log_path).exists():
        raise LogFormatError("file not found", str(log_path))
    with _frontend_pool(log_path, config) as pool:
        on_camera = None if pool is None else pool.offer
        log = open_log(log_path, topics=topics, on_camera=on_camera)
        log = dataclasses.replace(log, sensors=config.apply_sensor_overrides(log.sensors))
        if on_read is not None:
            on_read(log)
        rotations = None
        if log.camera is not None and len(log.camera.t_s) > 1:
            from diacube.frontend.cache import load_or_run
            from diacube.frontend.pipeline import for_estimators

            measured = load_or_run(log_path, log, config.frontend, progress=progress, pool=pool)
            rotations = for_estimators(measured, config.frontend, empty=spill.empty)
            spill.evict_fields(rotations)  # the rows are file pages, read again where used
    from diacube.graph.batch import release_freed_memory

    release_freed_memory()  # the read's and the frontend's freed heap (docs/design.md §9)
    return PreparedLog(str(log_path), log, config, rotations)


@contextlib.contextmanager
def _frontend_pool(log_path: str | Path, config: RunConfig):
    """A :class:`~diacube.frontend.segments.SegmentPool` that starts the frontend's
    segments while the log is still being read (docs/design.md §9), or None when the
    frontend's result is cached already. Its workers are stopped on leaving (killed on an
    error)."""
    from diacube.frontend.cache import cache_path
    from diacube.frontend.segments import SegmentPool

    if cache_path(Path(log_path), config.frontend).is_file():
        yield None
        return
    with SegmentPool(config.frontend) as pool:
        yield pool


def run_estimator(
    name: str, log: Log, rotations: RelativeRotations | None, config: RunConfig
) -> EstimationResult:
    """Run one registered estimator (it measures its own ``runtime_s``,
    :mod:`diacube.estimator_base`)."""
    from diacube.graph.batch import release_freed_memory

    result = get_estimator(name)(log, rotations, config)
    release_freed_memory()
    return result


def without_pixels(log: Log) -> Log:
    """``log`` with the encoded images emptied (stamps and intrinsics kept): what the
    estimators need, cheap to send to worker processes (they use the frontend's output)."""
    if log.camera is None:
        return log
    empty = dataclasses.replace(log.camera, data=(b"",) * len(log.camera.t_s))
    return dataclasses.replace(log, camera=empty)


_worker_inputs: tuple | None = None


def _quiet_exit(signum, frame) -> None:
    os._exit(128 + signum)


def _init_worker(log: Log, rotations: RelativeRotations | None, config: RunConfig) -> None:
    from diacube.progress import set_quiet

    global _worker_inputs
    signal.signal(signal.SIGINT, _quiet_exit)  # Ctrl-C: the parent reports it, once
    set_quiet(True)
    _worker_inputs = (log, rotations, config)


def _run_in_worker(name: str) -> EstimationResult:
    log, rotations, config = _worker_inputs
    return run_estimator(name, log, rotations, config)


def run_estimators(
    names: Sequence[str], prepared: PreparedLog, jobs: int | None = None
) -> list[EstimationResult]:
    """Run several estimators on the same prepared log, in parallel where cores allow.

    Args:
        names: registered estimator names.
        prepared: the log, config and frontend measurements, shared by all.
        jobs: worker processes; default ``min(MAX_WORKERS, len(names), cpu count)``;
            1 runs in this process.

    Returns:
        Results in the order of ``names``. The first failure is raised (the others are
        cancelled).

    Workers are spawned, not forked (they start clean of the parent's GTSAM/OpenCV thread
    state), so a script calling this with ``jobs > 1`` needs the
    ``if __name__ == "__main__":`` guard.
    """
    from diacube.progress import Progress

    names = list(names)
    if jobs is None:
        jobs = min(MAX_WORKERS, len(names), os.cpu_count() or 1)
    jobs = max(1, min(jobs, len(names)))
    log, rotations, config = prepared.log, prepared.rotations, prepared.config
    if jobs == 1:
        results = []
        for name in names:
            results.append(run_estimator(name, log, rotations, config))
        return results

    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    results: dict[str, EstimationResult] = {}
    with (
        ProcessPoolExecutor(
            max_workers=jobs,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(without_pixels(log), rotations, config),
        ) as pool,
        Progress(f"running {len(names)} estimators", total=len(names)) as bar,
    ):
        futures = {pool.submit(_run_in_worker, name): name for name in names}
        try:
            from concurrent.futures import as_completed

            for future in as_completed(futures):
                results[futures[future]] = future.result()
                bar.advance()
        except BaseException:
            for future in futures:
                future.cancel()
            for process in list(getattr(pool, "_processes", {}).values()):
                process.kill()  # do not wait for running estimators
            raise
    return [results[name] for name in names]


def check_output_dir(out_dir: str | Path) -> Path:
    """``out_dir`` as a Path; ConfigError if it exists and is not a folder."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("exists and is not a folder", str(out_dir), "-o")
    return out_dir


@contextlib.contextmanager
def atomic_dir(out_dir: str | Path) -> Iterator[Path]:
    """Yield an empty staging folder beside ``out_dir``; on success its files land in
    ``out_dir`` (the folder is renamed into place when ``out_dir`` does not exist, else
    each file is renamed onto its target); on failure the staging folder is removed and
    ``out_dir`` is untouched. Files of ``out_dir`` that are not rewritten stay as they are.
    """
    out_dir = check_output_dir(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=out_dir.parent))
    try:
        os.chmod(tmp, 0o777 & ~current_umask())  # mkdtemp creates 0700
        yield tmp
        if not out_dir.exists():
            os.replace(tmp, out_dir)
            return
        for item in sorted(tmp.iterdir()):
            os.replace(item, out_dir / item.name)
        tmp.rmdir()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
