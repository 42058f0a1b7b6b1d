"""Relative rotation from bearing correspondences of a scene at infinity.

Model: ``b_test_i = R^T b_ref_i`` with ``R = R_cref_ctest``. Robust estimate in two steps
(docs/design.md §5: best of the methods tried, 0.037 deg median on 200 matches with 20 % outliers):

1. RANSAC over 2-point Kabsch/Wahba hypotheses: ``M = sum b_ref b_test^T = U S V^T``,
   ``R = U diag(1, 1, det(U V^T)) V^T`` (Kabsch 1976, Markley 1988), scored by the count of
   bearings within the pixel threshold.
2. Gauss-Newton on SO(3) over the inliers, with image-plane residuals in pixels
   ``e_i = f (pi(R^T b_ref_i) - pi(b_test_i))``, ``pi(v) = (v_x / v_z, v_y / v_z)``, and the
   right perturbation ``R <- R Exp(d)``: ``de_i/dd = f dpi/dv [v]_x`` with ``v = R^T b_ref_i``.

The residual 1-sigma is estimated as ``sigma^2 = sum |e|^2 / (2 N - 3)`` over the inliers.

3. Focal consistency. Through a focal that is wrong by ``f_e`` the image motion of a
   rotation is not a rotation: the constant flow term scales by ``1 / (1 + f_e)`` but the
   quadratic terms (``x^2``, ``x y``) by ``1 + f_e``, so a plain fit over the whole field
   returns ``theta_perp (1 - f_e + 2 w f_e)`` with ``w`` about 0.1 at 640x480, f = 500, not
   the contract's ``theta_perp / (1 + f_e)`` (0.006 deg at 6 deg for f_e = 0.5 %).
   :func:`refine_rotation_focal` therefore fits the rotation ``R`` together with the focal
   ratio ``kappa = f_nom / f_true = 1 + f_e`` (true normalised coordinates
   ``kappa x_nom``), with a prior ``kappa ~ N(1, sigma_fe^2)``, and reports
   ``theta_meas = diag(1 / kappa, 1 / kappa, 1) Log R`` with the covariance propagated
   through that map (``kappa`` marginalised). The focal estimate itself stays the graph's.
"""

from dataclasses import dataclass

import numpy as np

from diacube import so3

PRIOR_INLIER_FRACTION = 0.8
"""A predicted rotation explaining this fraction of the points replaces RANSAC."""
PRIOR_THRESHOLD_FACTOR = 3.0
"""The predicted rotation explains a point within this multiple of the inlier threshold
(a prediction from the last rate is off by a pixel or two under angular acceleration; the
inliers are re-selected at the threshold after the first Gauss-Newton step)."""


@dataclass(frozen=True, eq=False)
class RotationFit:
    """Result of :func:`fit_rotation`.

    Attributes:
        R_cref_ctest: (3, 3) rotation.
        inliers: (N,) bool mask over the input correspondences.
        sigma_px: residual 1-sigma estimated on the inliers.
    """

    R_cref_ctest: np.ndarray
    inliers: np.ndarray
    sigma_px: float


