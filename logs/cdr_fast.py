"""Vectorised CDR encoding and decoding of "header + fixed float64 fields" ROS 2 messages.

``sensor_msgs/msg/Imu`` (37 doubles), ``geometry_msgs/msg/Vector3Stamped`` (3),
``geometry_msgs/msg/QuaternionStamped`` (4) and diacube's ``KeyframeState`` (43) and
``ScalarErrors`` (6), ``Calibration`` (46) and ``TimeOffsets`` (4) are a ``std_msgs/Header`` followed only by float64 values. In little-endian CDR (ROS 2's XCDR1, encapsulation ``00 01 00 00``) such a
message is, with offsets counted after the 4-byte encapsulation header::

    int32 sec @0 | uint32 nanosec @4 | uint32 len @8 | frame_id bytes + NUL @12 |
    padding to a multiple of 8 | m float64

so the doubles are always the last ``8 m`` bytes. The generic pure-Python decoder of
mcap-ros2-support costs about 30 µs per message (docs/design.md §5); these numpy paths decode a
whole topic at once. Anything else (big-endian CDR, other layouts) returns None and the
caller falls back to the generic decoder; ``tests/logs`` checks both agree.
"""

import numpy as np

from diacube.units import NS_PER_S

N_DOUBLES = {
    "sensor_msgs/msg/Imu": 37,
    "geometry_msgs/msg/Vector3Stamped": 3,
    "geometry_msgs/msg/QuaternionStamped": 4,
    "diacube_msgs/msg/KeyframeState": 43,
    "diacube_msgs/msg/ScalarErrors": 6,
    "diacube_msgs/msg/Calibration": 46,
    "diacube_msgs/msg/TimeOffsets": 4,
}
"""Float64 count after the header, per message type with a fast path (fixed-size float64
arrays such as ``float64[9]`` are contiguous doubles in CDR, with no length prefix)."""

IMU_ANGULAR_VELOCITY = slice(13, 16)
"""Indices of angular_velocity x, y, z among the 37 Imu doubles (after orientation, cov)."""


def _double_offset(frame_id_len: int) -> int:
    """Byte offset of the first double in the whole buffer (incl. 4-byte encapsulation)."""
    end = 12 + frame_id_len
    return 4 + end + (-end % 8)


def encode_array(t_ns: np.ndarray, frame_id: str, values: np.ndarray) -> np.ndarray:
    """Encode N messages ``header(stamp=t_ns[k], frame_id) + values[k]`` as CDR LE.

    Args:
        t_ns: stamps, integer ns, shape (N,), 0 <= t_ns < 2^31 s (ROS 2 Time.sec is int32).
        frame_id: header frame id of every message.
        values: float64 fields after the header, shape (N, m).

    Returns:
        (N, size) uint8: row k is message k, bitwise what the generic encoder produces.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    values = np.ascontiguousarray(values, dtype="<f8")
    n, m = values.shape
    frame = frame_id.encode() + b"\0"
    off = _double_offset(len(frame))
    buf = np.zeros((n, off + 8 * m), dtype=np.uint8)
    buf[:, 1] = 1
    sec, nsec = np.divmod(t_ns, NS_PER_S)
    buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    buf[:, 12:16] = np.frombuffer(np.uint32(len(frame)).astype("<u4").tobytes(), np.uint8)
    buf[:, 16 : 16 + len(frame)] = np.frombuffer(frame, np.uint8)
    buf[:, off:] = values.view(np.uint8).reshape(n, 8 * m)
    return buf


def encode_stamped(t_ns: np.ndarray, frame_id: str, values: np.ndarray) -> list[bytes]:
    """:func:`encode_array` as one ``bytes`` object per message."""
    return [row.tobytes() for row in encode_array(t_ns, frame_id, values)]


def decode_blocks(blocks: list[np.ndarray], n_doubles: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Decode messages of layout "header + ``n_doubles`` float64" in numpy passes.

    Args:
        blocks: raw CDR payloads of one topic in file order, as (n, size) uint8 arrays of
            equal-size messages (see :meth:`diacube.logs.mcap_scan.TopicData.blocks`).
        n_doubles: float64 count after the header (see :data:`N_DOUBLES`).

    Returns:
        ``(t_ns (N,) int64 header stamps, values (N, n_doubles) float64)``, or None when any
        message is not little-endian CDR of exactly that layout (use the generic decoder).
    """
    t_parts, v_parts = [], []
    for buf in blocks:
        size = buf.shape[1]
        if size < 16 + 8 * n_doubles:
            return None
        if np.any(buf[:, 0] != 0) or np.any(buf[:, 1] != 1):
            return None
        frame_len = buf[:, 12:16].copy().view("<u4").ravel().astype(np.int64)
        end = 12 + frame_len
        if np.any(4 + end + (-end % 8) + 8 * n_doubles != size):
            return None
        sec = buf[:, 4:8].copy().view("<i4").ravel().astype(np.int64)
        nsec = buf[:, 8:12].copy().view("<u4").ravel().astype(np.int64)
        t_parts.append(sec * NS_PER_S + nsec)
        v_parts.append(buf[:, size - 8 * n_doubles :].copy().view("<f8"))
    if not t_parts:
        return np.zeros(0, np.int64), np.zeros((0, n_doubles))
    return np.concatenate(t_parts), np.concatenate(v_parts)


def decode_stamped(datas: list[bytes], n_doubles: int) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`decode_blocks` for a list of payloads (one ``bytes`` per message)."""
    blocks = [np.frombuffer(d, np.uint8)[None, :] for d in datas]
    lengths = [len(d) for d in datas]
    if lengths and min(lengths) == max(lengths):
        blocks = [np.frombuffer(b"".join(datas), np.uint8).reshape(len(datas), lengths[0])]
    return decode_blocks(blocks, n_doubles)


def compressed_image_head(prefix: bytes, payload_len: int) -> tuple[int, str, int] | None:
    """Stamp, format and data offset of a ``sensor_msgs/msg/CompressedImage`` payload.

    The payload is ``header (sec, nanosec, frame_id) | string format | uint8[] data`` in
    CDR (either byte order; strings and sequence lengths are uint32, 4-aligned counted
    after the 4-byte encapsulation header), so everything before the image bytes fits in a
    short ``prefix`` of it.

    Args:
        prefix: the first bytes of the payload (at least up to the data length field).
        payload_len: length of the whole payload.

    Returns:
        ``(stamp_ns, format, data_offset)`` with the image at
        ``payload[data_offset:payload_len]``, or None when the prefix is not such a message
        or the data length disagrees with ``payload_len``.
    """
    if len(prefix) < 16 or prefix[0] != 0 or prefix[1] not in (0, 1):
        return None
    order = "<" if prefix[1] == 1 else ">"
    body = memoryview(prefix)[4:]

    def u32(at: int) -> int | None:
        if at + 4 > len(body):
            return None
        return int(np.frombuffer(body[at : at + 4], f"{order}u4")[0])

    sec = int(np.frombuffer(body[0:4], f"{order}i4")[0])
    nsec = u32(4)
    frame_len = u32(8)
    if frame_len is None or nsec is None:
        return None
    at = 12 + frame_len
    at += -at % 4
    fmt_len = u32(at)
    if fmt_len is None or fmt_len == 0 or at + 4 + fmt_len > len(body):
        return None
    fmt = bytes(body[at + 4 : at + 4 + fmt_len - 1]).decode(errors="replace")
    at += 4 + fmt_len
    at += -at % 4
    n = u32(at)
    if n is None or 4 + at + 4 + n != payload_len:
        return None
    return sec * NS_PER_S + nsec, fmt, 4 + at + 4
