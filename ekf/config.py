"""EKF configuration (section ``[ekf]`` of a run config TOML)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class EkfConfig:
    """Options of the patent's filter."""
