"""Encoded camera frames read from the log file on demand, not held in memory.

:class:`EncodedFrames` is the ``data`` of the :class:`~diacube.streams.CameraFrames` that
:func:`diacube.logs.reader.open_log` returns: a sequence of ``bytes`` (one JPEG/PNG per
frame) whose items are read from the MCAP file when asked for. Iterating reads the frames
in time order, each chunk once (:func:`~diacube.logs.mcap_scan.read_payloads`), so memory
holds one chunk (a few MB) whatever the log's length. A slice is again lazy, and the object
pickles as its file locations (worker processes read their own frames).
"""

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from diacube.logs.mcap_scan import PayloadLocations, read_payloads


@dataclass(frozen=True, eq=False)
class EncodedFrames(Sequence[bytes]):
    """Lazy encoded frames at ``locations`` (see the module docstring)."""

    locations: PayloadLocations

    def __len__(self) -> int:
        return len(self.locations)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return EncodedFrames(self.locations.select(np.arange(len(self))[index]))
        k = range(len(self))[index]
        return next(read_payloads(self.locations.select(np.array([k]))))

    def __iter__(self) -> Iterator[bytes]:
        return read_payloads(self.locations)

    @property
    def nbytes(self) -> int:
        """Total encoded size of the frames, bytes."""
        return int(self.locations.length.sum())
