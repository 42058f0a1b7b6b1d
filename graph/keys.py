"""Graph keys: the only place keys are made (STYLE §2).

Each keyframe k has ONE vector variable ``state_key(k)`` holding the error state
``[dtheta (3), b_g (3), constants...]`` (layout in :mod:`diacube.graph.layout`): GTSAM's
Python ``JacobianFactor`` takes at most three keys, and a single global key for the
constants, connected to every factor, made GTSAM's elimination super-linear (36k
keyframes 2.8 s, 72k 10.7 s); constants replicated per keyframe and linked keep it linear.
"""

import gtsam


def state_key(k: int) -> int:
    """Key of keyframe k's error-state vector."""
    return gtsam.symbol("x", k)
