"""Priors from the log's sensor record (docs/design.md §3): data-sheet sigmas converted to SI.

Constant errors are zero-mean with the data-sheet 1-sigma: scale factors
(``scale_factor_sigma_ppm``), misalignments (``misalignment_sigma_urad``), drift
(``bias_sigma_dph``), secondary ``s_h``/``b_h`` and focal error ``f_e``; the attitude prior is
``Log(R_prior^T R_0) ~ N(0, sigma_att^2 I)`` (right perturbation) with
``initial_attitude_sigma_deg``.
"""

from dataclasses import dataclass

import numpy as np

from diacube import so3
from diacube.sensors import SensorSpec
from diacube.units import DEG, DPH, PPM


@dataclass(frozen=True)
class PriorSigmas:
    """1-sigma priors in SI."""

    attitude_rad: float
    scale_factor: float
    misalignment_rad: float
    drift_radps: float
    secondary_scale_factor: float
    secondary_drift_radps: float
    focal_error: float


def prior_sigmas(spec: SensorSpec, misalignment_default_urad: float = 1000.0) -> PriorSigmas:
    """Priors of ``spec``; a zero misalignment sigma (data sheet silent) uses the default."""
    mis_urad = spec.primary.misalignment_sigma_urad or misalignment_default_urad
    return PriorSigmas(
        attitude_rad=spec.initial_attitude_sigma_deg * DEG,
        scale_factor=spec.primary.scale_factor_sigma_ppm * PPM,
        misalignment_rad=mis_urad * 1e-6,
        drift_radps=spec.primary.bias_sigma_dph * DPH,
        secondary_scale_factor=spec.secondary.scale_factor_sigma_ppm * PPM,
        secondary_drift_radps=spec.secondary.bias_sigma_dph * DPH,
        focal_error=spec.camera.focal_error_sigma_ppm * PPM,
    )


def attitude_prior_residual(R_prior: np.ndarray, R_0: np.ndarray) -> np.ndarray:
    """``Log(R_prior^T R_0)`` (3,); its right-perturbation Jacobian is ``Jr^-1`` of it."""
    return so3.log(R_prior.T @ R_0)
