"""Sensor specifications (data-sheet units) and true sensor errors.

:class:`SensorSpec` is what a log says about its sensors: the MCAP metadata record
``diacube.sensors``. The simulator draws errors from it and the estimators take their
priors and noise densities from it. :class:`SensorErrors` is the truth record
``diacube.truth`` (simulated logs only). Error model (docs/design.md §2, patent eq. 2):

- primaries: ``omega_true_b = (I + diag(s) + M) @ omega_meas_b - b_g``;
- secondary: ``a_b . omega_true_b = (1 + s_h) * omega_meas_h - b_h``;
- camera: ``theta_true_c = diag(1 + f_e, 1 + f_e, 1) @ theta_meas_c``; a renderer with
  nominal focal ``f_nom`` uses the true focal ``f_true = f_nom / (1 + f_e)``.

Time offsets (latencies, docs/design.md §2): an image stamped ``t`` was exposed at primary
time ``t - tau_c`` (``camera_time_offset_ms``); a secondary sample stamped ``t`` measured the
rate at primary time ``t - tau_h`` (``secondary_time_offset_ms``). Positive: stamped late.

Sample conventions (``GyroSpec.sample_convention``) say what a rate stamped ``t[k]`` is:
``hold`` the constant rate over ``[t[k], t[k+1])`` (diacube's own logs), ``instant`` the
instantaneous rate at ``t[k]`` (ROS drivers), ``previous`` the mean over ``(t[k-1], t[k]]``
(integrating gyros). :mod:`diacube.streams` converts every stream to ``hold`` for the
estimators.
"""

import dataclasses
import json
from dataclasses import dataclass, field

import numpy as np

from diacube.errors import LogFormatError
from diacube.frames import DEFAULT_SECONDARY_AXIS_B, default_R_bc

SAMPLE_CONVENTIONS = ("hold", "instant", "previous")
"""What a rate stamped ``t[k]`` stands for (module docstring)."""


@dataclass(frozen=True)
class GyroSpec:
    """Data sheet of one gyro (or a triad: the same figures on every axis).

    The ``*_sigma_*`` fields are 1-sigma priors of the constant errors; the others are
    noise densities. ``sample_convention`` is what a rate stamped ``t[k]`` stands for
    (module docstring: ``hold``, ``instant`` or ``previous``). ``time_offset_sigma_ms`` is
    the prior of the stream's latency behind the primaries (the secondary's ``tau_h``;
    unused for the primaries, the reference clock). Bias instability ``B`` is the Allan-deviation floor (``0.664 B``); the
    simulator makes it flicker-like, a sum of first-order Gauss-Markov processes whose
    longest correlation time is ``bias_corr_time_s`` (see ``diacube.sim.gyro_model``).
    """

    rate_hz: float = 200.0
    scale_factor_sigma_ppm: float = 5000.0
    misalignment_sigma_urad: float = 0.0
    bias_sigma_dph: float = 20.0
    arw_dprh: float = 0.2
    bias_instability_dph: float = 0.5
    bias_corr_time_s: float = 100.0
    rate_rw_dph_per_rth: float = 0.0
    quantization_rad: float = 0.0
    sample_convention: str = "hold"
    time_offset_sigma_ms: float = 20.0

    def __post_init__(self) -> None:
        if self.sample_convention not in SAMPLE_CONVENTIONS:
            raise ValueError(
                f"sample_convention must be one of {', '.join(SAMPLE_CONVENTIONS)}, "
                f"got {self.sample_convention!r}"
            )


MEMS_TRIAD = GyroSpec()
"""Primary triad defaults: MEMS class of docs/design.md §1."""

HRG_SECONDARY = GyroSpec(
    rate_hz=200.0,
    scale_factor_sigma_ppm=10.0,
    bias_sigma_dph=0.01,
    arw_dprh=0.002,
    bias_instability_dph=0.0005,
    bias_corr_time_s=300.0,
)
"""Secondary gyro defaults: hemispherical resonator gyro class of docs/design.md §1."""


