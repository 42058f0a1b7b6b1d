"""Camera degradations applied by the renderer over time segments (scenario ``degraded``)."""

from dataclasses import dataclass

EFFECT_KINDS = ("fog", "low_texture", "lens_cap", "occluder", "motion_blur", "exposure")
OUTAGE_KINDS = ("fog", "low_texture", "lens_cap", "motion_blur")
"""Kinds that make a frame unusable at :data:`OUTAGE_MIN_STRENGTH` or more. Measured through
the frontend on ``degraded`` 120 s, seed 0 (docs/estimator_consistency.md §13): frames
accepted in fog 0.8 0 of 120, low texture 0.9 0 of 100, lens cap 0 of 80, motion blur 1.0
15 of 150; occluder 0.35 134 of 150 and exposure 0.6 100 of 100 stay usable."""
OUTAGE_MIN_STRENGTH = 0.8
"""Lowest strength of an outage kind measured unusable (fog 0.8)."""


@dataclass(frozen=True)
class CameraEffect:
    """One degradation over ``[t_start_s, t_end_s)``.

    Attributes:
        kind: one of :data:`EFFECT_KINDS`.
        t_start_s: start of the segment, s from log start.
        t_end_s: end of the segment, s.
        strength: kind-specific severity in [0, 1] (fog density, occluded image fraction,
            blur as a fraction of the motion during exposure, exposure change, ...).
    """

    kind: str
    t_start_s: float
    t_end_s: float
    strength: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in EFFECT_KINDS:
            raise ValueError(f"unknown camera effect {self.kind!r} (choose from {EFFECT_KINDS})")
        if not self.t_end_s > self.t_start_s:
            raise ValueError("camera effect: t_end_s must be after t_start_s")

    def active(self, t_s: float) -> bool:
        return self.t_start_s <= t_s < self.t_end_s

    @property
    def outage(self) -> bool:
        """Frames exposed during this effect are unusable (:data:`OUTAGE_KINDS`)."""
        return self.kind in OUTAGE_KINDS and self.strength >= OUTAGE_MIN_STRENGTH
