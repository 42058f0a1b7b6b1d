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


def write_log(path: str | os.PathLike, log: Log, topics: TopicMap | None = None) -> None:
    """Write ``log`` to ``path`` (atomic: nothing at ``path`` if anything fails).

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
        if log.primary is not None and tm.primary:
            w.write_stamped(
                tm.primary,
                ros2_schemas.IMU,
                stamps_ns(log.primary.t_s, log.t0_ns),
                FRAME_BODY,
                imu_values(log.primary.omega_b_radps),
            )
        if log.secondary is not None and tm.secondary:
            n = len(log.secondary.t_s)
            vec = np.zeros((n, 3))
            vec[:, 0] = log.secondary.omega_h_radps
            w.write_stamped(
                tm.secondary,
                ros2_schemas.VECTOR3_STAMPED,
                stamps_ns(log.secondary.t_s, log.t0_ns),
                FRAME_SECONDARY,
                vec,
            )
        if log.camera is not None and len(log.camera.t_s):
            t_cam = stamps_ns(log.camera.t_s, log.t0_ns).tolist()
            if tm.camera_info:
                w.write(
                    tm.camera_info,
                    ros2_schemas.CAMERA_INFO,
                    _camera_info_msg(log.camera, t_cam[0]),
                    t_cam[0],
                )
            if tm.camera_image:
                for t, data, fmt in zip(t_cam, log.camera.data, log.camera.format, strict=True):
                    msg = {"header": header(t, FRAME_CAMERA), "format": fmt, "data": bytes(data)}
                    w.write(tm.camera_image, ros2_schemas.COMPRESSED_IMAGE, msg, t)
        if log.truth is not None:
            t_truth = stamps_ns(log.truth.t_s, log.t0_ns)
            if tm.truth_attitude:
                q = quat_wxyz_from_matrix(log.truth.R_nb)
                w.write_stamped(
                    tm.truth_attitude,
                    ros2_schemas.QUATERNION_STAMPED,
                    t_truth,
                    FRAME_NED,
                    q[:, [1, 2, 3, 0]],
                )
            if tm.truth_angular_velocity:
                w.write_stamped(
                    tm.truth_angular_velocity,
                    ros2_schemas.VECTOR3_STAMPED,
                    t_truth,
                    FRAME_BODY,
                    log.truth.omega_b_radps,
                )
            if log.truth.b_g_radps is not None and tm.truth_gyro_bias:
                w.write_stamped(
                    tm.truth_gyro_bias,
                    ros2_schemas.VECTOR3_STAMPED,
                    t_truth,
                    FRAME_BODY,
                    log.truth.b_g_radps,
                )
