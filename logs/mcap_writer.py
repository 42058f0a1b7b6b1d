"""Write ROS 2 messages and metadata records to an MCAP file, atomically.

The one writer of every diacube MCAP output (logs, estimates, frontend output)::

    from diacube.logs.mcap_writer import Ros2McapWriter

    with Ros2McapWriter("out.mcap") as w:
        w.write("/estimate/drift_dph", "geometry_msgs/msg/Vector3Stamped",
                {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "body"},
                 "vector": {"x": 1.0, "y": 2.0, "z": 3.0}}, t_ns=1_000_000_000)
        w.metadata("diacube.sensors", spec.to_metadata())

Message dicts follow the ROS 2 field names; array fields are lists or bytes (not numpy
arrays). Schemas come from :mod:`diacube.logs.ros2_schemas` and are embedded in the file.
``t_ns`` is the MCAP log time and publish time (diacube sets it equal to the header stamp).
For long "header + float64" streams, :meth:`Ros2McapWriter.write_stamped` encodes a whole
array at once (:mod:`diacube.logs.cdr_fast`). Chunks are zstd-compressed. The file appears
at ``path`` only when the ``with`` block exits without an exception
(:func:`diacube.atomic.atomic_path`); on failure nothing is left there.
"""

import contextlib
import os
from pathlib import Path
from typing import Any, Self

import numpy as np

from diacube.atomic import atomic_path
from diacube.logs import cdr_fast, ros2_schemas

CHUNK_SIZE_BYTES = 4 * 1024 * 1024
"""Uncompressed chunk size target: large chunks compress better and read faster."""


def stamp(t_ns: int) -> dict[str, int]:
    """``builtin_interfaces/Time`` dict of an integer-ns time."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


def header(t_ns: int, frame_id: str) -> dict[str, Any]:
    """``std_msgs/Header`` dict."""
    return {"stamp": stamp(t_ns), "frame_id": frame_id}


class Ros2McapWriter:
    """Context manager writing a ROS 2 MCAP file atomically (see the module docstring).

    Args:
        path: output file; written to a temporary file beside it and renamed on success.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._stack = contextlib.ExitStack()
        self._writer = None
        self._schemas: dict[str, int] = {}
        self._encoders: dict[str, Any] = {}
        self._channels: dict[str, tuple[int, str]] = {}

    def __enter__(self) -> Self:
        from mcap.writer import CompressionType, Writer

        tmp = self._stack.enter_context(atomic_path(self.path))
        stream = self._stack.enter_context(open(tmp, "wb"))
        self._writer = Writer(stream, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="diacube")
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._writer.finish()
        finally:
            self._stack.__exit__(exc_type, exc, tb)

    def _schema(self, schema_name: str) -> int:
        schema = self._schemas.get(schema_name)
        if schema is None:
            from mcap.well_known import SchemaEncoding

            text = ros2_schemas.msgdef(schema_name)
            schema = self._writer.register_schema(schema_name, SchemaEncoding.ROS2, text.encode())
            self._schemas[schema_name] = schema
        return schema

    def _encoder(self, schema_name: str):
        encoder = self._encoders.get(schema_name)
        if encoder is None:
            from mcap_ros2._dynamic import serialize_dynamic

            encoder = serialize_dynamic(schema_name, ros2_schemas.msgdef(schema_name))[schema_name]
            self._encoders[schema_name] = encoder
        return encoder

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
        self._writer.add_message(
            channel_id=channel, log_time=t, publish_time=t, sequence=0, data=data
        )

    def write_stamped(
        self, topic: str, schema_name: str, t_ns: np.ndarray, frame_id: str, values: np.ndarray
    ) -> None:
        """Write N "header + float64" messages from arrays (fast path, one call per topic).

        Args:
            topic: channel topic.
            schema_name: 'sensor_msgs/msg/Imu' (values (N, 37) in field order),
                'geometry_msgs/msg/Vector3Stamped' ((N, 3) x y z) or
                'geometry_msgs/msg/QuaternionStamped' ((N, 4) x y z w).
            t_ns: header stamps and log times, integer ns, (N,).
            frame_id: header frame id.
            values: (N, m) float64.
        """
        m = cdr_fast.N_DOUBLES[schema_name]
        values = np.asarray(values, dtype=float)
        if values.ndim != 2 or values.shape[1] != m or len(values) != len(t_ns):
            raise ValueError(f"{topic}: expected values of shape ({len(t_ns)}, {m})")
        channel = self._channel(topic, schema_name)
        add = self._writer.add_message
        t_list = np.asarray(t_ns, dtype=np.int64).tolist()
        for t, data in zip(t_list, cdr_fast.encode_stamped(t_ns, frame_id, values), strict=True):
            add(channel_id=channel, log_time=t, publish_time=t, sequence=0, data=data)

    def _channel(self, topic: str, schema_name: str) -> int:
        entry = self._channels.get(topic)
        if entry is None:
            channel = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schema(schema_name)
            )
            entry = self._channels[topic] = (channel, schema_name)
        if entry[1] != schema_name:
            raise ValueError(f"{topic}: already written as {entry[1]}, not {schema_name}")
        return entry[0]

    def metadata(self, name: str, record: dict[str, str]) -> None:
        """Write an MCAP metadata record (string keys and values)."""
        self._writer.add_metadata(name, record)
