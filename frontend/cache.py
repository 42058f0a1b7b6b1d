"""Frontend results cached beside the log, so a second smoothing run does not recompute.

Cache file: ``<log>.diacube-cache/frontend-<key>.npz``, ``key`` = SHA-256 (16 hex digits)
of the log file's resolved path, size and modification time (ns), the FrontendConfig
values and :data:`CACHE_VERSION`. Changing the log, the config or the frontend's
algorithm version therefore misses the cache. Written atomically; an unreadable cache file
is recomputed and replaced; an unwritable folder only skips caching. The folder keeps the
:data:`MAX_CACHE_FILES` most recently computed results (runs with other configs, or of an
earlier version of the log, would otherwise pile up); a hit leaves its file untouched.

A hit maps the rows from the file instead of reading them (:func:`load_rotations`): they
are file pages, resident only while read, never a copy in memory (docs/design.md §9).
"""

import dataclasses
import hashlib
import json
import struct
import zipfile
from pathlib import Path

import numpy as np

from diacube.atomic import atomic_path
from diacube.errors import EstimationError
from diacube.frontend.config import FrontendConfig
from diacube.frontend.segments import SegmentPool, run_segmented
from diacube.relative_rotations import RelativeRotations
from diacube.streams import Log

CACHE_VERSION = "frontend-9-tracked-windows"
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
    """Inverse of :func:`save_rotations`: every array a read-only mapping of its rows in
    the file (:func:`mapped_npz`), the reasons read into a tuple.

    Raises:
        OSError, ValueError, KeyError, zipfile.BadZipFile: not a file of
            :func:`save_rotations`.
    """
    arrays = mapped_npz(path)
    comps = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith("component.")}
    return RelativeRotations(
        **{name: arrays[name] for name in _FIELDS},
        reason=tuple(str(r) for r in arrays["reason"]),
        components=comps,
    )


_LOCAL_HEADER = b"PK\x03\x04"
"""Signature of a zip member's local header (30 bytes, then its name and extra field)."""
_LOCAL_HEADER_BYTES = 30


def mapped_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of the npz file at ``path`` by name, each a read-only ``np.memmap`` of
    its bytes in the file: ``np.savez`` stores every member uncompressed, as an .npy file
    (format 1.0 or 2.0), whose data follow its header. Nothing is read until a row is
    used; the pages read are file pages (dropped with ``madvise``, not copied). The zip's
    CRCs are not checked (the file is written atomically); sizes and headers are.

    Raises:
        ValueError: a member is compressed, not an .npy file, holds objects or runs past
            its end; zipfile.BadZipFile: not a zip file.
    """
    out = {}
    with open(path, "rb") as f, zipfile.ZipFile(f) as z:
        for info in z.infolist():
            name = info.filename
            if info.compress_type != zipfile.ZIP_STORED or not name.endswith(".npy"):
                raise ValueError(f"{path}: member {name} is not a stored .npy file")
            f.seek(info.header_offset)
            head = f.read(_LOCAL_HEADER_BYTES)
            if len(head) != _LOCAL_HEADER_BYTES or head[:4] != _LOCAL_HEADER:
                raise ValueError(f"{path}: member {name} has no local header")
            name_len, extra_len = struct.unpack("<HH", head[26:30])
            start = info.header_offset + _LOCAL_HEADER_BYTES + name_len + extra_len
            f.seek(start)
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"{path}: member {name} has .npy format {version}")
            if dtype.hasobject:
                raise ValueError(f"{path}: member {name} holds Python objects")
            offset = f.tell()
            nbytes = int(np.prod(shape)) * dtype.itemsize
            if offset + nbytes > start + info.file_size:
                raise ValueError(f"{path}: member {name} is shorter than its header says")
            order = "F" if fortran else "C"
            out[name[: -len(".npy")]] = (
                np.asarray(np.memmap(f, dtype, "r", offset, shape, order))
                if nbytes
                else np.zeros(shape, dtype, order=order)
            )
    return out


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
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            pass  # damaged cache file: recompute and replace it
    rotations = run_segmented(log.camera, config, progress=progress, pool=pool)
    try:
        save_rotations(path, rotations)
        _evict(path.parent)
    except OSError:
        return rotations  # read-only folder: no cache, same result
    return load_rotations(path)  # the rows as file pages, not held in memory to the end


def _evict(folder: Path) -> None:
    """Remove all but the MAX_CACHE_FILES most recently written results in ``folder``."""
    files = sorted(folder.glob("frontend-*.npz"), key=lambda f: f.stat().st_mtime_ns)
    for stale in files[:-MAX_CACHE_FILES]:
        stale.unlink(missing_ok=True)
