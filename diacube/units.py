"""Unit constants: multiply a data-sheet value by the constant to get SI, divide to go back.

Internal code is SI (s, rad, rad/s); user-facing values carry their unit in the name
(``bias_dph``, ``arw_dprh``, ``scale_factor_ppm``). Convert only at the edges.
"""

import math

import numpy as np

DEG = math.pi / 180.0
"""1 deg in rad."""
DPH = DEG / 3600.0
"""1 deg/h in rad/s."""
DPRH = DEG / 60.0
"""1 deg/sqrt(h) in rad/sqrt(s) (angle random walk)."""
DPH_PER_RTH = DPH / 60.0
"""1 deg/h/sqrt(h) in rad/s/sqrt(s) (rate random walk)."""
PPM = 1e-6
"""1 ppm as a fraction."""
HOUR = 3600.0
"""1 h in s."""
NS_PER_S = 1_000_000_000
"""Integer nanoseconds in 1 s (log stamps are integer ns)."""


def seconds_from_ns(t_ns: np.ndarray | int, t0_ns: int = 0) -> np.ndarray:
    """Float seconds since ``t0_ns`` of integer-ns stamps: ``(t_ns - t0_ns) / 1e9``.

    The difference is exact in int64 and the division correctly rounded, so
    :func:`stamps_ns` inverts it exactly for stamps within 2^53 ns (104 days) of ``t0_ns``.
    """
    return (np.asarray(t_ns) - t0_ns) / NS_PER_S


def stamps_ns(t_s: np.ndarray | float, t0_ns: int = 0) -> np.ndarray:
    """Integer-ns stamps of float-second times: ``t0_ns + rint(t_s * 1e9)`` (half to even)."""
    return np.int64(t0_ns) + np.rint(np.asarray(t_s, dtype=float) * NS_PER_S).astype(np.int64)
