"""Rows of a log-long array held only over a sliding span (docs/design.md §5).

The fixed-lag window's per-keyframe, per-interval and per-block arrays (linearisation
points, estimates, preintegrations) are indexed by their row in the whole log but only rows
``lo <= r < hi`` exist: new rows are appended at ``hi`` as the window grows, and the rows
before ``lo`` are released as the window's past leaves, so the memory is that of the
window's span, not of the log.
"""

import numpy as np

MIN_CAPACITY = 64
"""Rows allocated at least when the buffer grows (it doubles past that)."""


class SlidingRows:
    """Rows ``lo..hi-1`` of an array of rows of ``row_shape``, indexed by their row number.

    ``a[r]``, ``a[r0:r1]``, ``a[rows]`` (an integer array) and those with further indices
    (``a[rows, 3:6]``) read or write like on the whole array; a row outside ``lo..hi-1``
    raises :class:`IndexError`. :meth:`extend` appends rows (set to ``fill``),
    :meth:`release` drops the first ones.

    Args:
        row_shape: shape of one row (``()`` for one value per row).
        fill: value of appended rows.
        dtype: the rows' dtype.
    """

    def __init__(self, row_shape: tuple[int, ...] = (), fill: float = 0.0, dtype=np.float64):
        self.fill = fill
        self.lo = self.hi = 0
        self._off = 0
        self._buf = np.full((MIN_CAPACITY, *row_shape), fill, dtype=dtype)

    def extend(self, hi: int) -> None:
        """Rows up to ``hi - 1`` exist (new ones set to ``fill``)."""
        if hi <= self.hi:
            return
        n = hi - self.lo
        if self._off + n > len(self._buf):
            cap = max(len(self._buf), 2 * n, MIN_CAPACITY)
            buf = np.full((cap, *self._buf.shape[1:]), self.fill, dtype=self._buf.dtype)
            buf[: self.hi - self.lo] = self._buf[self._off : self._off + self.hi - self.lo]
            self._buf, self._off = buf, 0
        else:
            self._buf[self._off + self.hi - self.lo : self._off + n] = self.fill
        self.hi = hi

    def release(self, lo: int) -> None:
        """Drop the rows before ``lo``."""
        lo = min(max(lo, self.lo), self.hi)
        self._off += lo - self.lo
        self.lo = lo
        if self._off > len(self._buf) // 2 and len(self._buf) > MIN_CAPACITY:
            n = self.hi - self.lo
            buf = np.full(
                (max(2 * n, MIN_CAPACITY), *self._buf.shape[1:]), self.fill, self._buf.dtype
            )
            buf[:n] = self._buf[self._off : self._off + n]
            self._buf, self._off = buf, 0

    def _rows(self, rows):
        """Buffer index of log rows ``rows`` (an int, a slice without step, an int array)."""
        if isinstance(rows, (int, np.integer)):
            if not self.lo <= rows < self.hi:
                raise IndexError(f"row {rows} outside {self.lo}:{self.hi}")
            return int(rows) - self.lo + self._off
        if isinstance(rows, slice):
            start = self.lo if rows.start is None else rows.start
            stop = self.hi if rows.stop is None else rows.stop
            if rows.step is not None or start < self.lo or stop > self.hi:
                raise IndexError(f"rows {start}:{stop} outside {self.lo}:{self.hi}")
            return slice(start - self.lo + self._off, max(stop, start) - self.lo + self._off)
        idx = np.asarray(rows)
        if idx.dtype == bool or not np.issubdtype(idx.dtype, np.integer):
            raise IndexError(f"rows must be integers, got {idx.dtype}")
        if idx.size and (idx.min() < self.lo or idx.max() >= self.hi):
            raise IndexError(f"rows {idx.min()}..{idx.max()} outside {self.lo}:{self.hi}")
        return idx - self.lo + self._off

    def _key(self, key):
        if isinstance(key, tuple):
            return (self._rows(key[0]), *key[1:])
        return self._rows(key)

    def __getitem__(self, key) -> np.ndarray:
        return self._buf[self._key(key)]

    def __setitem__(self, key, value) -> None:
        self._buf[self._key(key)] = value

    @property
    def nbytes(self) -> int:
        """Bytes allocated (the span's rows and the room to grow)."""
        return self._buf.nbytes
