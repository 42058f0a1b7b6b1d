"""Read a diacube log (or a third-party ROS 2 MCAP / rosbag2 folder) into typed streams.

Format: docs/log_format.md. Times: sample time = ``header.stamp`` in integer ns; the reader
returns ``t_s = (stamp_ns - t0_ns) / 1e9`` (float64, correctly rounded), with ``t0_ns`` from
the ``diacube.log`` metadata record, or, without it, :func:`choose_t0_ns` of the earliest
stamp of the streams read (0 for stamps below 1e6 s).
``Log.t0_ns`` keeps it, so ``stamp_ns == t0_ns + round(t_s * 1e9)`` exactly.

Bad input (each case has a test in tests/logs):

- a topic named in a mapping (differing from the default name) but absent: LogFormatError
  naming the topic; default-named topics that are absent just leave the stream None;
- a topic of the wrong type: LogFormatError naming the topic and its schema;
- NaN/inf values, duplicate stamps, stamps going backwards: the sample is skipped and
  counted in ``Log.skipped['<topic>: <reason>']``;
- gaps (dt > :data:`diacube.streams.GAP_FACTOR` x median dt): reported in ``Log.warnings`` (count, largest);
- truncated or corrupt file: what precedes the damage is kept and ``Log.warnings`` says
  where the file was cut and how many messages were recovered (:mod:`.mcap_scan`); a file
  with nothing readable is a LogFormatError naming it;
- no ``diacube.sensors`` record: default :class:`SensorSpec` with the gyro and camera
  rates replaced by the measured median rates, and a warning.
"""

import array
import struct
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from diacube.errors import LogFormatError
from diacube.frames import matrix_from_quat_wxyz
from diacube.logs import cdr_fast, ros2_schemas
from diacube.logs.encoded_frames import EncodedFrames
from diacube.logs.mcap_scan import PayloadLocations, Scan, TopicData, scan
from diacube.logs.spill import Appender, evict
from diacube.logs.topics import TopicMap
from diacube.sensors import SensorErrors, SensorSpec
from diacube.streams import (
    GAP_FACTOR,
    CameraFrames,
    CameraInfo,
    DropPages,
    Log,
    PrimaryGyro,
    SecondaryGyro,
    Truth,
    gap_starts,
    keep_pages,
    median_step,
)
from diacube.units import NS_PER_S, seconds_from_ns

TRUTH_BLOCK = 65536
"""Samples converted per block (stamps to seconds, quaternions to matrices) on their way to
their final arrays (:class:`~diacube.logs.spill.Appender`)."""

QUAT_NORM_TOL = 1e-3
"""A truth quaternion whose norm differs from 1 by more than this is skipped."""

CameraFramesAt = Callable[[int, int], CameraFrames]
"""``frames(lo, hi)``: frames ``lo .. hi - 1`` of the camera stream, as the final
``Log.camera[lo:hi]`` will hold them."""
CameraHook = Callable[[int, CameraFramesAt], None]
"""``on_camera(n_known, frames)`` of :func:`open_log`: the first ``n_known`` frames of the
camera stream are final, and ``frames`` gives any range of them."""


EPOCH_THRESHOLD_NS = 1_000_000 * NS_PER_S
"""Stamps at or beyond 1e6 s (11.6 days) are taken as epoch times: the log's time origin
``t0_ns`` becomes its first stamp, so float64 seconds keep sub-ns resolution; smaller stamps
(simulated logs, CSV files counting from 0) keep t0_ns = 0 and their recorded times."""


def choose_t0_ns(first_stamp_ns: int) -> int:
    """Time origin of a log whose earliest stamp is ``first_stamp_ns`` (see EPOCH_THRESHOLD_NS)."""
    return int(first_stamp_ns) if first_stamp_ns >= EPOCH_THRESHOLD_NS else 0


@dataclass(frozen=True)
class StreamStats:
    """Timing summary of one stream (stamps in ns)."""

    count: int
    duration_s: float
    rate_hz: float
    gaps: int
    largest_gap_s: float
    largest_gap_at_s: float


