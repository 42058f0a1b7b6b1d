"""One linear pass over MCAP files: schemas, channels, raw messages and metadata.

Used by the log reader and ``diacube inspect``. Reading linearly (not through the summary
index) makes one code path for complete, unindexed and truncated files, and lets the reader
salvage the messages that precede a truncation or a corrupt chunk instead of failing: the
scan stops at the first unreadable record and says so in :attr:`Scan.salvage` (the reader
turns it into a warning; nothing after that point is read). A file that does not start with
the MCAP magic, or that has no readable record at all, is a :class:`LogFormatError`.

Chunks are decompressed here (zstd, lz4 or none) and their CRC is checked; message records
inside are parsed with ``struct`` directly, which is about 3x faster than building
``mcap.records.Message`` objects.

Memory is bounded by what is kept, not by the file: records are read one at a time (a chunk,
at most a few MB, is the largest), fixed-layout topics can be decoded chunk by chunk into
their float64 values (:attr:`TopicData.decoder`), and a topic of large payloads (camera
images) can be *located* instead of kept: a short prefix of each payload (its header) and
where the payload lies in the file go to the topic's sink as they are read
(:class:`PayloadLocations`, read back with :func:`read_payloads`).

A rosbag2 folder (``metadata.yaml`` plus ``.mcap`` files) is accepted wherever a file is:
:func:`mcap_files` lists its files in ``relative_file_paths`` order.
"""

import contextlib
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

import numpy as np

from diacube.errors import LogFormatError

_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_METADATA, _OP_FOOTER = (
    0x03,
    0x04,
    0x05,
    0x06,
    0x0C,
    0x02,
)
_MSG_HEAD = struct.Struct("<HIQQ")
_RECORD_OVERHEAD = 9 + 22
"""Bytes of a message record before its payload: opcode, length, channel to publish time."""


PREFIX_BYTES = 512
"""Bytes kept from the start of each payload of a located topic (its CDR header)."""

Decoder = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray] | None]
"""Decodes an (n, size) uint8 block of equal-size payloads into (t_ns (n,), values (n, m)),
or returns None when the block is not of its layout (the block is then kept raw)."""

Sink = Callable[["TopicData", object], None]
"""Receives each stored item of a kept topic as it is read, instead of the topic keeping it:
a decoded ``(t_ns, values)`` block or a raw (n, size) uint8 block (:meth:`TopicData.parts`);
for a located topic, ``(locations (n, 4) int64, prefixes)``: per message its file index,
chunk position, payload offset and length, and its first :data:`PREFIX_BYTES`."""

RecordHook = Callable[["Scan"], None]
"""Called with the scan so far after each top-level record (a chunk, a message, a
definition) has been read: lets a reader act on what is known before the file's end."""


@dataclass(frozen=True, eq=False)
class PayloadLocations:
    """Where the payloads of one topic lie in the files of a log (file order).

    Attributes:
        files: the log's files.
        file_index: (M,) index into ``files``.
        chunk_pos: (M,) file offset of the chunk record holding the payload, -1 when the
            message record is outside any chunk.
        offset: (M,) payload offset in the decompressed chunk records (or in the file).
        length: (M,) payload length, bytes.
    """

    files: tuple[Path, ...]
    file_index: np.ndarray
    chunk_pos: np.ndarray
    offset: np.ndarray
    length: np.ndarray

    def __len__(self) -> int:
        return len(self.offset)

    def select(self, index: np.ndarray, skip: np.ndarray | None = None) -> "PayloadLocations":
        """The locations of messages ``index``, each moved ``skip`` bytes into its payload."""
        skip = np.zeros(len(index), np.int64) if skip is None else np.asarray(skip, np.int64)
        return PayloadLocations(
            self.files,
            self.file_index[index],
            self.chunk_pos[index],
            self.offset[index] + skip,
            self.length[index] - skip,
        )