@dataclass(frozen=True)
class CameraSpec:
    """Camera data sheet: nominal intrinsics, the prior on the focal error ``f_e`` and the
    prior on the camera-to-gyro time offset (latency) ``tau_c`` (module docstring)."""

    rate_hz: float = 10.0
    width_px: int = 640
    height_px: int = 480
    focal_nominal_px: float = 500.0
    focal_error_sigma_ppm: float = 10000.0
    pixel_noise_px: float = 0.5
    time_offset_sigma_ms: float = 20.0


@dataclass(frozen=True, eq=False)
class SensorSpec:
    """Everything a log states about its sensors (metadata record ``diacube.sensors``).

    Attributes:
        primary: primary triad data sheet.
        secondary: secondary gyro data sheet.
        camera: camera data sheet.
        secondary_axis_b: unit sensing axis of the secondary gyro in b, shape (3,).
        R_bc: camera-to-body rotation, shape (3, 3).
        latitude_deg: geodetic latitude of the (Earth-fixed) carrier.
        initial_q_nb_wxyz: initial attitude if known, shape (4,), else None.
        initial_attitude_sigma_deg: 1-sigma of that initial attitude per axis.
    """

    primary: GyroSpec = MEMS_TRIAD
    secondary: GyroSpec = HRG_SECONDARY
    camera: CameraSpec = field(default_factory=CameraSpec)
    secondary_axis_b: np.ndarray = field(default_factory=lambda: DEFAULT_SECONDARY_AXIS_B.copy())
    R_bc: np.ndarray = field(default_factory=default_R_bc)
    latitude_deg: float = 45.0
    initial_q_nb_wxyz: np.ndarray | None = None
    initial_attitude_sigma_deg: float = 1.0

    def __post_init__(self) -> None:
        axis = np.asarray(self.secondary_axis_b, dtype=float)
        if axis.shape != (3,) or not np.isclose(np.linalg.norm(axis), 1.0, atol=1e-6):
            raise ValueError(f"secondary_axis_b must be a unit 3-vector, got {axis}")
        R = np.asarray(self.R_bc, dtype=float)
        if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
            raise ValueError("R_bc must be a 3x3 rotation matrix")
        object.__setattr__(self, "secondary_axis_b", axis)
        object.__setattr__(self, "R_bc", R)
        if self.initial_q_nb_wxyz is not None:
            q = np.asarray(self.initial_q_nb_wxyz, dtype=float)
            if q.shape != (4,):
                raise ValueError("initial_q_nb_wxyz must have shape (4,)")
            object.__setattr__(self, "initial_q_nb_wxyz", q / np.linalg.norm(q))

    def to_metadata(self) -> dict[str, str]:
        """MCAP metadata record: one JSON value per top-level field."""
        return {k: json.dumps(_jsonable(v)) for k, v in _fields(self).items()}

    @classmethod
    def from_metadata(cls, record: dict[str, str], where: str = "") -> "SensorSpec":
        """Inverse of :meth:`to_metadata`; missing keys take defaults (per sensor role, see
        :data:`ROLE_DEFAULTS`), unknown keys fail."""
        kwargs = _parse_record(cls, record, where, "diacube.sensors")
        for name, default in ROLE_DEFAULTS.items():
            if name in kwargs:
                kwargs[name] = _sub_dataclass(
                    default, kwargs[name], where, f"diacube.sensors.{name}"
                )
        if "R_bc" in kwargs:
            kwargs["R_bc"] = parse_R_bc(kwargs["R_bc"], where)
        for name in ("secondary_axis_b", "initial_q_nb_wxyz"):
            if kwargs.get(name) is not None:
                kwargs[name] = np.asarray(kwargs[name], dtype=float)
        try:
            return cls(**kwargs)
        except ValueError as exc:
            raise LogFormatError(str(exc), where, "diacube.sensors") from exc


