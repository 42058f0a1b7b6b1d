"""Layout of the graph variables: per-keyframe state ``x_k`` and the constants ``c``.

``x_k = [dtheta (3), b_g (3)]``: ``dtheta`` is the right perturbation of the attitude about
its nominal (``R = R_nominal Exp(dtheta)``), ``b_g`` the primary drift (rad/s).
``c = [s (3), m (6, optional), s_h, b_h (optional), f_e (optional), tau_c (optional),
tau_h (optional)]``: the constant errors (fractions, rad/s) and the camera and secondary time
offsets (s), one key per block of keyframes (:mod:`diacube.graph.keys`).
"""

from dataclasses import dataclass

import numpy as np

STATE_DIM = 6
"""Length of x_k."""
ATT = slice(0, 3)
"""dtheta in x_k."""
DRIFT = slice(3, 6)
"""b_g in x_k."""


@dataclass(frozen=True)
class ConstLayout:
    """Which optional constants are estimated, and where they sit in ``c``.

    Attributes:
        misalignment: m (6) present.
        secondary: s_h and b_h present.
        focal: f_e present.
        time_offset: tau_c, the camera latency behind the primaries, present.
        secondary_time_offset: tau_h, the secondary gyro's latency, present.
    """

    misalignment: bool
    secondary: bool
    focal: bool
    time_offset: bool = False
    secondary_time_offset: bool = False

    @property
    def _base(self) -> int:
        return 3 + 6 * self.misalignment + 2 * self.secondary

    @property
    def dim(self) -> int:
        return self._base + self.focal + self.time_offset + self.secondary_time_offset

    @property
    def s(self) -> slice:
        return slice(0, 3)

    @property
    def m(self) -> slice:
        return slice(3, 3 + 6 * self.misalignment)

    @property
    def s_h(self) -> int | None:
        return 3 + 6 * self.misalignment if self.secondary else None

    @property
    def b_h(self) -> int | None:
        return 4 + 6 * self.misalignment if self.secondary else None

    @property
    def f_e(self) -> int | None:
        return self._base if self.focal else None

    @property
    def tau_c(self) -> int | None:
        return self._base + self.focal if self.time_offset else None

    @property
    def tau_h(self) -> int | None:
        return self.dim - 1 if self.secondary_time_offset else None

    @property
    def p_active(self) -> np.ndarray:
        """Entries of p = [s, m] that are estimated (they are the first ones of c)."""
        return np.arange(3 + 6 * self.misalignment)

    def p_of(self, c: np.ndarray) -> np.ndarray:
        """Full p (..., 9) from constants (..., n_c) (inactive entries zero)."""
        c = np.asarray(c)
        p = np.zeros((*c.shape[:-1], 9))
        p[..., self.p_active] = c[..., self.p_active]
        return p
