"""Write a :class:`~diacube.streams.Log` as a self-describing ROS 2 MCAP file.

Topics and types: docs/log_format.md. Every message's MCAP log time equals its header stamp,
``stamp_ns = log.t0_ns + round(t_s * 1e9)`` (numpy ``rint``: half to even), which
:func:`diacube.logs.reader.read_log` inverts as ``t_s = (stamp_ns - t0_ns) / 1e9``; ``t0_ns``
is stored in the ``diacube.log`` metadata record. CameraInfo is written once, stamped with
the first frame (diacube intrinsics are constant over a log). The file is written atomically.
"""

import json
import os

import numpy as np

from diacube.frames import quat_wxyz_from_matrix
from diacube.logs import ros2_schemas
from diacube.logs.mcap_writer import Ros2McapWriter, header
from diacube.logs.topics import TopicMap
from diacube.streams import CameraFrames, Log
from diacube.units import stamps_ns

FORMAT_VERSION = 1
"""Version of the diacube log layout, in the ``diacube.log`` metadata record."""

FRAME_BODY = "body"
FRAME_SECONDARY = "secondary_axis"
FRAME_CAMERA = "camera"
FRAME_NED = "ned"


def imu_values(omega_b_radps: np.ndarray) -> np.ndarray:
    """The 37 float64 Imu fields for gyro-only samples (orientation and acceleration unknown).

    orientation = identity with orientation_covariance[0] = -1, angular_velocity = the rates,
    angular_velocity_covariance = 0 (unknown), linear_acceleration = 0 with
    linear_acceleration_covariance[0] = -1 (ROS convention: field not provided).
    """
    n = len(omega_b_radps)
    v = np.zeros((n, 37))
    v[:, 3] = 1.0
    v[:, 4] = -1.0
    v[:, 13:16] = omega_b_radps
    v[:, 28] = -1.0
    return v