def kabsch(b_ref: np.ndarray, b_test: np.ndarray) -> np.ndarray:
    """Rotations ``R`` maximising ``sum b_ref . R b_test``, batched: (..., N, 3) -> (..., 3, 3)."""
    M = np.swapaxes(b_ref, -1, -2) @ b_test
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def ransac_rotation(
    b_ref: np.ndarray,
    b_test: np.ndarray,
    threshold_rad: float,
    iterations: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Best 2-point Kabsch hypothesis and its inlier mask (angular error < threshold)."""
    n = len(b_ref)
    i = rng.integers(n, size=iterations)
    j = (i + 1 + rng.integers(n - 1, size=iterations)) % n
    R = kabsch(np.stack([b_ref[i], b_ref[j]], 1), np.stack([b_test[i], b_test[j]], 1))
    # b_ref . R b_test for all (hypothesis, point) pairs as one matrix product;
    # |R^T b_ref - b_test|^2 = 2 - 2 b_ref . R b_test for unit vectors.
    outer = (b_ref[:, :, None] * b_test[:, None, :]).reshape(n, 9)
    dots = R.reshape(-1, 9) @ outer.T
    inl = 2.0 - 2.0 * dots < threshold_rad**2
    best = int(np.argmax(inl.sum(axis=1)))
    return R[best], inl[best]


def _interaction(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``dpi(v)/dv [v]_x`` (N, 2, 3) at image coordinates ``(u, w) = pi(v)``: the classic
    rotational interaction matrix ``[[u w, -(1 + u^2), w], [1 + w^2, -u w, -u]]``."""
    L = np.empty((len(u), 2, 3))
    L[:, 0, 0] = u * w
    L[:, 1, 1] = -L[:, 0, 0]
    L[:, 0, 1] = -1.0 - u * u
    L[:, 0, 2] = w
    L[:, 1, 0] = 1.0 + w * w
    L[:, 1, 2] = -u
    return L


def image_residuals(
    R: np.ndarray, b_ref: np.ndarray, b_test: np.ndarray, focal_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals ``e`` (N, 2) px and Jacobians ``de/dd`` (N, 2, 3) (module docstring)."""
    v = b_ref @ R
    pv = v[:, :2] / v[:, 2:3]
    e = focal_px * (pv - b_test[:, :2] / b_test[:, 2:3])
    return e, focal_px * _interaction(pv[:, 0], pv[:, 1])


def _gauss_newton_step(e: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step ``d = -(J^T J)^-1 J^T e`` and ``J^T J`` of stacked residuals (N, 2), (N, 2, k)."""
    J2 = J.reshape(-1, J.shape[-1])
    JtJ = J2.T @ J2
    return -np.linalg.solve(JtJ, J2.T @ e.ravel()), JtJ


def refine_rotation(
    R: np.ndarray, b_ref: np.ndarray, b_test: np.ndarray, focal_px: float, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on SO(3); returns the rotation and ``sum J^T J`` at the solution."""
    e, J = image_residuals(R, b_ref, b_test, focal_px)
    for _ in range(iterations):
        d, _ = _gauss_newton_step(e, J)
        R = R @ so3.exp_one(d)
        e, J = image_residuals(R, b_ref, b_test, focal_px)
        if np.linalg.norm(d) < 1e-10:
            break
    J2 = J.reshape(-1, 3)
    return R, J2.T @ J2


def _focal_residuals(
    R: np.ndarray, kappa: float, x_ref: np.ndarray, x_test: np.ndarray, focal_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (N, 2) px and Jacobians (N, 2, 4) over (d, kappa) of the focal model.

    ``e = f (pi(R^T [kappa x_ref, 1]) / kappa - x_test)`` with nominal normalised
    coordinates ``x`` (pi is scale-free, so the bearing needs no normalisation);
    ``de/dd = (f / kappa) dpi/dv [v]_x`` (:func:`_interaction`) and
    ``de/dkappa = f (dpi/dv R^T [x_ref, 0] / kappa - pi(v) / kappa^2)``.
    """
    a = x_ref @ R[:2]  # rows R^T [x_ref, 0]
    v = kappa * a + R[2]
    z = v[:, 2:3]
    pv = v[:, :2] / z
    e = focal_px * (pv / kappa - x_test)
    u, w = pv[:, 0], pv[:, 1]
    s = focal_px / kappa
    J = np.empty((len(v), 2, 4))
    uw = s * (u * w)
    J[:, 0, 0] = uw
    J[:, 1, 1] = -uw
    J[:, 0, 1] = -s * (1.0 + u * u)
    J[:, 0, 2] = s * w
    J[:, 1, 0] = s * (1.0 + w * w)
    J[:, 1, 2] = -s * u
    J[:, :, 3] = focal_px * ((a[:, :2] - pv * a[:, 2:3]) / z / kappa - pv / kappa**2)
    return e, J


@dataclass(frozen=True, eq=False)
class FocalFit:
    """Result of :func:`refine_rotation_focal`.

    Attributes:
        R_cref_ctest: the fitted rotation ``R``.
        theta_meas: the contract's measurement ``diag(1/kappa, 1/kappa, 1) Log R``, rad.
        cov_theta_meas_rad2: its (3, 3) covariance (kappa marginalised).
        kappa: focal ratio ``f_nom / f_true``.
        residuals_px: (N, 2) residuals of the focal model at the solution.
        sigma_px: residual 1-sigma, ``sum |e|^2 / (2 N - 4)``.
    """

    R_cref_ctest: np.ndarray
    theta_meas: np.ndarray
    cov_theta_meas_rad2: np.ndarray
    kappa: float
    residuals_px: np.ndarray
    sigma_px: float


def refine_rotation_focal(
    R: np.ndarray,
    b_ref: np.ndarray,
    b_test: np.ndarray,
    focal_px: float,
    sigma_px: float,
    focal_error_sigma: float,
    iterations: int = 2,
) -> FocalFit:
    """Joint Gauss-Newton over (R, kappa) with the kappa prior (module docstring, step 3).

    ``sigma_px`` (the plain fit's residual 1-sigma) weighs the prior during the iterations;
    the covariance uses the focal model's own residual 1-sigma at the solution.
    """
    x_ref = b_ref[:, :2] / b_ref[:, 2:3]
    x_test = b_test[:, :2] / b_test[:, 2:3]
    kappa = 1.0
    w_prior = sigma_px / focal_error_sigma  # prior residual in pixel units
    w2_prior = w_prior**2

    e, J = _focal_residuals(R, kappa, x_ref, x_test, focal_px)
    e_flat = e.ravel()
    cost_now = float(np.sum(e**2))
    for _ in range(iterations):
        J2 = J.reshape(-1, 4)
        H = J2.T @ J2
        g = J2.T @ e_flat
        H[3, 3] += w2_prior
        g[3] += w2_prior * (kappa - 1.0)
        step = -np.linalg.solve(H, g)
        for _halving in range(4):  # backtracking: never accept a cost increase
            R_new, k_new = R @ so3.exp_one(step[:3]), kappa + step[3]
            e_new, J_new = _focal_residuals(R_new, k_new, x_ref, x_test, focal_px)
            cost_new = float(np.sum(e_new**2)) + (w_prior * (k_new - 1.0)) ** 2
            if cost_new <= cost_now:
                R, kappa, e, J, e_flat, cost_now = (
                    R_new,
                    k_new,
                    e_new,
                    J_new,
                    e_new.ravel(),
                    cost_new,
                )
                break
            step = 0.5 * step
        if np.linalg.norm(step) < 1e-12:
            break
    sigma2 = float(np.sum(e**2)) / max(2 * len(e) - 4, 1)
    J2 = J.reshape(-1, 4)
    H = J2.T @ J2
    H[3, 3] += sigma2 / focal_error_sigma**2
    cov_x = sigma2 * np.linalg.inv(H)
    theta = so3.log_one(R)
    scale = np.array([1.0 / kappa, 1.0 / kappa, 1.0])
    G = np.empty((3, 4))
    G[:, :3] = scale[:, None] * so3.right_jacobian_inv_one(theta)
    G[:, 3] = -theta * np.array([1.0, 1.0, 0.0]) / kappa**2
    return FocalFit(R, scale * theta, G @ cov_x @ G.T, float(kappa), e, float(np.sqrt(sigma2)))


def focal_model_residuals(
    fit: FocalFit, b_ref: np.ndarray, b_test: np.ndarray, focal_px: float
) -> np.ndarray:
    """Residuals (N, 2) px of the focal model ``fit`` on any correspondences (e.g. all
    tracks, RANSAC outliers included)."""
    x_ref = b_ref[:, :2] / b_ref[:, 2:3]
    x_test = b_test[:, :2] / b_test[:, 2:3]
    return _focal_residuals(fit.R_cref_ctest, fit.kappa, x_ref, x_test, focal_px)[0]


def fit_rotation(
    b_ref: np.ndarray,
    b_test: np.ndarray,
    focal_px: float,
    threshold_px: float,
    iterations: int,
    rng: np.random.Generator,
    R_prior: np.ndarray | None = None,
) -> RotationFit | None:
    """RANSAC + Gauss-Newton rotation fit (module docstring); None with fewer than 3 points.

    With ``R_prior`` (a predicted rotation), RANSAC is skipped when the prior alone already
    has at least PRIOR_INLIER_FRACTION of the points within PRIOR_THRESHOLD_FACTOR times the
    threshold. One Gauss-Newton step on the inliers, which are then re-selected (the
    focal-consistent fit, :func:`refine_rotation_focal`, iterates from there).
    """
    n = len(b_ref)
    if n < 3:
        return None
    inl = None
    if R_prior is not None:
        R = R_prior
        e, J = image_residuals(R, b_ref, b_test, focal_px)
        inl = np.sum(e**2, axis=1) < (PRIOR_THRESHOLD_FACTOR * threshold_px) ** 2
        if inl.mean() < PRIOR_INLIER_FRACTION:
            inl = None
    if inl is None:
        R, inl = ransac_rotation(b_ref, b_test, threshold_px / focal_px, iterations, rng)
        e, J = image_residuals(R, b_ref, b_test, focal_px)
    if inl.sum() < 3:
        return None
    d, _ = _gauss_newton_step(e[inl], J[inl])
    R = R @ so3.exp_one(d)
    e = image_residuals(R, b_ref, b_test, focal_px)[0]
    new_inl = np.sum(e**2, axis=1) < threshold_px**2
    if new_inl.sum() >= 3:
        inl = new_inl
    m = int(inl.sum())
    sigma2 = float(np.sum(e[inl] ** 2)) / max(2 * m - 3, 1)
    return RotationFit(R_cref_ctest=R, inliers=inl, sigma_px=float(np.sqrt(sigma2)))
