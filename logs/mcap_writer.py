"""Write ROS 2 messages and metadata records to an MCAP file, atomically.

The one writer of every diacube MCAP output (logs, estimates, frontend output)::

    from diacube.logs.mcap_writer import Ros2McapWriter, header

    with Ros2McapWriter("out.mcap") as w:
        w.write("/estimate/drift_dph", "geometry_msgs/msg/Vector3Stamped",
                {"header": header(t_ns, "body"), "vector": {"x": 1.0, "y": 2.0, "z": 3.0}},
                t_ns)
        w.metadata("diacube.sensors", spec.to_metadata())

Message dicts follow the ROS 2 field names; array fields are lists or bytes (not numpy
arrays). Schemas come from :mod:`diacube.logs.ros2_schemas` and are embedded in the file.
``t_ns`` is the MCAP log time and publish time (diacube sets it equal to the header stamp).
For long "header + float64" streams, :meth:`Ros2McapWriter.write_stamped` encodes a whole
array at once. The file appears at ``path`` only when the ``with`` block exits without an
exception (:func:`diacube.atomic.atomic_path`); on failure nothing is left there.

Why not ``mcap.writer.Writer``: it builds every record field by field in Python, about
14 µs per message, which made writing a 1-hour simulated log (2.9 M messages) take about
40 s. This writer produces the same MCAP layout (MCAP spec v0: header, schemas and
channels, zstd chunks each followed by its message indexes, metadata, data end, summary
with schemas, channels, statistics, chunk and metadata indexes, summary offsets, footer
with summary CRC) but lays out message records and message indexes with numpy, one
array per call. The mcap package's record classes write the few non-message records, and
``tests/logs`` reads the files back with ``mcap``'s own indexed reader and CRC checks.
"""

import contextlib
import os
import struct
import zlib
from pathlib import Path
from typing import Any, Self

import numpy as np

from diacube.atomic import atomic_path
from diacube.logs import cdr_fast, ros2_schemas

CHUNK_SIZE_BYTES = 4 * 1024 * 1024
"""Uncompressed chunk size target: large chunks compress better and read faster."""

ZSTD_LEVEL = 3
"""zstd compression level of the chunks (zstd's default)."""

_MAGIC = b"\x89MCAP0\r\n"
_OP_MESSAGE, _OP_MESSAGE_INDEX = 0x05, 0x07
_MSG_OVERHEAD = 9 + 22  # opcode + length, channel u16 + sequence u32 + log u64 + publish u64