@dataclass
class TopicData:
    """Raw messages of one topic, in file order.

    Payloads are stored in blocks: a ``bytes`` object for a single message, or an
    ``(n, size)`` uint8 array for a run of equal-size messages (how diacube's own writer
    lays out fixed-size streams); :meth:`blocks` and :meth:`messages` give either view.
    With a :attr:`decoder`, blocks it decodes are stored as ``(t_ns, values)`` instead
    (:meth:`parts`). A located topic hands :data:`PREFIX_BYTES` of each payload and its
    place in the file to its :attr:`sink` (:data:`Sink`) and keeps nothing.

    Attributes:
        schema_name: ROS 2 type name of the channel's schema ('' when schemaless).
        schema_encoding: e.g. 'ros2msg'.
        schema_text: the embedded definition.
        message_encoding: e.g. 'cdr'.
        keep: whether payloads are kept (else only log times).
        locate: hand payload prefixes and locations to the sink instead of keeping payloads.
        decoder: decodes blocks of payloads as they are read (None = keep them raw).
        sink: receives each item instead of the topic storing it (None = stored).
        times: keep the log times (:meth:`log_time_ns`); else only :attr:`count`.
    """

    schema_name: str
    schema_encoding: str
    schema_text: str
    message_encoding: str
    keep: bool = True
    locate: bool = False
    decoder: Decoder | None = None
    sink: Sink | None = None
    times: bool = True
    _times: list = field(default_factory=list)
    _data: list = field(default_factory=list)
    count: int = 0

    def add_one(self, log_time: int, payload: bytes, where: tuple[int, int, int]) -> None:
        if self.times:
            self._times.append(np.array([log_time], np.uint64))
        self._store(np.frombuffer(payload, np.uint8)[None, :], payload, where, 1)
        self.count += 1

    def add_run(self, log_times: np.ndarray, payloads: np.ndarray, where: tuple):
        """``where``: (file index, chunk position, payload offset), the offset of the first
        of contiguous records or an (n,) array of each record's payload offset."""
        if self.times:
            self._times.append(log_times)
        self._store(payloads, None, where, len(log_times))
        self.count += len(log_times)

    def _store(self, block: np.ndarray, one: bytes | None, where, n: int) -> None:
        if self.locate:
            size = block.shape[1]
            file_index, chunk_pos, offset = where
            locs = np.empty((n, 4), np.int64)
            locs[:, 0], locs[:, 1] = file_index, chunk_pos
            if np.ndim(offset) == 0:  # a contiguous run of records from ``offset``
                offset = offset + np.arange(n) * (size + _RECORD_OVERHEAD)
            locs[:, 2] = offset
            locs[:, 3] = size
            if self.sink is not None:
                self.sink(self, (locs, [row[:PREFIX_BYTES].tobytes() for row in block]))
        elif self.keep:
            decoded = self.decoder(block) if self.decoder is not None else None
            if self.sink is not None:
                self.sink(self, decoded if decoded is not None else block)
            elif decoded is not None:
                self._data.append(decoded)
            else:
                self._data.append(one if one is not None else block)

    def log_time_ns(self) -> np.ndarray:
        """MCAP log times, int64 ns, file order."""
        if not self.times:
            raise ValueError("the log times of this topic were not kept")
        if not self._times:
            return np.zeros(0, np.int64)
        return np.concatenate(self._times).astype(np.int64)

    def parts(self) -> list:
        """Stored items in file order: ``(t_ns, values)`` tuples (decoded blocks) or raw
        blocks as (n, size) uint8 arrays."""
        return [
            np.frombuffer(b, np.uint8)[None, :] if isinstance(b, bytes) else b for b in self._data
        ]

    def blocks(self) -> list[np.ndarray]:
        """Payloads as (n, size) uint8 arrays (a single message is a (1, size) block)."""
        if self.decoder is not None or self.locate:
            raise ValueError("payloads of a decoded or located topic are not kept raw")
        return self.parts()

    def messages(self) -> list[bytes]:
        """Payloads, one ``bytes`` per message."""
        out: list[bytes] = []
        for b in self.blocks():
            out.extend(row.tobytes() for row in b)
        return out


