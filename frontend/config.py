"""Frontend configuration (section ``[frontend]`` of a run config TOML)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class FrontendConfig:
    """Options of the image frontend."""
