"""Graph keys: the only place keys are made (STYLE §2).

Each keyframe k has one vector variable ``state_key(k)``, ``[dtheta (3), b_g (3)]`` (GTSAM's
Python ``JacobianFactor`` takes at most three keys: x_k, x_k+1 and the constants). The
constant errors ``[s, m, s_h, b_h, f_e]`` are one vector variable per block of
``smoother.const_block_s`` seconds, ``const_key(j)``, linked tightly from block to block:
a single key for the whole log is connected to every factor, which made GTSAM's batch
elimination super-linear (36k keyframes 2.8 s, 72k 10.7 s) and every iSAM2 update O(N)
(38 ms per keyframe at 6,000 keyframes). Each camera reference image r has the attitude
variable ``reference_key(r)``, ``dtheta`` of its own attitude (3,), where the smoother models
the error shared by the measurements against it (:mod:`diacube.factors.shared_reference`).
"""

import gtsam
import numpy as np


def state_key(k: int) -> int:
    """Key of keyframe k's ``[dtheta, b_g]``."""
    return gtsam.symbol("x", k)


def const_key(j: int) -> int:
    """Key of the constants of block j."""
    return gtsam.symbol("c", j)


def reference_key(r: int) -> int:
    """Key of camera reference r's attitude ``dtheta``."""
    return gtsam.symbol("r", r)


def state_keys(ks: np.ndarray) -> np.ndarray:
    """:func:`state_key` of every keyframe in ``ks`` (n,) int64 (GTSAM's ``Symbol``: the
    character in the top byte, the index below it)."""
    return np.int64(state_key(0)) | np.asarray(ks, dtype=np.int64)


def const_keys_of(js: np.ndarray) -> np.ndarray:
    """:func:`const_key` of every block in ``js`` (n,) int64."""
    return np.int64(const_key(0)) | np.asarray(js, dtype=np.int64)


def reference_keys(rs: np.ndarray) -> np.ndarray:
    """:func:`reference_key` of every reference in ``rs`` (n,) int64."""
    return np.int64(reference_key(0)) | np.asarray(rs, dtype=np.int64)
