"""Layout of the per-keyframe error-state vector ``x_k`` (see :mod:`diacube.graph.keys`).

``x_k = [dtheta (3), b_g (3), s (3), m (6, optional), s_h, b_h (optional), f_e (optional)]``:
``dtheta`` is the right perturbation of the attitude about the nominal ``R_nb``
(``R = R_nominal Exp(dtheta)``); the others are the sensor errors themselves (SI).
Entries after ``b_g`` are the constants, linked between keyframes.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StateLayout:
    """Which optional blocks the state has; indices of every block.

    Attributes:
        misalignment: m (6) present.
        secondary: s_h and b_h present.
        focal: f_e present.
    """

    misalignment: bool
    secondary: bool
    focal: bool

    @property
    def dim(self) -> int:
        return 9 + 6 * self.misalignment + 2 * self.secondary + self.focal

    att = slice(0, 3)
    drift = slice(3, 6)
    s = slice(6, 9)

    @property
    def m(self) -> slice:
        return slice(9, 9 + 6 * self.misalignment)

    @property
    def s_h(self) -> int | None:
        return 9 + 6 * self.misalignment if self.secondary else None

    @property
    def b_h(self) -> int | None:
        return 10 + 6 * self.misalignment if self.secondary else None

    @property
    def f_e(self) -> int | None:
        return self.dim - 1 if self.focal else None

    @property
    def p_index(self) -> np.ndarray:
        """State indices of the active entries of p = [s, m]."""
        return np.arange(6, 9 + 6 * self.misalignment)

    @property
    def p_active(self) -> np.ndarray:
        """Which of the 9 entries of p are estimated."""
        return np.arange(3 + 6 * self.misalignment)

    def p_of(self, x: np.ndarray) -> np.ndarray:
        """Full p (9,) from state vector(s) (..., dim): inactive entries zero."""
        p = np.zeros((*x.shape[:-1], 9))
        p[..., self.p_active] = x[..., self.p_index]
        return p
