"""Run configuration: one dataclass per module, composed into :class:`RunConfig`, read from TOML.

A TOML file has sections ``[smoother]``, ``[ekf]``, ``[frontend]``, ``[diagnostics]`` whose
keys equal the field names of the module configs, ``[noise]`` (:class:`diacube.noise.ProcessNoise`,
the process noise shared by the smoothers and the EKF), and optionally ``[sensors.primary]``,
``[sensors.secondary]``, ``[sensors.camera]`` (fields of :class:`diacube.sensors.GyroSpec` /
:class:`~diacube.sensors.CameraSpec`) that override the log's ``diacube.sensors`` record,
for example with noise figures from ``diacube allan``. An unknown section or key is an
error naming the file and key; a noise key of the former ``[smoother]`` / ``[ekf]`` sections
is an error saying where it moved (:data:`MOVED_KEYS`).
"""

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from diacube.diagnostics import DiagnosticsConfig
from diacube.ekf.config import EkfConfig
from diacube.errors import ConfigError
from diacube.frontend.config import FrontendConfig
from diacube.graph.config import SmootherConfig
from diacube.noise import ProcessNoise
from diacube.sensors import CameraSpec, GyroSpec, SensorSpec, override_spec

_SENSOR_SECTIONS = {"primary": GyroSpec, "secondary": GyroSpec, "camera": CameraSpec}

MOVED_KEYS = {
    ("smoother", "drift_rw_dph_per_rth"): "moved to [noise] drift_rw_dph_per_rth",
    ("smoother", "scale_factor_rw_ppm_per_rth"): "moved to [noise] scale_factor_rw_ppm_per_rth",
    ("ekf", "scale_factor_rw_ppm_per_rth"): "moved to [noise] scale_factor_rw_ppm_per_rth",
    ("ekf", "drift_rw_scale"): (
        "replaced by [noise] drift_rw_dph_per_rth (deg/h/sqrt(h); negative: the data sheet's)"
    ),
    ("smoother", "noise"): "the process noise is the [noise] section",
    ("ekf", "noise"): "the process noise is the [noise] section",
}
"""(section, key) of former keys -> where the value goes now."""


@dataclass(frozen=True)
class RunConfig:
    """All options of one run.

    Attributes:
        smoother, ekf, frontend, diagnostics: the module configs.
        noise: process noise shared by the smoothers and the EKF; it replaces the ``noise``
            of ``smoother`` and ``ekf``, so both sections always carry this one.
        sensor_overrides: per sensor ('primary', 'secondary', 'camera'), field values that
            replace those of the log's sensor record.
    """

    smoother: SmootherConfig = field(default_factory=SmootherConfig)
    ekf: EkfConfig = field(default_factory=EkfConfig)
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    diagnostics: DiagnosticsConfig = field(default_factory=DiagnosticsConfig)
    sensor_overrides: dict[str, dict[str, float]] = field(default_factory=dict)
    noise: ProcessNoise = field(default_factory=ProcessNoise)

    def __post_init__(self) -> None:
        for name in ("smoother", "ekf"):
            section = getattr(self, name)
            object.__setattr__(self, name, dataclasses.replace(section, noise=self.noise))

    def apply_sensor_overrides(self, spec: SensorSpec) -> SensorSpec:
        """``spec`` with the overrides of this config applied."""
        return override_spec(spec, self.sensor_overrides)


def load_config(path: str | Path) -> RunConfig:
    """Read a run config TOML; unknown sections or keys, wrong types and values out of their
    range (declared with the config fields) raise ConfigError naming the file and key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError("file not found", str(path)) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML ({exc})", str(path)) from exc
    sections = {
        "smoother": SmootherConfig,
        "ekf": EkfConfig,
        "frontend": FrontendConfig,
        "diagnostics": DiagnosticsConfig,
        "noise": ProcessNoise,
    }
    kwargs = {}
    for name, table in data.items():
        if name == "sensors":
            kwargs["sensor_overrides"] = {
                sensor: _check_table(
                    _SENSOR_SECTIONS.get(sensor), values, path, f"sensors.{sensor}"
                )
                for sensor, values in _as_table(table, path, "sensors").items()
            }
        elif name in sections:
            values = _check_table(sections[name], table, path, name)
            try:
                kwargs[name] = sections[name](**values)
            except ConfigError as exc:
                raise ConfigError(exc.message, str(path), f"{name}.{exc.field}") from exc
        else:
            raise ConfigError(f"unknown section [{name}]", str(path), name)
    return RunConfig(**kwargs)


def _as_table(value, path: Path, name: str) -> dict:
    if not isinstance(value, dict):
        raise ConfigError("expected a table", str(path), name)
    return value


def _check_table(cls, table, path: Path, name: str) -> dict:
    if cls is None:
        raise ConfigError(f"unknown section [{name}]", str(path), name)
    table = _as_table(table, path, name)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in table.items():
        if (name, key) in MOVED_KEYS:
            raise ConfigError(MOVED_KEYS[name, key], str(path), f"{name}.{key}")
        if key not in fields:
            raise ConfigError(f"unknown key {key!r}", str(path), f"{name}.{key}")
        default = getattr(cls(), key)
        if (
            isinstance(default, bool) != isinstance(value, bool)
            or (isinstance(default, (int, float)) and not isinstance(value, (int, float)))
            or (isinstance(default, str) and not isinstance(value, str))
        ):
            raise ConfigError(
                f"expected {type(default).__name__}, got {value!r}", str(path), f"{name}.{key}"
            )
    return dict(table)
