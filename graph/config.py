"""Smoother configuration (section ``[smoother]`` of a run config TOML)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class SmootherConfig:
    """Options of the factor-graph smoothers."""