def _camera_info_msg(cam: CameraFrames, t_ns: int) -> dict:
    K = cam.info.K
    P = np.zeros((3, 4))
    P[:, :3] = K
    return {
        "header": header(t_ns, FRAME_CAMERA),
        "height": int(cam.info.height_px),
        "width": int(cam.info.width_px),
        "distortion_model": cam.info.distortion_model,
        "d": [float(x) for x in cam.info.D],
        "k": [float(x) for x in K.ravel()],
        "r": [float(x) for x in np.eye(3).ravel()],
        "p": [float(x) for x in P.ravel()],
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


INTERLEAVE_WINDOW_S = 1.0
"""Streams are written window by window of this many seconds of log time, every topic's
samples of a window before the next window, so the file's chunks follow time and a file
cut anywhere keeps every stream up to the cut."""


def write_log(path: str | os.PathLike, log: Log, topics: TopicMap | None = None) -> None:
    """Write ``log`` to ``path`` (atomic: nothing at ``path`` if anything fails).

    Messages of all topics are interleaved by time in windows of
    :data:`INTERLEAVE_WINDOW_S` (metadata records come first).

    Args:
        path: output .mcap file.
        log: the streams; absent streams (None) and roles mapped to '' are not written.
        topics: topic names (None = diacube defaults).
    """
    tm = topics or TopicMap()
    with Ros2McapWriter(path) as w:
        w.metadata("diacube.log", {"format_version": str(FORMAT_VERSION), "t0_ns": str(log.t0_ns)})
        w.metadata("diacube.sensors", log.sensors.to_metadata())
        if log.truth is not None and log.truth.errors is not None:
            w.metadata("diacube.truth", log.truth.errors.to_metadata())
        if log.skipped or log.warnings:
            w.metadata(
                "diacube.source",
                {"skipped": json.dumps(log.skipped), "warnings": json.dumps(list(log.warnings))},
            )
        streams = _stamped_streams(log, tm)
        images = _image_writer(w, log, tm)
        window_ns = int(INTERLEAVE_WINDOW_S * 1e9)
        done = [0] * len(streams)
        while True:
            pending = [int(s[2][k]) for s, k in zip(streams, done, strict=True) if k < len(s[2])]
            if images is not None and images.next < len(images.t_ns):
                pending.append(int(images.t_ns[images.next]))
            if not pending:
                return
            end_ns = min(pending) + window_ns
            for i, (topic, schema, t_ns, frame, values_of) in enumerate(streams):
                lo, hi = done[i], int(np.searchsorted(t_ns, end_ns, side="left"))
                if hi > lo:
                    w.write_stamped(topic, schema, t_ns[lo:hi], frame, values_of(lo, hi))
                    done[i] = hi
            if images is not None:
                images.write_until(end_ns)


def _stamped_streams(log: Log, tm: TopicMap) -> list[tuple]:
    """(topic, schema, stamps_ns, frame_id, values_of) of every "header + float64" stream;
    ``values_of(lo, hi)`` gives the message values of samples ``lo:hi``, so the writer
    builds them window by window (the Imu rows are 37 float64 per sample)."""
    out = []
    if log.primary is not None and tm.primary:
        omega_b = log.primary.omega_b_radps
        out.append(
            (
                tm.primary,
                ros2_schemas.IMU,
                stamps_ns(log.primary.t_s, log.t0_ns),
                FRAME_BODY,
                lambda lo, hi: imu_values(omega_b[lo:hi]),
            )
        )
    if log.secondary is not None and tm.secondary:
        omega_h = log.secondary.omega_h_radps
        out.append(
            (
                tm.secondary,
                ros2_schemas.VECTOR3_STAMPED,
                stamps_ns(log.secondary.t_s, log.t0_ns),
                FRAME_SECONDARY,
                lambda lo, hi: _on_x(omega_h[lo:hi]),
            )
        )
    if log.truth is not None:
        truth = log.truth
        t_truth = stamps_ns(truth.t_s, log.t0_ns)
        if tm.truth_attitude:
            out.append(
                (
                    tm.truth_attitude,
                    ros2_schemas.QUATERNION_STAMPED,
                    t_truth,
                    FRAME_NED,
                    lambda lo, hi: quat_wxyz_from_matrix(truth.R_nb[lo:hi])[:, [1, 2, 3, 0]],
                )
            )
        if tm.truth_angular_velocity:
            out.append(
                (
                    tm.truth_angular_velocity,
                    ros2_schemas.VECTOR3_STAMPED,
                    t_truth,
                    FRAME_BODY,
                    lambda lo, hi: truth.omega_b_radps[lo:hi],
                )
            )
        if truth.b_g_radps is not None and tm.truth_gyro_bias:
            out.append(
                (
                    tm.truth_gyro_bias,
                    ros2_schemas.VECTOR3_STAMPED,
                    t_truth,
                    FRAME_BODY,
                    lambda lo, hi: truth.b_g_radps[lo:hi],
                )
            )
    return out


def _on_x(omega_h_radps: np.ndarray) -> np.ndarray:
    """Vector3 rows ``(omega_h, 0, 0)`` of secondary samples."""
    vec = np.zeros((len(omega_h_radps), 3))
    vec[:, 0] = omega_h_radps
    return vec


class _ImageWriter:
    """Camera frames written in time order, CameraInfo once before the first frame."""

    def __init__(self, w: Ros2McapWriter, cam: CameraFrames, t0_ns: int, tm: TopicMap):
        self.w, self.cam, self.tm = w, cam, tm
        self.t_ns = stamps_ns(cam.t_s, t0_ns)
        self.next = 0
        self._data = iter(cam.data)

    def write_until(self, end_ns: int) -> None:
        while self.next < len(self.t_ns) and self.t_ns[self.next] < end_ns:
            k, t = self.next, int(self.t_ns[self.next])
            if k == 0 and self.tm.camera_info:
                info = _camera_info_msg(self.cam, t)
                self.w.write(self.tm.camera_info, ros2_schemas.CAMERA_INFO, info, t)
            if self.tm.camera_image:
                msg = {
                    "header": header(t, FRAME_CAMERA),
                    "format": self.cam.format[k],
                    "data": bytes(next(self._data)),
                }
                self.w.write(self.tm.camera_image, ros2_schemas.COMPRESSED_IMAGE, msg, t)
            self.next += 1


def _image_writer(w: Ros2McapWriter, log: Log, tm: TopicMap) -> _ImageWriter | None:
    if log.camera is None or not len(log.camera.t_s):
        return None
    if not (tm.camera_info or tm.camera_image):
        return None
    return _ImageWriter(w, log.camera, log.t0_ns, tm)