@dataclass
class Scan:
    """Result of scanning one log (one or more MCAP files).

    Attributes:
        files: the files read.
        topics: per topic, its raw messages.
        metadata: metadata records by name (later records of the same name win).
        salvage: per file that could not be read to the end, why, where and how many
            messages were recovered before that point.
        profile: MCAP header profile of the first file.
    """

    files: list[Path]
    topics: dict[str, TopicData] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    salvage: list[str] = field(default_factory=list)
    profile: str = ""


def mcap_files(path: str | Path) -> list[Path]:
    """The MCAP files of ``path``: the file itself, or the files of a rosbag2 folder.

    Raises:
        LogFormatError: missing path, folder without MCAP files, non-MCAP rosbag2 storage.
    """
    path = Path(path)
    if not path.exists():
        raise LogFormatError("no such file or folder", str(path))
    if path.is_file():
        return [path]
    meta = path / "metadata.yaml"
    if meta.is_file():
        import yaml

        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            storage = info.get("storage_identifier", "mcap")
            rel = info.get("relative_file_paths") or []
            compression = info.get("compression_mode") or ""
        except (yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
            raise LogFormatError(f"unreadable rosbag2 metadata ({exc})", str(meta)) from exc
        if storage != "mcap":
            raise LogFormatError(
                f"rosbag2 storage {storage!r} is not supported (only mcap)", str(meta)
            )
        if compression.upper() == "FILE":
            raise LogFormatError(
                "file-compressed rosbag2 is not supported (decompress it first)", str(meta)
            )
        files = [path / r for r in rel]
        missing = [f for f in files if not f.is_file()]
        if missing:
            raise LogFormatError("file listed in metadata.yaml is missing", str(missing[0]))
        if files:
            return files
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise LogFormatError("folder holds no .mcap file", str(path))
    return files


def scan(
    path: str | Path,
    keep_data: set[str] | None = None,
    locate: set[str] | None = None,
    decoders: dict[str, Decoder] | None = None,
    sinks: dict[str, Sink] | None = None,
    times: bool = True,
    on_record: RecordHook | None = None,
) -> Scan:
    """Read every record of the log at ``path``, one record at a time.

    Args:
        path: an .mcap file or a rosbag2 folder.
        keep_data: topics whose payloads to keep (None = all topics); log times are kept
            for every topic.
        locate: topics whose payloads are located, not kept (:class:`TopicData`).
        decoders: per topic, a decoder applied to its blocks as they are read.
        sinks: per kept or located topic, where its items go as they are read (else kept).
        times: keep every topic's log times (else only the message counts).
        on_record: called with the scan so far after each top-level record.

    Raises:
        LogFormatError: not an MCAP file, or nothing readable (naming the file).
    """
    result = Scan(files=mcap_files(path))
    opts = _Options(keep_data, locate or set(), decoders or {}, sinks or {}, times, on_record)
    for index, file in enumerate(result.files):
        _scan_file(index, file, opts, result)
    return result


@dataclass(frozen=True)
class _Options:
    keep_data: set[str] | None
    locate: set[str]
    decoders: dict[str, Decoder]
    sinks: dict[str, Sink]
    times: bool
    on_record: RecordHook | None


class _HookFailed(Exception):
    """An exception of :attr:`_Options.on_record`, carried past the damage handler."""

    def __init__(self, error: Exception):
        super().__init__(str(error))
        self.error = error


def _call_hook(hook: RecordHook, out: Scan) -> None:
    try:
        hook(out)
    except Exception as exc:
        raise _HookFailed(exc) from exc


def _read_exact(f, n: int) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise EOFError(f"record of {n} bytes cut off")
    return data


def _scan_file(index: int, file: Path, opts: _Options, out: Scan) -> None:
    with open(file, "rb") as f:
        if f.read(8) != _MAGIC:
            raise LogFormatError("not an MCAP file (bad magic)", str(file))
        end = f.seek(0, 2)
        f.seek(8)
        schemas: dict[int, tuple[str, str, str]] = {}
        channels: dict[int, TopicData] = {}
        n_messages = 0
        pos = 8
        footer = False
        try:
            while pos < end:
                if pos + 9 > end:
                    raise EOFError("record header cut off")
                head = _read_exact(f, 9)
                op = head[0]
                (length,) = struct.unpack_from("<Q", head, 1)
                if pos + 9 + length > end:
                    raise EOFError(f"record of {length} bytes cut off")
                if op == _OP_FOOTER:
                    footer = True
                    break
                if op in (_OP_CHUNK, _OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL, _OP_METADATA, 0x01):
                    body = _read_exact(f, length)
                else:
                    f.seek(length, 1)
                    body = b""
                if op == _OP_CHUNK:
                    data = _chunk_records(body)
                    n_messages += _read_records(data, schemas, channels, opts, out, (index, pos))
                elif op == _OP_MESSAGE:
                    n_messages += _read_message(
                        body, 0, length, channels, (index, -1, pos + _RECORD_OVERHEAD)
                    )
                elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_METADATA):
                    _read_definition(op, body, schemas, channels, opts, out)
                elif op == 0x01 and not out.profile:
                    from mcap.data_stream import ReadDataStream
                    from mcap.records import Header

                    out.profile = Header.read(ReadDataStream(BytesIO(body))).profile
                pos += 9 + length
                if opts.on_record is not None:
                    _call_hook(opts.on_record, out)
            if not footer:
                raise EOFError("no footer")
        except LogFormatError:  # a sink's verdict on the content, not damage
            raise
        except _HookFailed as failed:  # the caller's own error, not damage
            raise failed.error from None
        except Exception as exc:  # any parse failure of a damaged file: salvage what precedes
            if pos == 8:
                raise LogFormatError(f"not a readable MCAP file ({exc})", str(file)) from exc
            out.salvage.append(
                f"{file}: truncated or corrupt at byte {pos} of {end} ({exc}); "
                f"kept the {n_messages} messages before it"
            )


