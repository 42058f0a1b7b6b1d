"""Relative rotation from bearing correspondences of a scene at infinity.

Model: ``b_test_i = R^T b_ref_i`` with ``R = R_cref_ctest``. Robust estimate in two steps
(DESIGN §5: best of the methods tried, 0.037 deg median on 200 matches with 20 % outliers):

1. RANSAC over 2-point Kabsch/Wahba hypotheses: ``M = sum b_ref b_test^T = U S V^T``,
   ``R = U diag(1, 1, det(U V^T)) V^T`` (Kabsch 1976, Markley 1988), scored by the count of
   bearings within the pixel threshold.
2. Gauss-Newton on SO(3) over the inliers, with image-plane residuals in pixels
   ``e_i = f (pi(R^T b_ref_i) - pi(b_test_i))``, ``pi(v) = (v_x / v_z, v_y / v_z)``, and the
   right perturbation ``R <- R Exp(d)``: ``de_i/dd = f dpi/dv [v]_x`` with ``v = R^T b_ref_i``.

The covariance of ``d`` is ``sigma^2 (sum J_i^T J_i)^-1`` with ``sigma^2`` estimated from
the residuals (``sum |e|^2 / (2 N - 3)``); it is mapped to the rotation vector
``theta = Log R`` with the inverse right Jacobian: ``cov_theta = Jr^-1 cov_d Jr^-T``.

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

from diacube.frames import exp_one, log_one, right_jacobian_inv_one, skew_batch

PRIOR_INLIER_FRACTION = 0.8
"""A predicted rotation explaining this fraction of the points replaces RANSAC."""


@dataclass(frozen=True, eq=False)
class RotationFit:
    """Result of :func:`fit_rotation`.

    Attributes:
        R_cref_ctest: (3, 3) rotation.
        inliers: (N,) bool mask over the input correspondences.
        residuals_px: (N, 2) image-plane residuals of every correspondence.
        sigma_px: residual 1-sigma estimated on the inliers.
        cov_theta_rad2: (3, 3) covariance of ``Log R_cref_ctest``.
    """

    R_cref_ctest: np.ndarray
    inliers: np.ndarray
    residuals_px: np.ndarray
    sigma_px: float
    cov_theta_rad2: np.ndarray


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


def image_residuals(
    R: np.ndarray, b_ref: np.ndarray, b_test: np.ndarray, focal_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals ``e`` (N, 2) px and Jacobians ``de/dd`` (N, 2, 3) (module docstring)."""
    v = b_ref @ R
    pv = v[:, :2] / v[:, 2:3]
    pt = b_test[:, :2] / b_test[:, 2:3]
    e = focal_px * (pv - pt)
    dpi = np.zeros((len(v), 2, 3))
    dpi[:, 0, 0] = dpi[:, 1, 1] = 1.0 / v[:, 2]
    dpi[:, :, 2] = -pv / v[:, 2:3]
    J = focal_px * dpi @ skew_batch(v)
    return e, J


