"""Arrays parked in an unlinked temporary file and memory-mapped read-only.

A long log's truth (time, attitude matrix and rate: 104 B per sample, 71 MiB per hour at
200 Hz) is read with the log but only compared after the solve (docs/design.md §9). It is
written block by block to a temporary file that is unlinked at once (the mapping keeps it
alive; nothing is left behind, even after a crash), so its pages are in memory only while
they are read, not during the solve. Small arrays stay in memory.

A stream of unknown length (a log's gyro and truth streams as the reader decodes them, chunk
by chunk) is appended to such a file with :class:`Appender`: rows go straight to the file, so
the stream is never held in memory whole nor copied to be assembled.
"""

import dataclasses
import mmap
import os
import tempfile
from collections.abc import Iterable

import numpy as np

SPILL_MIN_BYTES = 8 * 1024 * 1024
"""Arrays smaller than this (about 13 minutes of truth attitude at 200 Hz) stay in memory."""


def spilled(
    shape: tuple[int, ...],
    blocks: Iterable[np.ndarray],
    min_bytes: int | None = None,
    dtype=np.float64,
) -> np.ndarray:
    """An array of ``shape`` made of ``blocks`` (consecutive along the first axis), through
    an :class:`Appender`.

    Args:
        shape: shape of the whole array.
        blocks: its parts in order, each of shape ``(n_i, *shape[1:])``.
        min_bytes: below this size the array is assembled in memory (default
            :data:`SPILL_MIN_BYTES`).
        dtype: the array's dtype (float64 by default).

    Returns:
        A read-only array backed by an unlinked temporary file (or an in-memory array).

    Raises:
        ValueError: the blocks do not add up to ``shape``.
    """
    appender = Appender(tuple(shape[1:]), dtype, min_bytes)
    for block in blocks:
        appender.append(block)
    out = appender.array()
    if out.shape != tuple(shape):
        raise ValueError(f"spilled blocks make {out.shape}, expected {tuple(shape)}")
    return out


def _unlinked_file() -> int:
    """Descriptor of a new temporary file already unlinked (gone with its last mapping)."""
    fd, path = tempfile.mkstemp(prefix="diacube-spill-", suffix=".bin")
    os.unlink(path)
    return fd


def empty(shape: tuple[int, ...], min_bytes: int | None = None) -> np.ndarray:
    """A writable float64 array of ``shape``, backed by an unlinked temporary file when it
    has at least ``min_bytes`` (default :data:`SPILL_MIN_BYTES`), else in memory.

    A filled block's pages are dropped with :func:`evict` (they are kept in the file, so
    memory holds only the block being filled, whatever the array's length).
    """
    nbytes = int(np.prod(shape)) * 8
    if nbytes == 0 or nbytes < (SPILL_MIN_BYTES if min_bytes is None else min_bytes):
        return np.empty(shape)
    fd = _unlinked_file()
    try:
        os.ftruncate(fd, nbytes)
        mapped = mmap.mmap(fd, nbytes, access=mmap.ACCESS_WRITE)
    finally:
        os.close(fd)
    return np.frombuffer(mapped, dtype=np.float64).reshape(shape)


def zeros(shape: tuple[int, ...], min_bytes: int | None = None) -> np.ndarray:
    """A zeroed :func:`empty` array. The file mapping is shared: a process forked after its
    creation reads and writes the same rows (``min_bytes=0`` puts every non-empty array in
    a file, for arrays two processes fill)."""
    out = empty(shape, min_bytes)
    if _mapping(out) is None:
        out[...] = 0.0  # a new file reads as zeros already
    return out


