"""Topic mapping: which MCAP topic carries which diacube stream.

Defaults are the diacube names (docs/log_format.md). A real log with other names is read
through a mapping file, TOML or YAML, with keys equal to the :class:`TopicMap` fields::

    # robot_localization.toml
    primary = "/imu/data"

or CLI overrides ``--topic primary=/imu/data``. An empty name (``camera_image = ""``)
means "do not read this stream". An unknown key is an error naming the file and key.
"""

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

from diacube.errors import ConfigError


@dataclass(frozen=True)
class TopicMap:
    """Topic name per diacube stream role ('' = not read/written)."""

    primary: str = "/imu/primary"
    secondary: str = "/gyro/secondary"
    camera_image: str = "/camera/image/compressed"
    camera_info: str = "/camera/camera_info"
    truth_attitude: str = "/truth/attitude"
    truth_angular_velocity: str = "/truth/angular_velocity"
    truth_gyro_bias: str = "/truth/gyro_bias"

    @classmethod
    def roles(cls) -> tuple[str, ...]:
        """The role names (field names)."""
        return tuple(f.name for f in dataclasses.fields(cls))

    def with_overrides(self, overrides: list[str] | None, where: str = "--topic") -> "TopicMap":
        """This map with ``role=/name`` overrides applied (CLI ``--topic``)."""
        changes = {}
        for item in overrides or []:
            role, sep, name = item.partition("=")
            role = role.strip()
            if not sep:
                raise ConfigError(f"expected role=/name, got {item!r}", where)
            _check_role(role, where)
            changes[role] = name.strip()
        return dataclasses.replace(self, **changes)


def _check_role(role: str, where: str) -> None:
    if role not in TopicMap.roles():
        raise ConfigError(
            f"unknown topic role {role!r} (known: {', '.join(TopicMap.roles())})", where, role
        )


def load_topic_map(path: str | Path) -> TopicMap:
    """Read a TOML (``.toml``) or YAML (``.yaml``/``.yml``) mapping file.

    Raises:
        ConfigError: missing or unparsable file, unknown key, non-string value.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read topic map ({exc.strerror})", str(path)) from exc
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"invalid YAML ({exc})".replace("\n", " "), str(path)) from exc
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"invalid TOML ({exc})", str(path)) from exc
    if not isinstance(data, dict):
        raise ConfigError("expected a mapping of role = topic", str(path))
    for key, value in data.items():
        _check_role(str(key), str(path))
        if not isinstance(value, str):
            raise ConfigError(f"expected a topic name string, got {value!r}", str(path), key)
    return TopicMap(**data)


def resolve_topic_map(path: str | Path | None, overrides: list[str] | None) -> TopicMap:
    """The map of the CLI: defaults, then the file ``path`` if given, then ``overrides``."""
    base = load_topic_map(path) if path is not None else TopicMap()
    return base.with_overrides(overrides)
