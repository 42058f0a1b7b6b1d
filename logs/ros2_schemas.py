"""ROS 2 message definitions embedded in diacube MCAP logs (no ROS install needed).

Each definition is in the rosbag2 / MCAP ``ros2msg`` concatenated text format: the main
type, then every dependency after a line of 80 ``=`` and ``MSG: <package>/<Type>``. This is
what ``mcap-ros2-support`` parses and what Foxglove reads, so custom ``diacube_msgs`` types
show up with their field names in any MCAP viewer. The standard definitions are those of
ROS 2 Humble (``sensor_msgs``, ``geometry_msgs``, ``std_msgs``, ``builtin_interfaces``).
"""

_SEP = "=" * 80

_DEFS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "sensor_msgs/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    ),
    "sensor_msgs/msg/Imu": (
        "std_msgs/Header header\n"
        "geometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n"
    ),
    "geometry_msgs/msg/Vector3Stamped": "std_msgs/Header header\ngeometry_msgs/Vector3 vector\n",
    "geometry_msgs/msg/QuaternionStamped": (
        "std_msgs/Header header\ngeometry_msgs/Quaternion quaternion\n"
    ),
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "sensor_msgs/msg/CameraInfo": (
        "std_msgs/Header header\n"
        "uint32 height\n"
        "uint32 width\n"
        "string distortion_model\n"
        "float64[] d\n"
        "float64[9] k\n"
        "float64[9] r\n"
        "float64[12] p\n"
        "uint32 binning_x\n"
        "uint32 binning_y\n"
        "sensor_msgs/RegionOfInterest roi\n"
    ),
    "diacube_msgs/msg/KeyframeState": (
        "# One estimator keyframe state, SI units, correction convention of diacube.sensors.\n"
        "# Covariance matrices row-major 3x3; attitude covariance of the right (body)\n"
        "# perturbation R_nb_true = R_nb_est Exp(dtheta_b).\n"
        "std_msgs/Header header\n"
        "float64[4] q_nb_wxyz\n"
        "float64[9] p_att_rad2\n"
        "float64[3] s\n"
        "float64[9] p_s\n"
        "float64[3] b_g_radps\n"
        "float64[9] p_bg\n"
        "float64 s_h\n"
        "float64 var_s_h\n"
        "float64 b_h_radps\n"
        "float64 var_b_h\n"
        "float64 f_e\n"
        "float64 var_f_e\n"
    ),
    "diacube_msgs/msg/ScalarErrors": (
        "# Scalar sensor-error estimates with 1-sigma, data-sheet units.\n"
        "std_msgs/Header header\n"
        "float64 secondary_scale_factor_ppm\n"
        "float64 secondary_scale_factor_sigma_ppm\n"
        "float64 secondary_drift_dph\n"
        "float64 secondary_drift_sigma_dph\n"
        "float64 focal_error_ppm\n"
        "float64 focal_error_sigma_ppm\n"
    ),
    "diacube_msgs/msg/Calibration": (
        "# Misalignment and time offsets of one keyframe, SI units; NaN where not estimated.\n"
        "# m_rad = [M01, M02, M10, M12, M20, M21] of I + diag(s) + M, p_m its 6x6 covariance\n"
        "# (row-major); tau_c_s / tau_h_s camera / secondary latency behind the primaries.\n"
        "std_msgs/Header header\n"
        "float64[6] m_rad\n"
        "float64[36] p_m\n"
        "float64 tau_c_s\n"
        "float64 var_tau_c\n"
        "float64 tau_h_s\n"
        "float64 var_tau_h\n"
    ),
    "diacube_msgs/msg/TimeOffsets": (
        "# Time offsets (latency behind the primaries) with 1-sigma, ms; NaN: not estimated.\n"
        "std_msgs/Header header\n"
        "float64 camera_time_offset_ms\n"
        "float64 camera_time_offset_sigma_ms\n"
        "float64 secondary_time_offset_ms\n"
        "float64 secondary_time_offset_sigma_ms\n"
    ),
    "diacube_msgs/msg/RelativeRotation": (
        "# Camera relative rotation (frontend output, diacube.relative_rotations):\n"
        "# header.stamp = test image time, t_ref = reference image time;\n"
        "# theta_meas_c = Log(R_cref_ctest) through the nominal focal, rad, reference camera\n"
        "# frame; covariance row-major 3x3, rad^2; reason empty when accepted.\n"
        "std_msgs/Header header\n"
        "builtin_interfaces/Time t_ref\n"
        "float64[3] theta_meas_c\n"
        "float64[9] cov_c_rad2\n"
        "float64 confidence\n"
        "bool accepted\n"
        "string reason\n"
        "string[] component_names\n"
        "float64[] component_values\n"
    ),
}

_DEPENDENCIES = {
    "std_msgs/Header": ["builtin_interfaces/Time"],
    "sensor_msgs/msg/Imu": ["std_msgs/Header", "geometry_msgs/Quaternion", "geometry_msgs/Vector3"],
    "geometry_msgs/msg/Vector3Stamped": ["std_msgs/Header", "geometry_msgs/Vector3"],
    "geometry_msgs/msg/QuaternionStamped": ["std_msgs/Header", "geometry_msgs/Quaternion"],
    "sensor_msgs/msg/CompressedImage": ["std_msgs/Header"],
    "sensor_msgs/msg/CameraInfo": ["std_msgs/Header", "sensor_msgs/RegionOfInterest"],
    "diacube_msgs/msg/KeyframeState": ["std_msgs/Header"],
    "diacube_msgs/msg/ScalarErrors": ["std_msgs/Header"],
    "diacube_msgs/msg/Calibration": ["std_msgs/Header"],
    "diacube_msgs/msg/TimeOffsets": ["std_msgs/Header"],
    "diacube_msgs/msg/RelativeRotation": ["std_msgs/Header", "builtin_interfaces/Time"],
}

IMU = "sensor_msgs/msg/Imu"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
QUATERNION_STAMPED = "geometry_msgs/msg/QuaternionStamped"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
KEYFRAME_STATE = "diacube_msgs/msg/KeyframeState"
SCALAR_ERRORS = "diacube_msgs/msg/ScalarErrors"
CALIBRATION = "diacube_msgs/msg/Calibration"
TIME_OFFSETS = "diacube_msgs/msg/TimeOffsets"
RELATIVE_ROTATION = "diacube_msgs/msg/RelativeRotation"

SCHEMA_NAMES = (
    IMU,
    VECTOR3_STAMPED,
    QUATERNION_STAMPED,
    COMPRESSED_IMAGE,
    CAMERA_INFO,
    KEYFRAME_STATE,
    SCALAR_ERRORS,
    CALIBRATION,
    TIME_OFFSETS,
    RELATIVE_ROTATION,
)
"""The message types a diacube writer can write."""


def _closure(name: str) -> list[str]:
    out: list[str] = []
    for dep in _DEPENDENCIES.get(name, []):
        for sub in [*_closure(dep), dep]:
            if sub not in out:
                out.append(sub)
    return out


def msgdef(name: str) -> str:
    """Concatenated ``ros2msg`` definition text of ``name`` (e.g. 'sensor_msgs/msg/Imu').

    Raises:
        KeyError: for a type diacube does not define.
    """
    if name not in SCHEMA_NAMES:
        raise KeyError(f"no embedded definition for {name!r}; known: {', '.join(SCHEMA_NAMES)}")
    parts = [_DEFS[name]]
    for dep in _closure(name):
        parts.append(f"{_SEP}\nMSG: {dep}\n{_DEFS[dep]}")
    return "".join(parts)