def stream_stats(
    t_ns: np.ndarray, t0_ns: int = 0, drop_pages: DropPages = keep_pages
) -> StreamStats:
    """Count, duration, median rate and gaps (dt > GAP_FACTOR x median dt) of sorted stamps.

    The steps are read block by block (:func:`~diacube.streams.median_step`,
    :func:`~diacube.streams.gap_starts`: the same numbers as whole-stream differences, no
    per-sample temporaries); ``drop_pages`` drops a file-backed ``t_ns``'s pages once read.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if len(t_ns) < 2:
        return StreamStats(len(t_ns), 0.0, 0.0, 0, 0.0, 0.0)
    med = median_step(t_ns, drop_pages)
    gaps = gap_starts(t_ns, drop_pages)
    largest_s = largest_at_s = 0.0
    if len(gaps):
        dt = t_ns[gaps + 1] - t_ns[gaps]
        k = int(np.argmax(dt))  # the first largest step, as np.argmax over every step
        largest_s = float(seconds_from_ns(dt[k]))
        largest_at_s = float(seconds_from_ns(t_ns[gaps[k]], t0_ns))
    duration_s = float(seconds_from_ns(t_ns[-1], t_ns[0]))
    drop_pages(t_ns)  # and the pages of the single stamps read since
    return StreamStats(
        count=len(t_ns),
        duration_s=duration_s,
        rate_hz=NS_PER_S / med if med > 0 else 0.0,
        gaps=len(gaps),
        largest_gap_s=largest_s,
        largest_gap_at_s=largest_at_s,
    )


def _same_type(a: str, b: str) -> bool:
    return a.replace("/msg/", "/") == b.replace("/msg/", "/")


_FAST_ROLES = {
    "primary": (ros2_schemas.IMU, cdr_fast.IMU_ANGULAR_VELOCITY),
    "secondary": (ros2_schemas.VECTOR3_STAMPED, slice(0, 1)),
    "truth_attitude": (ros2_schemas.QUATERNION_STAMPED, slice(None)),
    "truth_angular_velocity": (ros2_schemas.VECTOR3_STAMPED, slice(None)),
    "truth_gyro_bias": (ros2_schemas.VECTOR3_STAMPED, slice(None)),
}
"""Per stream role: expected type and the values kept (decoded chunk by chunk in the scan,
so an Imu message keeps 32 of its 320 bytes)."""


def _block_decoder(schema_name: str, pick: slice):
    n = cdr_fast.N_DOUBLES[schema_name]

    def decode(block: np.ndarray):
        fast = cdr_fast.decode_blocks([block], n)
        return None if fast is None else (fast[0], np.ascontiguousarray(fast[1][:, pick]))

    return decode


class _Reader:
    def __init__(
        self,
        path: str | Path,
        topics: TopicMap | None,
        keep_times: bool = True,
        on_camera: CameraHook | None = None,
    ):
        self.where = str(path)
        self.map = topics or TopicMap()
        default = TopicMap()
        explicit = {
            role: getattr(self.map, role)
            for role in TopicMap.roles()
            if topics is not None and getattr(self.map, role) != getattr(default, role)
        }
        wanted = {getattr(self.map, r) for r in TopicMap.roles()} - {""}
        decoders = {
            getattr(self.map, role): _block_decoder(*found)
            for role, found in _FAST_ROLES.items()
            if getattr(self.map, role)
        }
        self.skipped: dict[str, int] = {}
        self.streams = {
            role: _Stream(self, role, found[0])
            for role, found in _FAST_ROLES.items()
            if getattr(self.map, role)
        }
        sinks = {getattr(self.map, role): stream.add for role, stream in self.streams.items()}
        self.camera_index = _CameraIndex(self.where)
        if self.map.camera_image:
            sinks[self.map.camera_image] = self.camera_index.add
        self._on_camera = on_camera
        self._offered = 0  # frames handed to on_camera so far
        # (t0_ns, info) once known; () when the log cannot fix them before its end.
        self._streamed: tuple[int, CameraInfo] | tuple[()] | None = None
        self.scan: Scan = scan(
            path,
            keep_data=wanted,
            locate={self.map.camera_image} - {""},
            decoders=decoders,
            sinks=sinks,
            times=keep_times,
            on_record=None if on_camera is None else self._offer_camera,
        )
        for role, name in explicit.items():
            if name and name not in self.scan.topics:
                present = ", ".join(sorted(self.scan.topics)) or "none"
                raise LogFormatError(
                    f"topic mapped as {role} is not in the log (topics: {present})",
                    self.where,
                    name,
                )
        for data in self.scan.topics.values():
            data.sink = None  # the streams point back here: no cycle keeps the scan alive
        self.warnings: list[str] = list(self.scan.salvage)

    def topic(self, role: str, schema_name: str) -> tuple[str, TopicData] | None:
        name = getattr(self.map, role)
        data = self.scan.topics.get(name) if name else None
        if data is None or not data.count:
            return None
        if not _same_type(data.schema_name, schema_name) or data.message_encoding != "cdr":
            raise LogFormatError(
                f"expected {schema_name} (cdr), got {data.schema_name or 'no schema'} "
                f"({data.message_encoding})",
                self.where,
                name,
            )
        return name, data

    def skip(self, topic: str, reason: str, count: int) -> None:
        if count:
            key = f"{topic}: {reason}"
            self.skipped[key] = self.skipped.get(key, 0) + int(count)

    def decoder(self, name: str, data: TopicData):
        from mcap_ros2._dynamic import generate_dynamic

        try:
            return generate_dynamic(data.schema_name, data.schema_text)[data.schema_name]
        except Exception as exc:  # unparsable embedded definition
            raise LogFormatError(
                f"cannot parse the embedded {data.schema_name} definition ({exc})",
                self.where,
                name,
            ) from exc

    def decode_generic(self, name: str, data: TopicData, payloads: list[bytes]) -> list:
        decoder = self.decoder(name, data)
        out = []
        for raw in payloads:
            try:
                out.append(decoder(raw))
            except (struct.error, IndexError, ValueError, UnicodeDecodeError):
                out.append(None)
        bad = sum(m is None for m in out)
        self.skip(name, "undecodable message", bad)
        return out

    def stamped(self, role: str, schema_name: str) -> tuple[str, np.ndarray, np.ndarray]:
        """(topic, t_ns, values) of a header + float64 stream, cleaned as it was read
        (:class:`_Stream`; the values of :data:`_FAST_ROLES`)."""
        stream = self.streams.pop(role, None)  # it points back here: no cycle left
        found = self.topic(role, schema_name)
        if found is None:
            return "", np.zeros(0, np.int64), np.zeros((0, 0))
        name, _ = found
        t_ns, values = stream.arrays()
        return name, t_ns, values

    def gaps(self, name: str, t_ns: np.ndarray, t0_ns: int) -> None:
        st = stream_stats(t_ns, t0_ns, evict)
        if st.gaps:
            self.warnings.append(
                f"{name}: {st.gaps} gaps (dt > {GAP_FACTOR:g}x median), largest "
                f"{st.largest_gap_s:.3f} s at t = {st.largest_gap_at_s:.3f} s"
            )

    def camera(self) -> tuple[str, np.ndarray, EncodedFrames | None, list[str]]:
        """(topic, t_ns, frames, formats) of the image stream; the frames stay in the file
        (indexed as the scan read them, :class:`_CameraIndex`)."""
        found = self.topic("camera_image", ros2_schemas.COMPRESSED_IMAGE)
        if found is None:
            return "", np.zeros(0, np.int64), None, []
        name, _ = found
        index = self.camera_index
        if index.error is not None:
            raise LogFormatError(index.error, self.where, f"{name}.format")
        self.skip(name, "empty image", index.empty)
        self.skip(name, "undecodable message", index.undecodable)
        self.skip(name, "duplicate stamp", index.duplicate)
        self.skip(name, "stamp goes backwards", index.backwards)
        n = len(index)
        frames = EncodedFrames(index.locations(self.scan.files, 0, n))
        return name, index.t_ns(0, n), frames, index.formats[:n]

    def _offer_camera(self, partial: Scan) -> None:
        """The scan's record hook: once the log's time origin and camera intrinsics are
        known (the ``diacube.log`` record, a first CameraInfo message), hands the frames
        indexed so far to ``on_camera``. Logs without them are handed nothing here."""
        n = len(self.camera_index)
        if n == self._offered or self.camera_index.error is not None:
            return
        if self._streamed is None:
            self._streamed = self._stream_basis(partial)
        if not self._streamed:
            return
        t0_ns, info = self._streamed
        self._offered = n

        def frames(lo: int, hi: int) -> CameraFrames:
            t_s = seconds_from_ns(self.camera_index.t_ns(lo, hi), t0_ns)
            data = EncodedFrames(self.camera_index.locations(partial.files, lo, hi))
            return CameraFrames(t_s, data, tuple(self.camera_index.formats[lo:hi]), info)

        self._on_camera(n, frames)

    def _stream_basis(self, partial: Scan) -> tuple[int, CameraInfo] | tuple[()] | None:
        """(t0_ns, camera info) as :func:`read_log_scan` will find them, once the scan so
        far holds the ``diacube.log`` record and a CameraInfo message; None while it does
        not yet; ``()`` when they are there but unusable (the end of the read names why)."""
        meta = partial.metadata.get("diacube.log")
        name = self.map.camera_info
        data = partial.topics.get(name) if name else None
        if meta is None or data is None or not data.count:
            return None
        try:
            t0_ns = int(meta["t0_ns"])
        except (KeyError, ValueError):
            return ()
        cdr = data.message_encoding == "cdr"
        if not cdr or not _same_type(data.schema_name, ros2_schemas.CAMERA_INFO):
            return ()
        try:
            decoder = self.decoder(name, data)
        except LogFormatError:
            return ()
        for raw in data.messages():
            try:
                msg = decoder(raw)
            except (struct.error, IndexError, ValueError, UnicodeDecodeError):
                continue
            return (t0_ns, _camera_info(msg)) if _valid_intrinsics(msg) else ()
        return None

    def camera_info(self, spec: SensorSpec) -> CameraInfo:
        found = self.topic("camera_info", ros2_schemas.CAMERA_INFO)
        if found is None:
            cam = spec.camera
            self.warnings.append(
                f"no camera info topic {self.map.camera_info!r}: nominal intrinsics from the "
                f"sensor record (f = {cam.focal_nominal_px:g} px, principal point at the centre)"
            )
            K = np.array(
                [
                    [cam.focal_nominal_px, 0.0, cam.width_px / 2.0],
                    [0.0, cam.focal_nominal_px, cam.height_px / 2.0],
                    [0.0, 0.0, 1.0],
                ]
            )
            return CameraInfo(cam.width_px, cam.height_px, K)
        name, data = found
        msgs = [m for m in self.decode_generic(name, data, data.messages()) if m is not None]
        if not msgs:
            raise LogFormatError("no decodable CameraInfo message", self.where, name)
        m = msgs[0]
        if not _valid_intrinsics(m):
            K = np.asarray(m.k, float)
            raise LogFormatError(f"invalid intrinsics K = {K.tolist()}", self.where, name)
        if any(list(x.k) != list(m.k) or list(x.d) != list(m.d) for x in msgs[1:]):
            self.warnings.append(f"{name}: intrinsics change during the log; using the first")
        return _camera_info(m)


def _valid_intrinsics(msg) -> bool:
    """Whether a CameraInfo message's K is finite with positive focal lengths."""
    K = np.asarray(msg.k, float).reshape(3, 3)
    return bool(np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0)


