"""Test and benchmark helpers shared by tests/ and benchmarks/. Never used on real logs.

:func:`truth_fed_rotations` stands in for the image frontend: it builds camera relative
rotations from a simulated log's TRUTH attitude, with the focal error applied and
realistic noise, so estimators can be tested independently of image processing.
"""

from collections.abc import Callable

import numpy as np

from diacube import so3
from diacube.errors import EstimationError
from diacube.frames import rotation_interpolator
from diacube.relative_rotations import RelativeRotations
from diacube.streams import Log
from diacube.units import DEG, PPM

TRUTH_FED_SIGMA_PERP_DEG = 0.01
"""Default 1-sigma about the two axes perpendicular to the optical axis (frontend class)."""
TRUTH_FED_SIGMA_AXIAL_DEG = 0.03
"""Default 1-sigma about the optical axis."""


def truth_attitude_at(log: Log, t_s: np.ndarray) -> np.ndarray:
    """Truth ``R_nb`` at arbitrary times (slerp between truth samples), shape (N, 3, 3)."""
    if log.truth is None:
        raise EstimationError("log has no truth streams", log.source, "/truth/attitude")
    return rotation_interpolator(log.truth.t_s, log.truth.R_nb)(t_s)


def truth_fed_rotations(
    log: Log,
    seed: int = 0,
    *,
    sigma_perp_deg: float = TRUTH_FED_SIGMA_PERP_DEG,
    sigma_axial_deg: float = TRUTH_FED_SIGMA_AXIAL_DEG,
    max_rotation_deg: float | None = None,
    max_reference_age_s: float = 30.0,
    t_frames_s: np.ndarray | None = None,
) -> RelativeRotations:
    """Camera relative rotations from the truth attitude (stand-in for the frontend).

    For each test frame j with reference frame i (docs/design.md §3, patent eq. 7-8):
    ``theta_true_c = Log(R_bc^T R_nb_i^T R_nb_j R_bc)``,
    ``theta_meas_c = diag(1 + f_e, 1 + f_e, 1)^-1 theta_true_c + noise`` with the truth
    focal error ``f_e`` and Gaussian noise of
    ``diag(sigma_perp, sigma_perp, sigma_axial)``. A frame stamped ``t`` is taken at the
    truth attitude of ``t - tau_c``, the truth camera latency (``diacube.truth``
    ``camera_time_offset_ms``); stamps whose exposure falls outside the truth are left
    out. The reference stays while the
    rotation from it is below ``max_rotation_deg`` (default: a quarter of the horizontal
    field of view) and younger than ``max_reference_age_s``; then the current frame
    becomes the reference, as the frontend does.

    Args:
        log: a simulated log with truth (and camera frames or a camera spec).
        seed: noise seed.
        sigma_perp_deg, sigma_axial_deg: noise 1-sigma, deg (0 gives noise-free values
            with a 1e-6 deg covariance floor).
        max_rotation_deg: reference-change threshold, deg.
        max_reference_age_s: reference-change age, s.
        t_frames_s: frame stamps; default the log's camera stamps, else the camera rate
            over the truth span (shifted by ``tau_c``).

    Returns:
        All measurements accepted, confidence 1.
    """
    spec = log.sensors
    if log.truth is None:
        raise EstimationError("log has no truth streams", log.source, "/truth/attitude")
    errors = log.truth.errors
    tau_c = 0.0 if errors is None else errors.camera_time_offset_ms * 1e-3
    t0, t1 = log.truth.t_s[0], log.truth.t_s[-1]
    if t_frames_s is None:
        if log.camera is not None:
            t_frames_s = log.camera.t_s
        else:
            t_frames_s = np.arange(t0, t1 + 1e-9, 1.0 / spec.camera.rate_hz) + tau_c
    t_frames_s = np.asarray(t_frames_s, dtype=float)
    t_frames_s = t_frames_s[(t_frames_s - tau_c >= t0) & (t_frames_s - tau_c <= t1)]
    if max_rotation_deg is None:
        fov_deg = 2.0 * np.degrees(
            np.arctan(0.5 * spec.camera.width_px / spec.camera.focal_nominal_px)
        )
        max_rotation_deg = fov_deg / 4.0
    f_e = 0.0 if errors is None else errors.focal_error_ppm * PPM
    R_nc = truth_attitude_at(log, t_frames_s - tau_c) @ spec.R_bc
    rng = np.random.default_rng(seed)
    sigma = np.array([sigma_perp_deg, sigma_perp_deg, sigma_axial_deg]) * DEG
    cov = np.diag(np.maximum(sigma, 1e-6 * DEG) ** 2)
    unscale = np.array([1.0 / (1.0 + f_e), 1.0 / (1.0 + f_e), 1.0])

    t_ref, t_test, theta = [], [], []
    i = 0
    for j in range(1, len(t_frames_s)):
        theta_true = so3.log(R_nc[i].T @ R_nc[j])
        t_ref.append(t_frames_s[i])
        t_test.append(t_frames_s[j])
        theta.append(unscale * theta_true + sigma * rng.standard_normal(3))
        too_far = np.linalg.norm(theta_true) > max_rotation_deg * DEG
        too_old = t_frames_s[j] - t_frames_s[i] >= max_reference_age_s
        if too_far or too_old:
            i = j
    m = len(t_test)
    return RelativeRotations(
        t_ref_s=np.array(t_ref),
        t_test_s=np.array(t_test),
        theta_meas_c=np.array(theta).reshape(m, 3),
        cov_c_rad2=np.repeat(cov[None], m, axis=0),
        confidence=np.ones(m),
        accepted=np.ones(m, dtype=bool),
        reason=("",) * m,
    )


def rotation_from_measurement(theta_meas_c: np.ndarray, f_e: float) -> np.ndarray:
    """``Exp(diag(1 + f_e, 1 + f_e, 1) theta_meas_c)``: the corrected camera rotation (3, 3)."""
    return so3.exp(np.array([1.0 + f_e, 1.0 + f_e, 1.0]) * theta_meas_c)


def numerical_jacobian(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, eps: float = 1e-6
) -> np.ndarray:
    """Central-difference Jacobian ``d f / d x`` at ``x``: ``(f(x + eps e_j) - f(x - eps e_j)) / 2 eps``.

    Args:
        f: maps a vector (n,) to an array of any shape S.
        x: the point, (n,).
        eps: step, in the unit of ``x``.

    Returns:
        (*S, n): the derivative with respect to ``x[j]`` in the last axis.
    """
    x = np.asarray(x, dtype=float)
    cols = [
        (np.asarray(f(x + eps * e)) - np.asarray(f(x - eps * e))) / (2.0 * eps)
        for e in np.eye(len(x))
    ]
    return np.stack(cols, axis=-1)