def stamp(t_ns: int) -> dict[str, int]:
    """``builtin_interfaces/Time`` dict of an integer-ns time."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


def header(t_ns: int, frame_id: str) -> dict[str, Any]:
    """``std_msgs/Header`` dict."""
    return {"stamp": stamp(t_ns), "frame_id": frame_id}


def _record(rec) -> bytes:
    from mcap.data_stream import RecordBuilder

    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()


def _message_records(channel: int, t_ns: np.ndarray, payload: np.ndarray) -> np.ndarray:
    """(N, 31 + L) uint8: N message records of fixed payload length L."""
    n, size = payload.shape
    rec = np.empty((n, _MSG_OVERHEAD + size), dtype=np.uint8)
    rec[:, 0] = _OP_MESSAGE
    rec[:, 1:9] = np.frombuffer(struct.pack("<Q", 22 + size), np.uint8)
    rec[:, 9:11] = np.frombuffer(struct.pack("<H", channel), np.uint8)
    rec[:, 11:15] = 0
    times = np.ascontiguousarray(t_ns, dtype="<u8").view(np.uint8).reshape(n, 8)
    rec[:, 15:23] = times
    rec[:, 23:31] = times
    rec[:, 31:] = payload
    return rec


class _Chunk:
    """Message records of the chunk being built, with per-channel (time, offset) indexes."""

    def __init__(self) -> None:
        self.blocks: list[bytes] = []
        self.size = 0
        self.index: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        self.t_min: int | None = None
        self.t_max: int | None = None

    def add(self, channel: int, t_ns: np.ndarray, block: bytes, offsets: np.ndarray) -> None:
        self.index.setdefault(channel, []).append((t_ns, offsets + self.size))
        self.blocks.append(block)
        self.size += len(block)
        lo, hi = int(t_ns.min()), int(t_ns.max())
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)


class Ros2McapWriter:
    """Context manager writing a ROS 2 MCAP file atomically (see the module docstring).

    Args:
        path: output file; written to a temporary file beside it and renamed on success.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._stack = contextlib.ExitStack()
        self._f = None
        self._schemas: dict[str, int] = {}
        self._schema_records: list = []
        self._encoders: dict[str, Any] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._channel_records: list = []
        self._counts: dict[int, int] = {}
        self._chunk = _Chunk()
        self._chunk_indexes: list = []
        self._metadata_indexes: list = []
        self._t_min: int | None = None
        self._t_max: int | None = None

    def __enter__(self) -> Self:
        from mcap.records import Header

        tmp = self._stack.enter_context(atomic_path(self.path))
        self._f = self._stack.enter_context(open(tmp, "wb"))
        self._f.write(_MAGIC)
        self._f.write(_record(Header(profile="ros2", library="diacube")))
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._finish()
        finally:
            self._stack.__exit__(exc_type, exc, tb)

    def _schema(self, schema_name: str) -> int:
        schema_id = self._schemas.get(schema_name)
        if schema_id is None:
            from mcap.records import Schema
            from mcap.well_known import SchemaEncoding

            schema_id = len(self._schemas) + 1
            rec = Schema(
                id=schema_id,
                name=schema_name,
                encoding=SchemaEncoding.ROS2,
                data=ros2_schemas.msgdef(schema_name).encode(),
            )
            self._f.write(_record(rec))
            self._schema_records.append(rec)
            self._schemas[schema_name] = schema_id
        return schema_id

    def _channel(self, topic: str, schema_name: str) -> int:
        entry = self._channels.get(topic)
        if entry is None:
            from mcap.records import Channel

            schema_id = self._schema(schema_name)
            rec = Channel(
                id=len(self._channels) + 1,
                topic=topic,
                message_encoding="cdr",
                metadata={},
                schema_id=schema_id,
            )
            self._f.write(_record(rec))
            self._channel_records.append(rec)
            self._counts[rec.id] = 0
            entry = self._channels[topic] = (rec.id, schema_name)
        if entry[1] != schema_name:
            raise ValueError(f"{topic}: already written as {entry[1]}, not {schema_name}")
        return entry[0]

    def _encoder(self, schema_name: str):
        encoder = self._encoders.get(schema_name)
        if encoder is None:
            from mcap_ros2._dynamic import serialize_dynamic

            types = serialize_dynamic(schema_name, ros2_schemas.msgdef(schema_name))
            encoder = self._encoders[schema_name] = types[schema_name]
        return encoder

    def _add(self, channel: int, t_ns: np.ndarray, records: np.ndarray | bytes, count: int) -> None:
        """Append message records (one array of equal-size records, or one record)."""
        if isinstance(records, bytes):
            self._chunk.add(channel, t_ns, records, np.zeros(1, np.int64))
        else:
            size = records.shape[1]
            start = 0
            while start < len(records):
                room = max(1, (CHUNK_SIZE_BYTES - self._chunk.size) // size)
                stop = min(len(records), start + room)
                offsets = np.arange(stop - start, dtype=np.int64) * size
                self._chunk.add(channel, t_ns[start:stop], records[start:stop].tobytes(), offsets)
                start = stop
                if self._chunk.size >= CHUNK_SIZE_BYTES:
                    self._flush_chunk()
        self._counts[channel] += count
        lo, hi = int(np.min(t_ns)), int(np.max(t_ns))
        self._t_min = lo if self._t_min is None else min(self._t_min, lo)
        self._t_max = hi if self._t_max is None else max(self._t_max, hi)
        if self._chunk.size >= CHUNK_SIZE_BYTES:
            self._flush_chunk()

    def write(self, topic: str, schema_name: str, msg: dict[str, Any], t_ns: int) -> None:
        """Write one message (generic CDR encoder, about 30 µs per message).

        Args:
            topic: channel topic, e.g. '/camera/image/compressed'.
            schema_name: a type of :data:`diacube.logs.ros2_schemas.SCHEMA_NAMES`.
            msg: the message as nested dicts with ROS 2 field names.
            t_ns: log time, integer ns (set it to the header stamp).
        """
        channel = self._channel(topic, schema_name)
        data = self._encoder(schema_name)(msg)
        t = int(t_ns)
        rec = struct.pack("<BQHIQQ", _OP_MESSAGE, 22 + len(data), channel, 0, t, t) + data
        self._add(channel, np.array([t], np.int64), rec, 1)

    def write_stamped(
        self, topic: str, schema_name: str, t_ns: np.ndarray, frame_id: str, values: np.ndarray
    ) -> None:
        """Write N "header + float64" messages from arrays (fast path, one call per topic).

        Args:
            topic: channel topic.
            schema_name: 'sensor_msgs/msg/Imu' (values (N, 37) in field order),
                'geometry_msgs/msg/Vector3Stamped' ((N, 3) x y z) or
                'geometry_msgs/msg/QuaternionStamped' ((N, 4) x y z w).
            t_ns: header stamps and log times, integer ns, (N,), non-negative.
            frame_id: header frame id.
            values: (N, m) float64.
        """
        m = cdr_fast.N_DOUBLES[schema_name]
        t_ns = np.asarray(t_ns, dtype=np.int64)
        values = np.asarray(values, dtype=float)
        if values.ndim != 2 or values.shape[1] != m or len(values) != len(t_ns):
            raise ValueError(f"{topic}: expected values of shape ({len(t_ns)}, {m})")
        if len(t_ns) == 0:
            return
        if t_ns.min() < 0:
            raise ValueError(f"{topic}: negative log time")
        channel = self._channel(topic, schema_name)
        payload = cdr_fast.encode_array(t_ns, frame_id, values)
        self._add(channel, t_ns, _message_records(channel, t_ns, payload), len(t_ns))

    def metadata(self, name: str, record: dict[str, str]) -> None:
        """Write an MCAP metadata record (string keys and values)."""
        from mcap.records import Metadata, MetadataIndex

        data = _record(Metadata(name=name, metadata=dict(record)))
        self._metadata_indexes.append(
            MetadataIndex(offset=self._f.tell(), length=len(data), name=name)
        )
        self._f.write(data)

    def _flush_chunk(self) -> None:
        chunk = self._chunk
        if not chunk.blocks:
            return
        import zstandard
        from mcap.records import Chunk, ChunkIndex

        raw = b"".join(chunk.blocks)
        compressed = zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(raw)
        start = self._f.tell()
        rec = _record(
            Chunk(
                compression="zstd",
                data=compressed,
                message_start_time=chunk.t_min,
                message_end_time=chunk.t_max,
                uncompressed_crc=zlib.crc32(raw),
                uncompressed_size=len(raw),
            )
        )
        self._f.write(rec)
        index_offsets = {}
        index_start = self._f.tell()
        for channel, parts in chunk.index.items():
            times = np.concatenate([p[0] for p in parts])
            offsets = np.concatenate([p[1] for p in parts])
            order = np.argsort(times, kind="stable")
            pairs = np.empty((len(times), 2), dtype="<u8")
            pairs[:, 0] = times[order]
            pairs[:, 1] = offsets[order]
            body = struct.pack("<HI", channel, 16 * len(times)) + pairs.tobytes()
            index_offsets[channel] = self._f.tell()
            self._f.write(struct.pack("<BQ", _OP_MESSAGE_INDEX, len(body)) + body)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=chunk.t_min,
                message_end_time=chunk.t_max,
                chunk_start_offset=start,
                chunk_length=len(rec),
                message_index_offsets=index_offsets,
                message_index_length=self._f.tell() - index_start,
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=len(raw),
            )
        )
        self._chunk = _Chunk()

    def _finish(self) -> None:
        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset

        self._flush_chunk()
        self._f.write(_record(DataEnd(data_section_crc=0)))
        summary_start = self._f.tell()
        groups = [
            (Opcode.SCHEMA, self._schema_records),
            (Opcode.CHANNEL, self._channel_records),
            (
                Opcode.STATISTICS,
                [
                    Statistics(
                        message_count=sum(self._counts.values()),
                        schema_count=len(self._schema_records),
                        channel_count=len(self._channel_records),
                        attachment_count=0,
                        metadata_count=len(self._metadata_indexes),
                        chunk_count=len(self._chunk_indexes),
                        message_start_time=self._t_min or 0,
                        message_end_time=self._t_max or 0,
                        channel_message_counts=dict(self._counts),
                    )
                ],
            ),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        summary = bytearray()
        offsets = []
        for opcode, records in groups:
            if not records:
                continue
            data = b"".join(_record(r) for r in records)
            offsets.append(SummaryOffset(opcode, summary_start + len(summary), len(data)))
            summary += data
        offset_start = summary_start + len(summary)
        summary += b"".join(_record(o) for o in offsets)
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start)
        crc = zlib.crc32(bytes(summary) + footer_head)
        self._f.write(bytes(summary))
        self._f.write(_record(Footer(summary_start, offset_start, crc)))
        self._f.write(_MAGIC)