def _camera_info(msg) -> CameraInfo:
    """The :class:`CameraInfo` of one decoded CameraInfo message."""
    K = np.asarray(msg.k, float).reshape(3, 3)
    return CameraInfo(
        int(msg.width), int(msg.height), K, np.asarray(msg.d, float), str(msg.distortion_model)
    )


class _CameraIndex:
    """The image stream indexed as the scan reads it (the camera topic's sink): each
    message's header is parsed from its prefix; messages whose header cannot be parsed,
    empty images and stamps not above every earlier kept stamp are counted and left out;
    the kept ones keep their stamp, format and where their image bytes lie (five int64
    columns, 40 B per frame, docs/design.md §9). The first unsupported format stops the
    index (the reader raises it, naming the topic). The first ``len(self)`` frames are
    final as soon as they are indexed."""

    def __init__(self, where: str) -> None:
        self.where = where
        self.undecodable = self.empty = self.duplicate = self.backwards = 0
        self.error: str | None = None
        self.formats: list[str] = []
        self._t_ns = array.array("q")
        self._rows = tuple(array.array("q") for _ in range(4))  # file, chunk, offset, length
        self._last_ns = np.iinfo(np.int64).min

    def __len__(self) -> int:
        return len(self._t_ns)

    def add(self, data: TopicData, item) -> None:
        """One located block of the scan: ``(locations (n, 4), prefixes)``."""
        if self.error is not None:
            return
        if not _same_type(data.schema_name, ros2_schemas.COMPRESSED_IMAGE):
            return  # the reader names the wrong-typed topic (_Reader.topic)
        if data.message_encoding != "cdr":
            return
        locs, prefixes = item
        files, chunks, offsets, lengths = self._rows
        for (file_index, chunk_pos, offset, length), prefix in zip(
            locs.tolist(), prefixes, strict=True
        ):
            head = cdr_fast.compressed_image_head(prefix, length)
            if head is None:
                self.undecodable += 1
                continue
            stamp_ns, fmt_text, data_offset = head
            fmt = _image_format(fmt_text)
            if fmt is None:
                self.error = f"unsupported image format {fmt_text!r} (jpeg or png)"
                return
            if data_offset == length:
                self.empty += 1
                continue
            if stamp_ns <= self._last_ns:
                if stamp_ns == self._last_ns:
                    self.duplicate += 1
                else:
                    self.backwards += 1
                continue
            self._last_ns = stamp_ns
            self._t_ns.append(stamp_ns)
            files.append(file_index)
            chunks.append(chunk_pos)
            offsets.append(offset + data_offset)
            lengths.append(length - data_offset)
            self.formats.append(fmt)

    def t_ns(self, lo: int, hi: int) -> np.ndarray:
        """Stamps of kept frames ``lo .. hi - 1``, int64 ns."""
        return np.array(self._t_ns[lo:hi], np.int64)

    def locations(self, files: list[Path], lo: int, hi: int) -> PayloadLocations:
        """Where the image bytes of kept frames ``lo .. hi - 1`` lie in ``files`` (the
        scan's)."""
        return PayloadLocations(
            tuple(files), *(np.array(column[lo:hi], np.int64) for column in self._rows)
        )