@dataclass(frozen=True, eq=False)
class SensorErrors:
    """True sensor errors of a simulated log (metadata record ``diacube.truth``).

    Attributes:
        scale_factor_ppm: primary scale-factor errors s, shape (3,).
        misalignment_urad: off-diagonal M (row-major, diagonal zero), shape (3, 3).
        drift_dph: primary constant drifts b_g, shape (3,).
        secondary_scale_factor_ppm: s_h.
        secondary_drift_dph: b_h.
        focal_error_ppm: f_e.
        camera_time_offset_ms: camera latency tau_c (module docstring).
        secondary_time_offset_ms: secondary latency tau_h.
    """

    scale_factor_ppm: np.ndarray
    drift_dph: np.ndarray
    misalignment_urad: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    secondary_scale_factor_ppm: float = 0.0
    secondary_drift_dph: float = 0.0
    focal_error_ppm: float = 0.0
    camera_time_offset_ms: float = 0.0
    secondary_time_offset_ms: float = 0.0

    def __post_init__(self) -> None:
        for name, shape in (
            ("scale_factor_ppm", (3,)),
            ("drift_dph", (3,)),
            ("misalignment_urad", (3, 3)),
        ):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
            object.__setattr__(self, name, value)

    def to_metadata(self) -> dict[str, str]:
        return {k: json.dumps(_jsonable(v)) for k, v in _fields(self).items()}

    @classmethod
    def from_metadata(cls, record: dict[str, str], where: str = "") -> "SensorErrors":
        """Inverse of :meth:`to_metadata`; a missing key is unknown (NaN), never zero."""
        kwargs = _parse_record(cls, record, where, "diacube.truth")
        for f in dataclasses.fields(cls):
            if f.name not in kwargs:
                shape = np.shape(getattr(_ZERO_ERRORS, f.name))
                kwargs[f.name] = np.full(shape, np.nan) if shape else float("nan")
            elif kwargs[f.name] is None:
                kwargs[f.name] = float("nan")
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise LogFormatError(str(exc), where, "diacube.truth") from exc


_ZERO_ERRORS = SensorErrors(scale_factor_ppm=np.zeros(3), drift_dph=np.zeros(3))

ROLE_DEFAULTS = {"primary": MEMS_TRIAD, "secondary": HRG_SECONDARY, "camera": CameraSpec()}
"""Data sheet of each sensor role: what a partial ``diacube.sensors.<role>`` record falls
back to for the fields it does not give."""


def parse_R_bc(value, where: str = "") -> np.ndarray:
    """``R_bc`` of a sensor record: a 3x3 nested list or a flat row-major 9-list (like a
    CameraInfo ``k``); anything else is a LogFormatError naming the expected shapes."""
    try:
        R = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        R = None
    if R is None or R.shape not in ((3, 3), (9,)):
        got = "a non-numeric value" if R is None else f"shape {list(R.shape)}"
        raise LogFormatError(
            f"expected a 3x3 nested list or a flat row-major list of 9 numbers, got {got}",
            where,
            "diacube.sensors.R_bc",
        )
    return R.reshape(3, 3)


def override_spec(spec: SensorSpec, overrides: dict[str, dict[str, float]]) -> SensorSpec:
    """``spec`` with per-sensor field overrides applied.

    Args:
        spec: the log's sensor record.
        overrides: sensor name ('primary', 'secondary', 'camera') to field values that
            replace those of that sensor (for example from a run config's ``[sensors.*]``).
    """
    changes = {
        name: dataclasses.replace(getattr(spec, name), **values)
        for name, values in overrides.items()
    }
    return dataclasses.replace(spec, **changes) if changes else spec


def _fields(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if dataclasses.is_dataclass(value):
        return {k: _jsonable(v) for k, v in _fields(value).items()}
    return value


def _parse_record(cls, record: dict[str, str], where: str, name: str) -> dict:
    known = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, text in record.items():
        if key not in known:
            raise LogFormatError(f"unknown key {key!r}", where, name)
        try:
            kwargs[key] = json.loads(text)
        except json.JSONDecodeError as exc:
            raise LogFormatError(f"key {key!r} is not valid JSON ({exc.msg})", where, name) from exc
    return kwargs


def _sub_dataclass(default, values, where: str, name: str):
    """``default`` (the role's data sheet) with the fields of ``values`` replaced."""
    if not isinstance(values, dict):
        raise LogFormatError("expected a JSON object", where, name)
    known = {f.name for f in dataclasses.fields(default)}
    unknown = set(values) - known
    if unknown:
        raise LogFormatError(f"unknown key {min(unknown)!r}", where, name)
    try:
        return dataclasses.replace(default, **values)
    except (TypeError, ValueError) as exc:
        raise LogFormatError(str(exc), where, name) from exc
