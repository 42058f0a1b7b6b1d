"""Commanded body angular velocity relative to n: a repeating sequence of pieces plus overlays.

A :class:`RateProfile` gives ``omega_nb_b(t)`` (rad/s, body axes), the rate of the body
relative to the Earth-fixed frame n. The truth integrator (:mod:`diacube.sim.truth`)
turns it into ``R_nb(t)``; the Earth rate is added there, in what the gyros sense.

- Pieces (:class:`Pause`, :class:`Turn`) run one after the other and the sequence repeats
  with period ``sum(piece.duration_s)``, so a profile extends to any duration.
- Overlays (:class:`Oscillation`, :class:`Vibration`) are periodic functions of absolute
  time added to the pieces everywhere.
"""

from dataclasses import dataclass

import numpy as np

from diacube.units import DEG


def _unit(axis_b: tuple[float, float, float]) -> np.ndarray:
    axis = np.asarray(axis_b, dtype=float)
    norm = np.linalg.norm(axis)
    if axis.shape != (3,) or norm == 0.0:
        raise ValueError(f"axis_b must be a non-zero 3-vector, got {axis_b}")
    return axis / norm


@dataclass(frozen=True)
class Pause:
    """No motion relative to n for ``duration_s``."""

    duration_s: float

    def rate(self, tau_s: np.ndarray) -> np.ndarray:
        """Rate (rad/s) at times ``tau_s`` (N,) from the piece start: zeros (N, 3)."""
        return np.zeros((len(tau_s), 3))


@dataclass(frozen=True)
class Turn:
    """Rotation by ``angle_deg`` about the body axis ``axis_b`` in ``duration_s``.

    Raised-cosine rate, smooth at both ends: ``omega(tau) = (angle / T) (1 - cos(2 pi tau / T))
    a``, which integrates to ``angle`` over ``T``; the peak rate is ``2 angle / T``.
    """

    axis_b: tuple[float, float, float]
    angle_deg: float
    duration_s: float

    def rate(self, tau_s: np.ndarray) -> np.ndarray:
        """Rate (rad/s) at times ``tau_s`` (N,) from the piece start, shape (N, 3)."""
        T = self.duration_s
        mag = (self.angle_deg * DEG / T) * (1.0 - np.cos(2.0 * np.pi * tau_s / T))
        return mag[:, None] * _unit(self.axis_b)


@dataclass(frozen=True)
class Oscillation:
    """Sinusoidal angle ``amplitude_deg sin(2 pi t / period_s + phase)`` about ``axis_b``.

    Rate: ``omega(t) = amplitude (2 pi / P) cos(2 pi t / P + phase) a`` (overlay).
    """

    axis_b: tuple[float, float, float]
    amplitude_deg: float
    period_s: float
    phase_deg: float = 0.0

    def rate(self, t_s: np.ndarray) -> np.ndarray:
        w = 2.0 * np.pi / self.period_s
        mag = self.amplitude_deg * DEG * w * np.cos(w * t_s + self.phase_deg * DEG)
        return mag[:, None] * _unit(self.axis_b)


@dataclass(frozen=True)
class Vibration:
    """Vibration: on every body axis, a sum of sines of rate amplitude ``amplitude_dps``.

    ``omega_i(t) = A sum_j sin(2 pi f_j t + phi_ij)`` with fixed phases
    ``phi_ij = 2 pi (0.37 i + 0.61 j) mod 2 pi`` (deterministic, axes decorrelated).
    Keep ``f_j`` below half the gyro rate.
    """

    amplitude_dps: float
    frequencies_hz: tuple[float, ...]

    def rate(self, t_s: np.ndarray) -> np.ndarray:
        out = np.zeros((len(t_s), 3))
        for i in range(3):
            for j, f in enumerate(self.frequencies_hz):
                phase = 2.0 * np.pi * ((0.37 * i + 0.61 * j) % 1.0)
                out[:, i] += np.sin(2.0 * np.pi * f * t_s + phase)
        return out * (self.amplitude_dps * DEG)


@dataclass(frozen=True)
class RateProfile:
    """Commanded ``omega_nb_b(t)``: repeating pieces plus overlays (module docstring)."""

    pieces: tuple[Pause | Turn, ...] = (Pause(1.0),)
    overlays: tuple[Oscillation | Vibration, ...] = ()

    def __post_init__(self) -> None:
        if not self.pieces or any(p.duration_s <= 0.0 for p in self.pieces):
            raise ValueError("RateProfile needs at least one piece, each with duration_s > 0")

    @property
    def cycle_s(self) -> float:
        """Period of the piece sequence, s."""
        return float(sum(p.duration_s for p in self.pieces))

    def _piece_index(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        starts = np.concatenate([[0.0], np.cumsum([p.duration_s for p in self.pieces])])
        tc = np.mod(t_s, self.cycle_s)
        idx = np.clip(np.searchsorted(starts, tc, side="right") - 1, 0, len(self.pieces) - 1)
        return idx, tc - starts[idx]

    def rate(self, t_s: np.ndarray) -> np.ndarray:
        """``omega_nb_b`` (rad/s) at times ``t_s`` (N,) from the log start, shape (N, 3)."""
        t_s = np.asarray(t_s, dtype=float)
        out = np.zeros((len(t_s), 3))
        idx, tau = self._piece_index(t_s)
        for i, piece in enumerate(self.pieces):
            sel = idx == i
            if isinstance(piece, Turn) and sel.any():
                out[sel] = piece.rate(tau[sel])
        for overlay in self.overlays:
            out += overlay.rate(t_s)
        return out

    def at_rest(self, t0_s: np.ndarray, t1_s: np.ndarray) -> np.ndarray:
        """True where ``[t0, t1]`` lies inside one :class:`Pause` and there are no overlays.

        The rate is then exactly zero over the interval, so its rotation is the identity in
        closed form and needs no sub-steps.
        """
        t0_s = np.asarray(t0_s, dtype=float)
        if self.overlays:
            return np.zeros(len(t0_s), dtype=bool)
        i0, tau0 = self._piece_index(t0_s)
        pause = np.array([isinstance(p, Pause) for p in self.pieces])
        durations = np.array([p.duration_s for p in self.pieces])
        return pause[i0] & (tau0 + (np.asarray(t1_s) - t0_s) <= durations[i0])
