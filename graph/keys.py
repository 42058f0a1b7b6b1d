"""Graph keys: the only place keys are made (STYLE §2).

Each keyframe k has one vector variable ``state_key(k)``, ``[dtheta (3), b_g (3)]`` (GTSAM's
Python ``JacobianFactor`` takes at most three keys: x_k, x_k+1 and the constants). The
constant errors are one vector variable ``CONST_KEY`` (layout in :mod:`diacube.graph.layout`).
"""

import gtsam

CONST_KEY = gtsam.symbol("c", 0)
"""Key of the constant sensor errors ``[s, m, s_h, b_h, f_e]``."""


def state_key(k: int) -> int:
    """Key of keyframe k's ``[dtheta, b_g]``."""
    return gtsam.symbol("x", k)
