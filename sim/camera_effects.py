"""Camera degradations applied by the renderer over time segments (scenario ``degraded``)."""

from dataclasses import dataclass

EFFECT_KINDS = ("fog", "low_texture", "lens_cap", "occluder", "motion_blur", "exposure")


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