class Appender:
    """Rows of one dtype appended block by block; :meth:`array` gives them as one array.

    The first :data:`SPILL_MIN_BYTES` (or ``min_bytes``) are kept in memory; past that
    every row is written to an unlinked temporary file, which :meth:`array` maps read-only
    (pages resident only while read, dropped with :func:`evict`).

    Args:
        row_shape: shape of one row (``()`` for a 1-D array).
        dtype: the rows' dtype.
        min_bytes: size from which rows go to a file (default :data:`SPILL_MIN_BYTES`).
    """

    def __init__(
        self, row_shape: tuple[int, ...], dtype=np.float64, min_bytes: int | None = None
    ) -> None:
        self.row_shape = tuple(row_shape)
        self.dtype = np.dtype(dtype)
        self.min_bytes = SPILL_MIN_BYTES if min_bytes is None else min_bytes
        self.rows = 0
        self._parts: list[np.ndarray] = []
        self._held = 0
        self._file = None

    def append(self, block: np.ndarray) -> None:
        """Append ``block``, shape ``(n, *row_shape)`` (cast to the dtype)."""
        block = np.ascontiguousarray(block, dtype=self.dtype)
        if block.shape[1:] != self.row_shape:
            raise ValueError(f"block rows {block.shape[1:]}, expected {self.row_shape}")
        self.rows += len(block)
        if self._file is not None:
            self._file.write(block.tobytes())
            return
        self._parts.append(block)
        self._held += block.nbytes
        if self._held and self._held >= self.min_bytes:
            self._file = os.fdopen(_unlinked_file(), "w+b")
            for part in self._parts:
                self._file.write(part.tobytes())
            self._parts = []

    def array(self) -> np.ndarray:
        """The rows appended, ``(rows, *row_shape)``: in memory, or mapped from the file
        (read-only); the appender is closed."""
        shape = (self.rows, *self.row_shape)
        if self._file is None:
            parts, self._parts = self._parts, []
            if not parts:
                return np.zeros(shape, self.dtype)
            return parts[0] if len(parts) == 1 else np.concatenate(parts)
        f, self._file = self._file, None
        with f:
            f.flush()
            mapped = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        return np.frombuffer(mapped, dtype=self.dtype).reshape(shape)


MAPPED_AROUND_BYTES = 2 * 1024 * 1024
"""A read fault on a file mapping maps more than the page it touches: the kernel's
fault-around maps the already-cached pages of the 64 KiB around it, and a large page-cache
folio (ext4 and other file systems on recent kernels: up to 2 MiB, aligned in the file,
which a mapping from an offset, e.g. an ``np.memmap`` of an npz member, need not be; a file
written in large blocks is cached in them) is mapped whole. So reading a block maps up to
this much of the rows before and after it, and :func:`evict` drops that much around the
rows too."""


def _mapping(array: np.ndarray):
    """The ``mmap`` behind ``array`` (through views and memoryviews), else None."""
    base, seen = array, set()
    while base is not None and not isinstance(base, mmap.mmap) and id(base) not in seen:
        seen.add(id(base))
        base = base.obj if isinstance(base, memoryview) else getattr(base, "base", None)
    return base if isinstance(base, mmap.mmap) else None


def evict(array: np.ndarray, start: int = 0, stop: int | None = None) -> None:
    """Drop the resident pages of rows ``start:stop`` of a :func:`spilled` array (they are
    read again from the file if needed); nothing for an in-memory array.

    Every page holding part of the rows is dropped (``madvise(MADV_DONTNEED)``), and the
    :data:`MAPPED_AROUND_BYTES` before and after them: the mapping is shared with the file,
    so a page is read back (with what was written to it) when touched again, and blocks read
    and dropped one after another, in any order, leave no page behind.
    """
    base = _mapping(array)
    if not isinstance(base, mmap.mmap) or len(array) == 0:
        return
    stop = len(array) if stop is None else min(stop, len(array))
    if stop <= start:
        return
    origin = np.frombuffer(base, dtype=np.uint8).ctypes.data
    row = array.strides[0]
    first = array.ctypes.data - origin + start * row
    last = array.ctypes.data - origin + stop * row
    page, around = mmap.PAGESIZE, MAPPED_AROUND_BYTES
    first = max(0, first - around) // page * page
    last = min(-(-(last + around) // page) * page, len(base))
    if last > first:
        base.madvise(mmap.MADV_DONTNEED, first, last - first)


def evict_fields(record, start: int = 0, stop: int | None = None) -> None:
    """:func:`evict` rows ``start:stop`` of every array field of the dataclass ``record``
    (a result's per-keyframe arrays, views of a solver's file-backed ones)."""
    for field in dataclasses.fields(record):
        value = getattr(record, field.name)
        if isinstance(value, np.ndarray):
            evict(value, start, stop)


def resident_kib() -> int:
    """Resident KiB of this process's mappings of spill files (``/proc/self/smaps``; 0
    where that is not available): what :func:`evict` has not dropped."""
    total, name = 0, ""
    try:
        with open("/proc/self/smaps") as f:
            for line in f:
                fields = line.split()
                if not fields[0].endswith(":"):
                    name = " ".join(fields[5:])
                elif fields[0] == "Rss:" and "diacube-spill-" in name:
                    total += int(fields[1])
    except OSError:
        return 0
    return total