class _Stream:
    """One header + float64 stream, cleaned chunk by chunk as the scan reads it: samples
    with a non-finite value, a duplicate stamp or a stamp going backwards (against every
    earlier kept stamp) are skipped and counted; the kept ones are appended to their final
    arrays (:class:`~diacube.logs.spill.Appender`: a long stream goes to a file, not to
    memory)."""

    def __init__(self, reader: "_Reader", role: str, schema_name: str) -> None:
        self.reader, self.role, self.schema_name = reader, role, schema_name
        self.pick = _FAST_ROLES[role][1]
        self.width = len(range(*self.pick.indices(cdr_fast.N_DOUBLES[schema_name])))
        self.t_ns = Appender((), np.int64)
        self.values = Appender((self.width,))
        self.last_ns = np.iinfo(np.int64).min

    def add(self, data: TopicData, item) -> None:
        """Clean and append one item of the scan (a decoded block or a raw one)."""
        if not _same_type(data.schema_name, self.schema_name) or data.message_encoding != "cdr":
            return  # the reader names the wrong-typed topic (_Reader.topic)
        name = getattr(self.reader.map, self.role)
        if isinstance(item, tuple):
            t_ns, values = item
        else:
            t_ns, values = self._generic(name, data, item)
        finite = np.isfinite(values).all(axis=1)
        self.reader.skip(name, "non-finite value", np.count_nonzero(~finite))
        t_ns, values = t_ns[finite], values[finite]
        if not len(t_ns):
            return
        prev_max = np.maximum.accumulate(np.concatenate([[self.last_ns], t_ns[:-1]]))
        self.reader.skip(name, "duplicate stamp", np.count_nonzero(t_ns == prev_max))
        self.reader.skip(name, "stamp goes backwards", np.count_nonzero(t_ns < prev_max))
        keep = t_ns > prev_max
        self.last_ns = max(self.last_ns, int(t_ns[-1]), int(prev_max[-1]))
        if self.role == "truth_attitude":
            unit = np.abs(np.linalg.norm(values, axis=1) - 1.0) <= QUAT_NORM_TOL
            self.reader.skip(name, "non-unit quaternion", np.count_nonzero(keep & ~unit))
            keep &= unit
        self.t_ns.append(t_ns[keep])
        self.values.append(values[keep])

    def _generic(self, name: str, data: TopicData, block: np.ndarray):
        msgs = self.reader.decode_generic(name, data, [row.tobytes() for row in block])
        msgs = [m for m in msgs if m is not None]
        if not msgs:
            return np.zeros(0, np.int64), np.zeros((0, self.width))
        t = [m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec for m in msgs]
        v = np.array([_generic_values(self.schema_name, m) for m in msgs], float)
        # _generic_values gives the Imu's angular velocity only.
        pick = slice(None) if self.schema_name == ros2_schemas.IMU else self.pick
        return np.array(t, np.int64), v.reshape(len(msgs), -1)[:, pick]

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns (N,), values (N, width)) of the kept samples."""
        return self.t_ns.array(), self.values.array()


def _generic_values(schema_name: str, m) -> list[float]:
    if schema_name == ros2_schemas.IMU:
        v = m.angular_velocity
        return [v.x, v.y, v.z]
    if schema_name == ros2_schemas.QUATERNION_STAMPED:
        q = m.quaternion
        return [q.x, q.y, q.z, q.w]
    v = m.vector
    return [v.x, v.y, v.z]


def _image_format(fmt: str) -> str | None:
    f = fmt.lower()
    if "png" in f:
        return "png"
    if "jpeg" in f or "jpg" in f:
        return "jpeg"
    return None


def read_log(path: str | Path, topics: TopicMap | None = None) -> Log:
    """Read the log at ``path`` (an .mcap file or a rosbag2 folder of MCAP files) into
    memory, images included (small logs and tests; :func:`open_log` streams the images).

    Args:
        path: the log.
        topics: topic mapping (None = the diacube default names).

    Returns:
        The typed log; skipped samples in ``Log.skipped``, problems in ``Log.warnings``.

    Raises:
        LogFormatError: unreadable file, missing mapped topic, wrong-typed topic, bad
            metadata (one line naming the file and topic/field).
    """
    return in_memory(open_log(path, topics))


def open_log(
    path: str | Path, topics: TopicMap | None = None, on_camera: CameraHook | None = None
) -> Log:
    """:func:`read_log` whose camera frames stay in the file: ``Log.camera.data`` is an
    :class:`~diacube.logs.encoded_frames.EncodedFrames` read chunk by chunk when iterated,
    so memory holds one chunk of images, whatever the log's length. The gyro and truth
    streams are decoded and cleaned chunk by chunk straight into their final arrays
    (:class:`_Stream`); those of a long log are appended to unlinked files and
    memory-mapped (:mod:`diacube.logs.spill`), so their pages are resident only while
    read (docs/design.md §9). Same errors as :func:`read_log`.

    ``on_camera(n_known, frames)`` (:data:`CameraHook`), when given, is called during the
    scan each time more camera frames are indexed, once the ``diacube.log`` record (the
    time origin) and a first CameraInfo message have been read: the first ``n_known``
    frames, ``frames(lo, hi)``, are those the returned log's camera will hold, so work on
    them can start before the read ends (docs/design.md §9). Logs that do not fix the time
    origin and the intrinsics before their images (no ``diacube.log`` record, no
    CameraInfo topic) are not handed any."""
    return read_log_scan(path, topics, keep_times=False, on_camera=on_camera)[0]


def in_memory(log: Log) -> Log:
    """``log`` with its camera frames read into memory (a tuple of ``bytes``)."""
    if log.camera is None or isinstance(log.camera.data, tuple):
        return log
    return replace(log, camera=replace(log.camera, data=tuple(log.camera.data)))


def read_log_scan(
    path: str | Path,
    topics: TopicMap | None = None,
    keep_times: bool = True,
    on_camera: CameraHook | None = None,
) -> tuple[Log, Scan]:
    """:func:`open_log` that also returns the raw :class:`~diacube.logs.mcap_scan.Scan`
    (the metadata, and every topic's log times unless ``keep_times`` is False; used by
    ``diacube inspect``)."""
    r = _Reader(path, topics, keep_times, on_camera)
    p_name, p_t, p_w = r.stamped("primary", ros2_schemas.IMU)
    s_name, s_t, s_w = r.stamped("secondary", ros2_schemas.VECTOR3_STAMPED)
    a_name, a_t, a_q = r.stamped("truth_attitude", ros2_schemas.QUATERNION_STAMPED)
    w_name, w_t, w_w = r.stamped("truth_angular_velocity", ros2_schemas.VECTOR3_STAMPED)
    b_name, b_t, b_b = r.stamped("truth_gyro_bias", ros2_schemas.VECTOR3_STAMPED)
    c_name, c_t, c_data, c_fmt = r.camera()

    meta = r.scan.metadata
    firsts = [t[0] for t in (p_t, s_t, a_t, w_t, c_t) if len(t)]
    if "diacube.log" in meta and "t0_ns" in meta["diacube.log"]:
        try:
            t0_ns = int(meta["diacube.log"]["t0_ns"])
        except ValueError as exc:
            raise LogFormatError("t0_ns is not an integer", r.where, "diacube.log") from exc
    else:
        t0_ns = choose_t0_ns(min(firsts)) if firsts else 0

    def secs(t_ns: np.ndarray) -> np.ndarray:
        return _blockwise(lambda t: seconds_from_ns(t, t0_ns), (), t_ns)

    for name, t in ((p_name, p_t), (s_name, s_t), (c_name, c_t)):
        if len(t):
            r.gaps(name, t, t0_ns)
            evict(t)

    if not len(p_t) and r.map.primary not in r.scan.topics:
        imus = sorted(
            n for n, d in r.scan.topics.items() if _same_type(d.schema_name, ros2_schemas.IMU)
        )
        if imus:
            r.warnings.append(
                f"no primary topic {r.map.primary!r}; Imu topics in the log: {', '.join(imus)} "
                f"(map one with --topic primary={imus[0]})"
            )
    if "diacube.source" in meta:
        _merge_source(r, meta["diacube.source"])
    spec = _sensor_spec(r, meta, p_t, s_t, c_t)
    primary = PrimaryGyro(secs(p_t), p_w) if len(p_t) else None
    secondary = SecondaryGyro(secs(s_t), s_w[:, 0]) if len(s_t) else None
    camera = None
    if len(c_t):
        camera = CameraFrames(secs(c_t), c_data, tuple(c_fmt), r.camera_info(spec))
    truth = _truth(r, meta, (a_name, a_t, a_q), (w_name, w_t, w_w), (b_name, b_t, b_b), secs)
    log = Log(
        sensors=spec,
        primary=primary,
        secondary=secondary,
        camera=camera,
        truth=truth,
        source=r.where,
        skipped=r.skipped,
        t0_ns=t0_ns,
        warnings=tuple(r.warnings),
        drop_pages=evict,
    )
    return log, r.scan


def _merge_source(r: _Reader, record: dict[str, str]) -> None:
    """Skips and warnings recorded by an importer (``diacube.source``) join the reader's."""
    import json

    try:
        skipped = json.loads(record.get("skipped", "{}"))
        warnings = json.loads(record.get("warnings", "[]"))
    except json.JSONDecodeError as exc:
        raise LogFormatError(f"invalid JSON ({exc.msg})", r.where, "diacube.source") from exc
    for key, count in skipped.items():
        r.skipped[key] = r.skipped.get(key, 0) + int(count)
    r.warnings[:0] = [str(w) for w in warnings if str(w) not in r.warnings]


