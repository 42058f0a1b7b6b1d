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
from diacube.factors.rows import B_G, CONSTANTS, THETA_A, Rows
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
    camera_time_offset_s: float = 0.02
    secondary_time_offset_s: float = 0.02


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
        camera_time_offset_s=spec.camera.time_offset_sigma_ms * 1e-3,
        secondary_time_offset_s=spec.secondary.time_offset_sigma_ms * 1e-3,
    )


def attitude_prior_residual(R_prior: np.ndarray, R_0: np.ndarray) -> np.ndarray:
    """``Log(R_prior^T R_0)`` (3,); its right-perturbation Jacobian is ``Jr^-1`` of it."""
    return so3.log(R_prior.T @ R_0)


def attitude_drift_prior_rows(
    R_prior: np.ndarray, R_0: np.ndarray, b_g0: np.ndarray, sigmas: PriorSigmas
) -> Rows:
    """The 6 rows of the prior on the first keyframe: ``[Log(R_prior^T R_0), b_g0]`` with
    ``diag(sigma_att^2 I, sigma_b^2 I)``; Jacobians ``Jr^-1`` and ``I`` (one constraint)."""
    r_att = attitude_prior_residual(R_prior, R_0)
    J_att = np.zeros((1, 6, 3))
    J_att[0, :3] = so3.right_jacobian_inv(r_att)
    J_b = np.zeros((1, 6, 3))
    J_b[0, 3:] = np.eye(3)
    var = np.array([sigmas.attitude_rad**2] * 3 + [sigmas.drift_radps**2] * 3)
    residual = np.concatenate([r_att, b_g0])[None]
    return Rows(residual, {THETA_A: J_att, B_G: J_b}, np.diag(var)[None])


def constants_prior_rows(c: np.ndarray, sigma_c: np.ndarray) -> Rows:
    """Zero-mean prior on a vector of constant errors ``c`` (n_c,) of 1-sigma ``sigma_c``."""
    n_c = len(c)
    return Rows(c[None], {CONSTANTS: np.eye(n_c)[None]}, np.diag(sigma_c**2)[None])
