"""Vectorised CDR encoding and decoding of "header + fixed float64 fields" ROS 2 messages.

``sensor_msgs/msg/Imu`` (37 doubles), ``geometry_msgs/msg/Vector3Stamped`` (3) and
``geometry_msgs/msg/QuaternionStamped`` (4) are a ``std_msgs/Header`` followed only by
float64 values. In little-endian CDR (ROS 2's XCDR1, encapsulation ``00 01 00 00``) such a
message is, with offsets counted after the 4-byte encapsulation header::

    int32 sec @0 | uint32 nanosec @4 | uint32 len @8 | frame_id bytes + NUL @12 |
    padding to a multiple of 8 | m float64

so the doubles are always the last ``8 m`` bytes. The generic pure-Python decoder of
mcap-ros2-support costs about 30 µs per message (DESIGN §5); these numpy paths decode a
whole topic at once. Anything else (big-endian CDR, other layouts) returns None and the
caller falls back to the generic decoder; ``tests/logs`` checks both agree.
"""

import numpy as np

N_DOUBLES = {
    "sensor_msgs/msg/Imu": 37,
    "geometry_msgs/msg/Vector3Stamped": 3,
    "geometry_msgs/msg/QuaternionStamped": 4,
}
"""Float64 count after the header, per message type with a fast path."""

IMU_ANGULAR_VELOCITY = slice(13, 16)
"""Indices of angular_velocity x, y, z among the 37 Imu doubles (after orientation, cov)."""

_NS_PER_S = 1_000_000_000


def _double_offset(frame_id_len: int) -> int:
    """Byte offset of the first double in the whole buffer (incl. 4-byte encapsulation)."""
    end = 12 + frame_id_len
    return 4 + end + (-end % 8)


def encode_stamped(t_ns: np.ndarray, frame_id: str, values: np.ndarray) -> list[bytes]:
    """Encode N messages ``header(stamp=t_ns[k], frame_id) + values[k]`` as CDR LE.

    Args:
        t_ns: stamps, integer ns, shape (N,), 0 <= t_ns < 2^31 s (ROS 2 Time.sec is int32).
        frame_id: header frame id of every message.
        values: float64 fields after the header, shape (N, m).

    Returns:
        One ``bytes`` per message, bitwise what the generic encoder produces.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    values = np.ascontiguousarray(values, dtype="<f8")
    n, m = values.shape
    frame = frame_id.encode() + b"\0"
    off = _double_offset(len(frame))
    size = off + 8 * m
    buf = np.zeros((n, size), dtype=np.uint8)
    buf[:, 1] = 1
    sec, nsec = np.divmod(t_ns, _NS_PER_S)
    buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    buf[:, 12:16] = np.frombuffer(np.uint32(len(frame)).astype("<u4").tobytes(), np.uint8)
    buf[:, 16 : 16 + len(frame)] = np.frombuffer(frame, np.uint8)
    buf[:, off:] = values.view(np.uint8).reshape(n, 8 * m)
    raw = buf.tobytes()
    return [raw[k * size : (k + 1) * size] for k in range(n)]


def decode_stamped(datas: list[bytes], n_doubles: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Decode messages of layout "header + ``n_doubles`` float64" in one numpy pass.

    Args:
        datas: raw CDR message payloads of one topic, in file order.
        n_doubles: float64 count after the header (see :data:`N_DOUBLES`).

    Returns:
        ``(t_ns (N,) int64 header stamps, values (N, n_doubles) float64)``, or None when any
        message is not little-endian CDR of exactly that layout (use the generic decoder).
    """
    n = len(datas)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros((0, n_doubles))
    lengths = np.fromiter((len(d) for d in datas), dtype=np.int64, count=n)
    t_ns = np.empty(n, np.int64)
    values = np.empty((n, n_doubles))
    for size in np.unique(lengths):
        idx = np.flatnonzero(lengths == size)
        if size < 16 + 8 * n_doubles:
            return None
        raw = b"".join(datas[k] for k in idx)
        buf = np.frombuffer(raw, dtype=np.uint8).reshape(len(idx), size)
        if np.any(buf[:, 0] != 0) or np.any(buf[:, 1] != 1):
            return None
        frame_len = buf[:, 12:16].copy().view("<u4").ravel().astype(np.int64)
        end = 12 + frame_len
        if np.any(4 + end + (-end % 8) + 8 * n_doubles != size):
            return None
        sec = buf[:, 4:8].copy().view("<i4").ravel().astype(np.int64)
        nsec = buf[:, 8:12].copy().view("<u4").ravel().astype(np.int64)
        t_ns[idx] = sec * _NS_PER_S + nsec
        values[idx] = buf[:, size - 8 * n_doubles :].copy().view("<f8")
    return t_ns, values