def _chunk_records(body: bytes) -> bytes:
    """The decompressed, CRC-checked records of a chunk record's body."""
    # Chunk: start u64, end u64, uncompressed_size u64, crc u32, compression str, records.
    _, _, size, crc = struct.unpack_from("<QQQI", body, 0)
    (clen,) = struct.unpack_from("<I", body, 28)
    compression = body[32 : 32 + clen].decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    rstart = 40 + clen
    if rstart + rlen > len(body):
        raise ValueError("chunk records overrun the chunk")
    records = memoryview(body)[rstart : rstart + rlen]
    if compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(records, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(records)
    elif compression == "":
        data = bytes(records)
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(data) != size:
        raise ValueError("chunk decompressed to the wrong size")
    if crc != 0 and zlib.crc32(data) != crc:
        raise ValueError("chunk CRC mismatch")
    return data


def read_payloads(locations: PayloadLocations) -> Iterator[bytes]:
    """The payloads at ``locations``, in order, reading each chunk once per run of payloads
    it holds (one decompressed chunk in memory at a time)."""
    cached: tuple[tuple[int, int], bytes] | None = None
    with contextlib.ExitStack() as stack:
        handles: dict[int, BinaryIO] = {}
        for k in range(len(locations)):
            fi = int(locations.file_index[k])
            f = handles.get(fi)
            if f is None:
                f = handles[fi] = stack.enter_context(open(locations.files[fi], "rb"))
            chunk = int(locations.chunk_pos[k])
            off, n = int(locations.offset[k]), int(locations.length[k])
            if chunk < 0:
                f.seek(off)
                yield _read_exact(f, n)
                continue
            if cached is None or cached[0] != (fi, chunk):
                cached = None  # release the previous chunk before reading the next
                f.seek(chunk)
                (length,) = struct.unpack_from("<Q", _read_exact(f, 9), 1)
                cached = ((fi, chunk), _chunk_records(_read_exact(f, length)))
            yield cached[1][off : off + n]


RUN_LOOKAHEAD = 4096
"""Records examined at once when looking for a run of equal-size message records."""
_MIN_RUN = 8


def _read_records(data: bytes, schemas, channels, opts, out, chunk) -> int:
    """Parse the records of one decompressed chunk; returns the message count.

    Runs of consecutive message records of equal length (all of diacube's fixed-size
    streams) are parsed as one numpy array; other records one by one. ``chunk`` is
    (file index, chunk record offset), where located payloads are found again.
    """
    n = 0
    pos, end = 0, len(data)
    buf = np.frombuffer(data, np.uint8)
    while pos < end:
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        body = pos + 9
        stop = body + length
        if stop > end:
            raise ValueError("record overruns its chunk")
        if op == _OP_MESSAGE:
            size = 9 + length
            r = 1
            nxt = pos + size
            if (
                nxt + 9 <= end
                and data[nxt] == op
                and data[nxt + 1 : nxt + 9] == data[pos + 1 : pos + 9]
            ):
                for lookahead in (_MIN_RUN * 8, RUN_LOOKAHEAD):
                    k = min(lookahead, (end - pos) // size)
                    rows = buf[pos : pos + k * size].reshape(k, size)
                    same = (rows[:, 0] == _OP_MESSAGE) & (rows[:, 1:9] == rows[0, 1:9]).all(axis=1)
                    r = k if same.all() else int(np.argmin(same))
                    if r < k:
                        break
            if r >= _MIN_RUN:
                rows = rows[:r]
                ids = rows[:, 9:11].copy().view("<u2").ravel()
                times = rows[:, 15:23].copy().view("<u8").ravel()
                for cid in np.unique(ids):
                    topic = channels.get(int(cid))
                    if topic is None:
                        raise ValueError(f"message on unknown channel {cid}")
                    sel = ids == cid
                    if sel.all():
                        topic.add_run(times, rows[:, 31:], (*chunk, pos + _RECORD_OVERHEAD))
                    else:
                        offsets = pos + np.flatnonzero(sel) * size + _RECORD_OVERHEAD
                        topic.add_run(times[sel], rows[sel, 31:], (*chunk, offsets))
                n += r
                pos += r * size
                continue
            n += _read_message(data, body, stop, channels, (*chunk, body + 22))
        elif op in (_OP_SCHEMA, _OP_CHANNEL):
            _read_definition(op, data[body:stop], schemas, channels, opts, out)
        pos = stop
    return n


def _read_message(raw, start, stop, channels, where) -> int:
    channel_id, _, log_time, _ = _MSG_HEAD.unpack_from(raw, start)
    topic = channels.get(channel_id)
    if topic is None:
        raise ValueError(f"message on unknown channel {channel_id}")
    topic.add_one(log_time, raw[start + 22 : stop], where)
    return 1


def _read_definition(op, body: bytes, schemas, channels, opts: _Options, out: Scan) -> None:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Metadata, Schema

    stream = ReadDataStream(BytesIO(body))
    if op == _OP_SCHEMA:
        s = Schema.read(stream)
        schemas[s.id] = (s.name, s.encoding, s.data.decode(errors="replace"))
    elif op == _OP_CHANNEL:
        c = Channel.read(stream)
        if c.id in channels:
            return
        name, encoding, text = schemas.get(c.schema_id, ("", "", ""))
        topic = out.topics.get(c.topic)
        if topic is None:
            keep = opts.keep_data is None or c.topic in opts.keep_data
            topic = TopicData(
                name,
                encoding,
                text,
                c.message_encoding,
                keep,
                locate=c.topic in opts.locate,
                decoder=opts.decoders.get(c.topic) if keep else None,
                sink=opts.sinks.get(c.topic) if keep or c.topic in opts.locate else None,
                times=opts.times,
            )
            out.topics[c.topic] = topic
        elif topic.schema_name != name:
            raise ValueError(f"topic {c.topic} changes type from {topic.schema_name} to {name}")
        channels[c.id] = topic
    else:
        m = Metadata.read(stream)
        out.metadata[m.name] = dict(m.metadata)
