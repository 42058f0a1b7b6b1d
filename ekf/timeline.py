"""The filter's time grid: gyro samples split at loop and camera instants.

Rates are piecewise constant (diacube/streams.py: ``omega[k]`` holds over
``[t_s[k], t_s[k+1])``), so splitting a sample at an event time ``t`` into
``[t_s[k], t)`` and ``[t, t_s[k+1])`` with the same rate is exact. A secondary stream with its
own stamps is resampled onto the substeps as its exact mean over each substep
(``(C(t_{i+1}) - C(t_i)) / dt_i`` with ``C`` its running integral).
"""

from dataclasses import dataclass

import numpy as np

SNAP_TOL_S = 1e-7
"""An event this close to a gyro sample time is moved onto it (no degenerate substeps)."""


def running_integral(t_s: np.ndarray, values: np.ndarray, tau_s: np.ndarray) -> np.ndarray:
    """``C(tau) = int_{t_0}^{tau} v dt`` of piecewise-constant samples, for ``tau`` in [t_0, t_last].

    Args:
        t_s: sample times, s, (N,).
        values: sample values held over ``[t_s[k], t_s[k+1])``, (N,) or (N, d).
        tau_s: query times, clipped to ``[t_s[0], t_s[-1]]``, (M,).

    Returns:
        (M,) or (M, d).
    """
    values = np.asarray(values, dtype=float)
    dt = np.diff(t_s)
    steps = values[:-1] * (dt if values.ndim == 1 else dt[:, None])
    cum = np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(steps, axis=0)])
    tau = np.clip(tau_s, t_s[0], t_s[-1])
    k = np.clip(np.searchsorted(t_s, tau, side="right") - 1, 0, len(t_s) - 1)
    frac = tau - t_s[k]
    return cum[k] + values[k] * (frac if values.ndim == 1 else frac[:, None])


@dataclass(frozen=True, eq=False)
class Timeline:
    """Substeps of the filter.

    Attributes:
        tau_s: substep boundaries, s, (L + 1,); they include every gyro sample time from the
            first to the last and every event time.
        sample_of_substep: primary sample index whose rate holds over each substep, (L,).
        boundary_of_sample: index in ``tau_s`` of each primary sample time, (N,).
    """

    tau_s: np.ndarray
    sample_of_substep: np.ndarray
    boundary_of_sample: np.ndarray

    @property
    def dt_s(self) -> np.ndarray:
        return np.diff(self.tau_s)

    def boundary_index(self, t_s: np.ndarray) -> np.ndarray:
        """Index in ``tau_s`` of event times (snapped as in :func:`build_timeline`)."""
        t = snap_times(self.tau_s, np.asarray(t_s, dtype=float))
        return np.searchsorted(self.tau_s, t)


def snap_times(grid_s: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """``t_s`` with values within :data:`SNAP_TOL_S` of a ``grid_s`` value replaced by it."""
    k = np.clip(np.searchsorted(grid_s, t_s), 1, len(grid_s) - 1)
    left, right = grid_s[k - 1], grid_s[k]
    nearest = np.where(np.abs(t_s - left) <= np.abs(right - t_s), left, right)
    return np.where(np.abs(nearest - t_s) <= SNAP_TOL_S, nearest, t_s)


def build_timeline(t_gyro_s: np.ndarray, event_times_s: np.ndarray) -> Timeline:
    """Split the gyro intervals at the event times (inside ``[t_gyro[0], t_gyro[-1]]``).

    Args:
        t_gyro_s: primary sample times, strictly increasing, (N,).
        event_times_s: loop and camera instants, any order, (E,).
    """
    t_gyro_s = np.asarray(t_gyro_s, dtype=float)
    events = snap_times(t_gyro_s, np.asarray(event_times_s, dtype=float))
    events = events[(events >= t_gyro_s[0]) & (events <= t_gyro_s[-1])]
    tau = np.union1d(t_gyro_s, events)
    sample = np.searchsorted(t_gyro_s, tau[:-1], side="right") - 1
    return Timeline(
        tau_s=tau,
        sample_of_substep=sample,
        boundary_of_sample=np.searchsorted(tau, t_gyro_s),
    )
