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

A rosbag2 folder (``metadata.yaml`` plus ``.mcap`` files) is accepted wherever a file is:
:func:`mcap_files` lists its files in ``relative_file_paths`` order.
"""

import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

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


@dataclass
class TopicData:
    """Raw messages of one topic, in file order.

    Payloads are stored in blocks: a ``bytes`` object for a single message, or an
    ``(n, size)`` uint8 array for a run of equal-size messages (how diacube's own writer
    lays out fixed-size streams); :meth:`blocks` and :meth:`messages` give either view.

    Attributes:
        schema_name: ROS 2 type name of the channel's schema ('' when schemaless).
        schema_encoding: e.g. 'ros2msg'.
        schema_text: the embedded definition.
        message_encoding: e.g. 'cdr'.
        keep: whether payloads are kept (else only log times).
    """

    schema_name: str
    schema_encoding: str
    schema_text: str
    message_encoding: str
    keep: bool = True
    _times: list = field(default_factory=list)
    _data: list = field(default_factory=list)
    count: int = 0

    def add_one(self, log_time: int, payload: bytes) -> None:
        self._times.append(np.array([log_time], np.uint64))
        if self.keep:
            self._data.append(payload)
        self.count += 1

    def add_run(self, log_times: np.ndarray, payloads: np.ndarray) -> None:
        self._times.append(log_times)
        if self.keep:
            self._data.append(payloads)
        self.count += len(log_times)

    def log_time_ns(self) -> np.ndarray:
        """MCAP log times, int64 ns, file order."""
        if not self._times:
            return np.zeros(0, np.int64)
        return np.concatenate(self._times).astype(np.int64)

    def blocks(self) -> list[np.ndarray]:
        """Payloads as (n, size) uint8 arrays (a single message is a (1, size) block)."""
        return [
            np.frombuffer(b, np.uint8)[None, :] if isinstance(b, bytes) else b for b in self._data
        ]

    def messages(self) -> list[bytes]:
        """Payloads, one ``bytes`` per message."""
        out: list[bytes] = []
        for b in self._data:
            if isinstance(b, bytes):
                out.append(b)
            else:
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


def scan(path: str | Path, keep_data: set[str] | None = None) -> Scan:
    """Read every record of the log at ``path``.

    Args:
        path: an .mcap file or a rosbag2 folder.
        keep_data: topics whose payloads to keep (None = all topics); log times are kept
            for every topic.

    Raises:
        LogFormatError: not an MCAP file, or nothing readable (naming the file).
    """
    result = Scan(files=mcap_files(path))
    for file in result.files:
        _scan_file(file, keep_data, result)
    return result


def _scan_file(file: Path, keep_data: set[str] | None, out: Scan) -> None:
    raw = file.read_bytes()
    if raw[:8] != _MAGIC:
        raise LogFormatError("not an MCAP file (bad magic)", str(file))
    schemas: dict[int, tuple[str, str, str]] = {}
    channels: dict[int, TopicData] = {}
    n_messages = 0
    pos = 8
    end = len(raw)
    footer = False
    try:
        while pos < end:
            if pos + 9 > end:
                raise EOFError("record header cut off")
            op = raw[pos]
            (length,) = struct.unpack_from("<Q", raw, pos + 1)
            body_start = pos + 9
            body_end = body_start + length
            if body_end > end:
                raise EOFError(f"record of {length} bytes cut off")
            if op == _OP_CHUNK:
                n_messages += _read_chunk(
                    raw, body_start, body_end, schemas, channels, keep_data, out
                )
            elif op == _OP_MESSAGE:
                n_messages += _read_message(raw, body_start, body_end, channels)
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_METADATA):
                _read_definition(op, raw[body_start:body_end], schemas, channels, keep_data, out)
            elif op == _OP_FOOTER:
                footer = True
                break
            elif op == 0x01 and not out.profile:
                from mcap.data_stream import ReadDataStream
                from mcap.records import Header

                head = Header.read(ReadDataStream(BytesIO(raw[body_start:body_end])))
                out.profile = head.profile
            pos = body_end
        if not footer:
            raise EOFError("no footer")
    except Exception as exc:  # any parse failure of a damaged file: salvage what precedes
        if pos == 8:
            raise LogFormatError(f"not a readable MCAP file ({exc})", str(file)) from exc
        out.salvage.append(
            f"{file}: truncated or corrupt at byte {pos} of {end} ({exc}); "
            f"kept the {n_messages} messages before it"
        )


def _read_chunk(raw, start, stop, schemas, channels, keep_data, out) -> int:
    # Chunk: start u64, end u64, uncompressed_size u64, crc u32, compression str, records.
    _, _, size, crc = struct.unpack_from("<QQQI", raw, start)
    (clen,) = struct.unpack_from("<I", raw, start + 28)
    compression = raw[start + 32 : start + 32 + clen].decode()
    (rlen,) = struct.unpack_from("<Q", raw, start + 32 + clen)
    rstart = start + 40 + clen
    records = raw[rstart : rstart + rlen]
    if rstart + rlen > stop:
        raise ValueError("chunk records overrun the chunk")
    if compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(records, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(records)
    elif compression == "":
        data = records
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(data) != size:
        raise ValueError("chunk decompressed to the wrong size")
    if crc != 0 and zlib.crc32(data) != crc:
        raise ValueError("chunk CRC mismatch")
    return _read_records(data, schemas, channels, keep_data, out)


RUN_LOOKAHEAD = 4096
"""Records examined at once when looking for a run of equal-size message records."""
_MIN_RUN = 8


def _read_records(data: bytes, schemas, channels, keep_data, out) -> int:
    """Parse the records of one decompressed chunk; returns the message count.

    Runs of consecutive message records of equal length (all of diacube's fixed-size
    streams) are parsed as one numpy array; other records one by one.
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
                        topic.add_run(times, rows[:, 31:])
                    else:
                        topic.add_run(times[sel], rows[sel, 31:])
                n += r
                pos += r * size
                continue
            n += _read_message(data, body, stop, channels)
        elif op in (_OP_SCHEMA, _OP_CHANNEL):
            _read_definition(op, data[body:stop], schemas, channels, keep_data, out)
        pos = stop
    return n


def _read_message(raw, start, stop, channels) -> int:
    channel_id, _, log_time, _ = _MSG_HEAD.unpack_from(raw, start)
    topic = channels.get(channel_id)
    if topic is None:
        raise ValueError(f"message on unknown channel {channel_id}")
    topic.add_one(log_time, raw[start + 22 : stop])
    return 1


def _read_definition(op, body: bytes, schemas, channels, keep_data, out: Scan) -> None:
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
            keep = keep_data is None or c.topic in keep_data
            topic = TopicData(name, encoding, text, c.message_encoding, keep)
            out.topics[c.topic] = topic
        elif topic.schema_name != name:
            raise ValueError(f"topic {c.topic} changes type from {topic.schema_name} to {name}")
        channels[c.id] = topic
    else:
        m = Metadata.read(stream)
        out.metadata[m.name] = dict(m.metadata)
