"""Named scenarios: a commanded-rate profile, camera effects and an initial attitude each.

Durations are chosen by the caller: rate profiles repeat their piece sequence and the camera
effects repeat with ``effects_period_s`` (:meth:`Scenario.camera_effects`). Rotation rates
stay at or below about 25 deg/s so the 10 Hz camera frontend can follow.
"""

from dataclasses import dataclass

from diacube.errors import ConfigError
from diacube.sim.camera_effects import CameraEffect
from diacube.sim.profile import Oscillation, Pause, RateProfile, Turn, Vibration

SQ2 = 2.0**-0.5


@dataclass(frozen=True)
class Scenario:
    """One named scenario.

    Attributes:
        name: registry name (``diacube simulate --scenario``).
        description: one line for ``diacube simulate --list``.
        profile: commanded ``omega_nb_b(t)``.
        effects: camera degradations over one effects period, times from the period start.
        effects_period_s: period with which ``effects`` repeat (None: no effects).
        initial_ypr_deg: initial heading, pitch, roll of ``R_nb``, deg.
    """

    name: str
    description: str
    profile: RateProfile
    effects: tuple[CameraEffect, ...] = ()
    effects_period_s: float | None = None
    initial_ypr_deg: tuple[float, float, float] = (30.0, 0.0, 0.0)

    def camera_effects(self, duration_s: float) -> tuple[CameraEffect, ...]:
        """The effects repeated over ``[0, duration_s)`` (segments clipped at the end)."""
        if not self.effects or self.effects_period_s is None:
            return ()
        out = []
        start = 0.0
        while start < duration_s:
            for e in self.effects:
                t0, t1 = start + e.t_start_s, min(start + e.t_end_s, duration_s)
                if t0 < t1:
                    out.append(CameraEffect(e.kind, t0, t1, e.strength))
            start += self.effects_period_s
        return tuple(out)

    def outage_windows_s(self, duration_s: float) -> tuple[tuple[float, float], ...]:
        """``[start, end)`` exposure-time windows of the effects over ``[0, duration_s)``
        that make frames unusable (:attr:`CameraEffect.outage`): what a camera stand-in
        without images (:func:`diacube.testing.truth_fed_rotations`) must leave out."""
        return tuple((e.t_start_s, e.t_end_s) for e in self.camera_effects(duration_s) if e.outage)


def _there_and_back(axis: tuple[float, float, float], angle_deg: float, turn_s: float):
    """Turn by ``angle`` about ``axis``, hold, turn back, hold: keeps the attitude bounded."""
    return (
        Turn(axis, angle_deg, turn_s),
        Pause(2.0),
        Turn(axis, -angle_deg, turn_s),
        Pause(3.0),
    )


SURVEY_PROFILE = RateProfile(
    pieces=(
        Pause(5.0),
        *_there_and_back((1.0, 0.0, 0.0), 60.0, 5.0),
        *_there_and_back((0.0, 1.0, 0.0), 45.0, 4.0),
        *_there_and_back((0.0, 0.0, 1.0), 60.0, 5.0),
        *_there_and_back((SQ2, SQ2, 0.0), 40.0, 4.0),
        *_there_and_back((0.0, SQ2, -SQ2), 40.0, 4.0),
        *_there_and_back((SQ2, 0.0, SQ2), 40.0, 4.0),
    )
)
"""Rotations about body x, y, z and three diagonal axes (peak 20-24 deg/s), with pauses."""

STARE_PROFILE = RateProfile(
    pieces=(Pause(10.0),),
    overlays=(
        Oscillation((1.0, 0.0, 0.0), 0.015, 37.0),
        Oscillation((0.0, 1.0, 0.0), 0.012, 53.0, phase_deg=40.0),
        Oscillation((0.0, 0.0, 1.0), 0.015, 71.0, phase_deg=110.0),
        Vibration(0.002, (3.1, 7.7)),
    ),
)
"""Fixed-point observation: slow sub-0.02 deg sway plus micro-jitter (< 0.1 deg in 10 s)."""

VEHICLE_PROFILE = RateProfile(
    pieces=(
        Pause(10.0),
        Turn((0.0, 0.0, 1.0), 90.0, 12.0),
        Pause(20.0),
        Turn((0.0, 0.0, 1.0), -45.0, 8.0),
        Pause(15.0),
        Turn((0.0, 0.0, 1.0), -135.0, 14.0),
        Pause(20.0),
        Turn((0.0, 0.0, 1.0), 90.0, 10.0),
        Pause(11.0),
    ),
    overlays=(
        Oscillation((1.0, 0.0, 0.0), 2.0, 5.0),
        Oscillation((0.0, 1.0, 0.0), 1.5, 7.3, phase_deg=60.0),
        Vibration(0.5, (11.0, 17.5, 29.0)),
    ),
)
"""Heading changes of 45-135 deg, roll/pitch sway of 1.5-2 deg, 11-29 Hz vibration."""

DEGRADED_EFFECTS = (
    CameraEffect("fog", 10.0, 22.0, 0.8),
    CameraEffect("low_texture", 28.0, 38.0, 0.9),
    CameraEffect("lens_cap", 45.0, 53.0, 1.0),
    CameraEffect("occluder", 60.0, 75.0, 0.35),
    CameraEffect("motion_blur", 80.0, 95.0, 1.0),
    CameraEffect("exposure", 100.0, 110.0, 0.6),
)
"""One 120 s period of outages: fog, low texture, lens cap, moving occluder, blur, exposure."""

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("static", "carrier at rest (Earth rate only)", RateProfile((Pause(60.0),))),
        Scenario(
            "survey",
            "rotations about x, y, z and diagonal axes (up to 24 deg/s) with pauses (default)",
            SURVEY_PROFILE,
        ),
        Scenario(
            "stare",
            "fixed-point observation: small sway and jitter, < 0.1 deg in 10 s",
            STARE_PROFILE,
        ),
        Scenario(
            "vehicle",
            "ground vehicle: heading changes, roll/pitch oscillations, vibration",
            VEHICLE_PROFILE,
        ),
        Scenario(
            "degraded",
            "survey with camera outages: fog, low texture, lens cap, occluder, motion blur",
            SURVEY_PROFILE,
            effects=DEGRADED_EFFECTS,
            effects_period_s=120.0,
        ),
    )
}
DEFAULT_SCENARIO = "survey"


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; ConfigError listing the choices otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        choices = ", ".join(SCENARIOS)
        raise ConfigError(
            f"unknown scenario {name!r} (choose from {choices})", field="scenario"
        ) from None


def list_scenarios() -> list[tuple[str, str]]:
    """(name, one-line description) of every scenario, in registry order."""
    return [(s.name, s.description) for s in SCENARIOS.values()]