def refine_rotation(
    R: np.ndarray, b_ref: np.ndarray, b_test: np.ndarray, focal_px: float, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on SO(3); returns the rotation and ``sum J^T J`` at the solution."""
    for _ in range(iterations):
        e, J = image_residuals(R, b_ref, b_test, focal_px)
        J2 = J.reshape(-1, 3)
        JtJ = J2.T @ J2
        Jte = J2.T @ e.ravel()
        d = -np.linalg.solve(JtJ, Jte)
        R = R @ exp_one(d)
        if np.linalg.norm(d) < 1e-10:
            break
    e, J = image_residuals(R, b_ref, b_test, focal_px)
    J2 = J.reshape(-1, 3)
    return R, J2.T @ J2


def _focal_residuals(
    R: np.ndarray, kappa: float, x_ref: np.ndarray, x_test: np.ndarray, focal_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (N, 2) px and Jacobians (N, 2, 4) over (d, kappa) of the focal model.

    ``e = f (pi(R^T n([kappa x_ref, 1])) / kappa - x_test)`` with nominal normalised
    coordinates ``x``; the kappa column by central differences.
    """

    def res(k: float) -> tuple[np.ndarray, np.ndarray]:
        b = np.concatenate([k * x_ref, np.ones((len(x_ref), 1))], axis=1)
        v = b @ R
        pv = v[:, :2] / v[:, 2:3]
        return focal_px * (pv / k - x_test), v

    e, v = res(kappa)
    pv = v[:, :2] / v[:, 2:3]
    dpi = np.zeros((len(v), 2, 3))
    dpi[:, 0, 0] = dpi[:, 1, 1] = 1.0 / v[:, 2]
    dpi[:, :, 2] = -pv / v[:, 2:3]
    J = np.zeros((len(v), 2, 4))
    J[:, :, :3] = (focal_px / kappa) * dpi @ skew_batch(v)
    h = 1e-6
    J[:, :, 3] = (res(kappa + h)[0] - res(kappa - h)[0]) / (2 * h)
    return e, J


def refine_rotation_focal(
    R: np.ndarray,
    b_ref: np.ndarray,
    b_test: np.ndarray,
    focal_px: float,
    sigma_px: float,
    focal_error_sigma: float,
    iterations: int = 2,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Joint Gauss-Newton over (R, kappa) with the kappa prior (module docstring, step 3).

    Returns:
        ``(theta_meas, cov_theta_meas, kappa, residuals_px)``: the contract's measurement
        ``diag(1/kappa, 1/kappa, 1) Log R``, its (3, 3) covariance, ``kappa``, and the
        (N, 2) residuals of the focal model at the solution.
    """
    x_ref = b_ref[:, :2] / b_ref[:, 2:3]
    x_test = b_test[:, :2] / b_test[:, 2:3]
    kappa = 1.0
    w_prior = sigma_px / focal_error_sigma  # prior residual in pixel units

    def cost(e: np.ndarray, k: float) -> float:
        return float(np.sum(e**2)) + (w_prior * (k - 1.0)) ** 2

    e, J = _focal_residuals(R, kappa, x_ref, x_test, focal_px)
    for _ in range(iterations):
        J2 = J.reshape(-1, 4)
        H = J2.T @ J2
        g = J2.T @ e.ravel()
        H[3, 3] += w_prior**2
        g[3] += w_prior**2 * (kappa - 1.0)
        step = -np.linalg.solve(H, g)
        for _halving in range(4):  # backtracking: never accept a cost increase
            R_new, k_new = R @ exp_one(step[:3]), kappa + step[3]
            e_new, J_new = _focal_residuals(R_new, k_new, x_ref, x_test, focal_px)
            if cost(e_new, k_new) <= cost(e, kappa):
                R, kappa, e, J = R_new, k_new, e_new, J_new
                break
            step = 0.5 * step
        if np.linalg.norm(step) < 1e-12:
            break
    J2 = J.reshape(-1, 4)
    H = J2.T @ J2
    H[3, 3] += w_prior**2
    cov_x = sigma_px**2 * np.linalg.inv(H)
    theta = log_one(R)
    scale = np.array([1.0 / kappa, 1.0 / kappa, 1.0])
    G = np.zeros((3, 4))
    G[:, :3] = np.diag(scale) @ right_jacobian_inv_one(theta)
    G[:, 3] = -theta * np.array([1.0, 1.0, 0.0]) / kappa**2
    return scale * theta, G @ cov_x @ G.T, float(kappa), e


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
    has at least PRIOR_INLIER_FRACTION of the points within the threshold.
    """
    n = len(b_ref)
    if n < 3:
        return None
    inl = None
    if R_prior is not None:
        e, _ = image_residuals(R_prior, b_ref, b_test, focal_px)
        inl = np.sum(e**2, axis=1) < threshold_px**2
        R = R_prior
        if inl.mean() < PRIOR_INLIER_FRACTION:
            inl = None
    if inl is None:
        R, inl = ransac_rotation(b_ref, b_test, threshold_px / focal_px, iterations, rng)
    if inl.sum() < 3:
        return None
    R, _ = refine_rotation(R, b_ref[inl], b_test[inl], focal_px, iterations=2)
    e, _ = image_residuals(R, b_ref, b_test, focal_px)
    new_inl = np.sum(e**2, axis=1) < threshold_px**2
    if new_inl.sum() >= 3:
        inl = new_inl
    R, JtJ = refine_rotation(R, b_ref[inl], b_test[inl], focal_px, iterations=2)
    e, _ = image_residuals(R, b_ref, b_test, focal_px)
    m = int(inl.sum())
    sigma2 = float(np.sum(e[inl] ** 2)) / max(2 * m - 3, 1)
    cov_d = sigma2 * np.linalg.inv(JtJ)
    Jri = right_jacobian_inv_one(log_one(R))
    return RotationFit(
        R_cref_ctest=R,
        inliers=inl,
        residuals_px=e,
        sigma_px=float(np.sqrt(sigma2)),
        cov_theta_rad2=Jri @ cov_d @ Jri.T,
    )
