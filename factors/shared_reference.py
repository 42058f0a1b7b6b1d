"""The error a camera reference shares with every measurement against it (docs/design.md §3).

All the frontend's measurements against one reference image carry that image's own error
``s ~ N(0, S)`` (its corners, interpolation, compression: docs/frontend.md, "Shared reference
error") besides their own errors ``C_k``. The graph models it as the reference image's own
attitude ``G_r``, one variable per reference: the camera rows of reference ``r`` are taken
between ``G_r`` and the test keyframe (:func:`diacube.factors.epsilon.epsilon_rows` with
``R_i = G_r``, covariance ``C_k``), and ``G_r`` is tied to the attitude of its keyframe
``R_i`` by

``r = Log(R_bc^T R_i^T G_r R_bc)``, covariance ``S`` (camera frame),

the epsilon residual of a zero rotation measured with the shared error's covariance:
``G_r = R_i Exp(R_bc e)`` moves every test rotation of the reference by ``-e`` to first
order, a common error of covariance ``S``. With ``C_k`` and ``S`` each the covariance of
what they stand for, the camera's weight in the normal equations is the one its errors
have; the alternative, ``C_k + n S`` on each of the ``n`` measurements used as independent
(:func:`diacube.frontend.pipeline.for_estimators`), gives them the information of their
mean but a per-measurement scatter ``n`` times too large, and on a staring carrier that
moved the focal error by +13,900 ppm (docs/estimator_consistency.md §20).
"""

import numpy as np

from diacube.factors.epsilon import epsilon_residual
from diacube.factors.rows import THETA_A, THETA_B, Rows


def shared_reference_rows(
    R_i: np.ndarray, G_r: np.ndarray, shared_cov_c_rad2: np.ndarray, R_bc: np.ndarray
) -> Rows:
    """The 3 rows tying n reference attitudes to their keyframes (module docstring).

    Args:
        R_i: ``R_nb`` of the reference keyframes, (n, 3, 3).
        G_r: the reference images' attitudes (body frame), (n, 3, 3).
        shared_cov_c_rad2: the shared error's covariance ``S``, camera frame, rad^2, (n, 3, 3).
        R_bc: camera-to-body rotation, (3, 3).

    Returns:
        Rows on ``theta_a`` (the keyframe) and ``theta_b`` (the reference attitude).
    """
    zero = np.zeros((len(R_i), 3))
    r, J_i, J_r, _, cov = epsilon_residual(R_i, G_r, zero, shared_cov_c_rad2, 0.0, R_bc)
    return Rows(r, {THETA_A: J_i, THETA_B: J_r}, cov)
