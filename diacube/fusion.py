"""Fused body rate: corrected primaries and corrected secondary, minimum variance.

Along the secondary axis ``a_b`` the corrected primaries (white noise of variance ``var_p``
per axis) and the corrected secondary rate ``y = (1 + s_h) omega_h - b_h`` (variance
``var_h``) are combined with the Kalman gain ``K = var_p / (var_p + var_h)``:
``omega_f = omega_c + a_b K (y - a_b . omega_c)``; the perpendicular components stay those of
the primaries. This generalises the patent's recomposed triad (fig. 6) to any secondary axis
and noise ratio. Used by every estimator.
"""

import numpy as np


def fuse_secondary(
    omega_c_b_radps: np.ndarray,
    y_h_radps: np.ndarray,
    axis_b: np.ndarray,
    var_p: float,
    var_h: float,
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """Minimum-variance fused rate.

    Args:
        omega_c_b_radps: corrected primary rates, body axes, (N, 3).
        y_h_radps: corrected secondary rates about ``axis_b``, (N,).
        axis_b: unit secondary axis in b, (3,).
        var_p: per-axis variance of the corrected primaries, (rad/s)^2.
        var_h: variance of the corrected secondary, (rad/s)^2.
        valid: where the secondary covers the sample (N,) bool; elsewhere the primaries.

    Returns:
        Fused rates, (N, 3).
    """
    innov = y_h_radps - omega_c_b_radps @ axis_b
    if valid is not None:
        innov = np.where(valid, innov, 0.0)
    return omega_c_b_radps + (var_p / (var_p + var_h)) * innov[:, None] * axis_b[None, :]
