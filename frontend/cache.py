"""Frontend results cached beside the log, so a second smoothing run does not recompute.

Cache file: ``<log>.diacube-cache/frontend-<key>.npz``, ``key`` = SHA-256 (16 hex digits)
of the log file's resolved path, size and modification time (ns), the FrontendConfig
values and :data:`CACHE_VERSION`. Changing the log, the config or the frontend's
algorithm version therefore misses the cache. Written atomically; an unreadable cache file
is recomputed and replaced; an unwritable folder only skips caching. The folder keeps the
:data:`MAX_CACHE_FILES` most recently computed results (runs with other configs, or of an
earlier version of the log, would otherwise pile up); a hit leaves its file untouched.
"""

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from diacube.atomic import atomic_path
from diacube.errors import EstimationError
from diacube.frontend.config import FrontendConfig
from diacube.frontend.segments import SegmentPool, run_segmented
from diacube.relative_rotations import RelativeRotations
from diacube.streams import Log

CACHE_VERSION = "frontend-8-zoomed-grid-every-frame"
"""Bump when the frontend's output for the same input changes."""
MAX_CACHE_FILES = 8
"""Results kept per log; older ones (by file time) are removed when a new one is written."""
_FIELDS = ("t_ref_s", "t_test_s", "theta_meas_c", "cov_c_rad2", "confidence", "accepted")


def cache_path(log_path: Path, config: FrontendConfig) -> Path:
    """Where the result of ``config`` on ``log_path`` is cached."""
    log_path = Path(log_path)
    st = log_path.stat()
    text = json.dumps(
        {
            "version": CACHE_VERSION,
            "path": str(log_path.resolve()),
            "size": st.st_size,
            "mtime_ns": st.st_mtime_ns,
            "config": dataclasses.asdict(config),
        },
        sort_keys=True,
    )
    key = hashlib.sha256(text.encode()).hexdigest()[:16]
    return log_path.parent / f"{log_path.name}.diacube-cache" / f"frontend-{key}.npz"


def save_rotations(path: Path, rotations: RelativeRotations) -> None:
    """Write ``rotations`` as an npz file, atomically."""
    arrays = {name: getattr(rotations, name) for name in _FIELDS}
    arrays["reason"] = np.array(rotations.reason, dtype=str)
    arrays.update({f"component.{k}": v for k, v in rotations.components.items()})
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def load_rotations(path: Path) -> RelativeRotations:
    """Inverse of :func:`save_rotations`."""
    with np.load(path, allow_pickle=False) as z:
        comps = {k.split(".", 1)[1]: z[k] for k in z.files if k.startswith("component.")}
        return RelativeRotations(
            **{name: z[name] for name in _FIELDS},
            reason=tuple(str(r) for r in z["reason"]),
            components=comps,
        )


def load_or_run(
    log_path: Path,
    log: Log,
    config: FrontendConfig,
    progress: bool = True,
    pool: SegmentPool | None = None,
) -> RelativeRotations:
    """The frontend's rotations for ``log`` (read from ``log_path``), cached beside it.

    Args:
        log_path: the log's path (the cache's key).
        log: the log as read.
        config: frontend options.
        progress: show the frontend's progress.
        pool: a :class:`~diacube.frontend.segments.SegmentPool` fed while ``log`` was read,
            which finishes the run on a cache miss.

    Raises:
        EstimationError: the log has no camera stream.
    """
    if log.camera is None:
        raise EstimationError("log has no camera frames", str(log_path), "/camera")
    path = cache_path(Path(log_path), config)
    if path.is_file():
        try:
            return load_rotations(path)
        except (OSError, ValueError, KeyError):
            pass  # damaged cache file: recompute and replace it
    rotations = run_segmented(log.camera, config, progress=progress, pool=pool)
    try:
        save_rotations(path, rotations)
        _evict(path.parent)
    except OSError:
        pass  # read-only folder: no cache, same result
    return rotations


def _evict(folder: Path) -> None:
    """Remove all but the MAX_CACHE_FILES most recently written results in ``folder``."""
    files = sorted(folder.glob("frontend-*.npz"), key=lambda f: f.stat().st_mtime_ns)
    for stale in files[:-MAX_CACHE_FILES]:
        stale.unlink(missing_ok=True)