def _sensor_spec(r: _Reader, meta, p_t, s_t, c_t) -> SensorSpec:
    if "diacube.sensors" in meta:
        return SensorSpec.from_metadata(meta["diacube.sensors"], r.where)
    spec = SensorSpec()
    rates = {}
    for role, t in (("primary", p_t), ("secondary", s_t), ("camera", c_t)):
        rate = stream_stats(t).rate_hz
        if rate > 0:
            rates[role] = replace(getattr(spec, role), rate_hz=round(rate, 6))
    if "primary" in rates:
        rates["primary"] = replace(rates["primary"], sample_convention="instant")
    r.warnings.append(
        "no diacube.sensors metadata: default sensor spec (MEMS primaries, HRG secondary, "
        "default camera) with the measured rates; primary rates taken as instantaneous "
        "(sample_convention 'instant', as ROS drivers stamp sensor_msgs/Imu)"
    )
    return replace(spec, **rates)


def _truth(r: _Reader, meta, att, rate, bias, secs) -> Truth | None:
    a_name, a_t, a_q = att
    w_name, w_t, w_w = rate
    b_name, b_t, b_b = bias
    errors = None
    if "diacube.truth" in meta:
        errors = SensorErrors.from_metadata(meta["diacube.truth"], r.where)
    if not len(a_t) or not len(w_t):
        if len(a_t) or len(w_t) or errors is not None:
            r.warnings.append(
                "truth needs both attitude and angular-velocity topics "
                f"({r.map.truth_attitude}, {r.map.truth_angular_velocity}); truth ignored"
            )
        return None
    if _equal(a_t, w_t):
        t, q_xyzw, omega = a_t, a_q, w_w
    else:
        t = np.intersect1d(a_t, w_t)
        r.skip(a_name, f"no matching stamp on {w_name}", len(a_t) - len(t))
        r.skip(w_name, f"no matching stamp on {a_name}", len(w_t) - len(t))
        q_xyzw = a_q[np.isin(a_t, t)]
        omega = w_w[np.isin(w_t, t)]
    b_g = None
    if len(b_t):
        if not _equal(b_t, t):
            raise LogFormatError(
                f"gyro-bias stamps differ from the truth attitude stamps of {a_name}",
                r.where,
                b_name,
            )
        b_g = b_b
    R_nb = _blockwise(lambda q: matrix_from_quat_wxyz(q[:, [3, 0, 1, 2]]), (3, 3), q_xyzw)
    return Truth(secs(t), R_nb, omega, errors, b_g)


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    """``np.array_equal`` of two long 1-D arrays, block by block (pages dropped after)."""
    if len(a) != len(b):
        return False
    for start in range(0, len(a), TRUTH_BLOCK):
        stop = start + TRUTH_BLOCK
        same = np.array_equal(a[start:stop], b[start:stop])
        evict(a, start, stop)
        evict(b, start, stop)
        if not same:
            return False
    return True


def _blockwise(fn, row_shape: tuple[int, ...], array: np.ndarray) -> np.ndarray:
    """``fn`` applied to ``array`` block by block (:data:`TRUTH_BLOCK` rows), the results
    appended to one float64 array (:class:`~diacube.logs.spill.Appender`); the pages of
    ``array`` are dropped after each block."""
    out = Appender(row_shape)
    for start in range(0, len(array), TRUTH_BLOCK):
        out.append(fn(array[start : start + TRUTH_BLOCK]))
        evict(array, start, start + TRUTH_BLOCK)
    return out.array()
