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
"""

from dataclasses import dataclass

import numpy as np

from diacube.frames import skew, so3_exp, so3_log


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
    M = np.einsum("...ni,...nj->...ij", b_ref, b_test)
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
    pred = np.einsum("nj,hjk->hnk", b_ref, R)  # rows R^T b_ref
    err2 = np.sum((pred - b_test[None]) ** 2, axis=-1)
    inl = err2 < threshold_rad**2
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
    J = focal_px * dpi @ _skew_batch(v)
    return e, J


def _skew_batch(v: np.ndarray) -> np.ndarray:
    out = np.zeros((*v.shape, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def right_jacobian_inv(theta: np.ndarray) -> np.ndarray:
    """``Jr^-1(theta)`` of SO(3): ``Exp(theta + Jr^-1 d) = Exp(theta) Exp(d)`` to first order."""
    phi = float(np.linalg.norm(theta))
    W = skew(theta)
    if phi < 1e-6:
        return np.eye(3) + 0.5 * W
    c = 1.0 / phi**2 - (1.0 + np.cos(phi)) / (2.0 * phi * np.sin(phi))
    return np.eye(3) + 0.5 * W + c * W @ W


def refine_rotation(
    R: np.ndarray, b_ref: np.ndarray, b_test: np.ndarray, focal_px: float, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on SO(3); returns the rotation and ``sum J^T J`` at the solution."""
    for _ in range(iterations):
        e, J = image_residuals(R, b_ref, b_test, focal_px)
        JtJ = np.einsum("nki,nkj->ij", J, J)
        Jte = np.einsum("nki,nk->i", J, e)
        d = -np.linalg.solve(JtJ, Jte)
        R = R @ so3_exp(d)
        if np.linalg.norm(d) < 1e-10:
            break
    e, J = image_residuals(R, b_ref, b_test, focal_px)
    return R, np.einsum("nki,nkj->ij", J, J)


def fit_rotation(
    b_ref: np.ndarray,
    b_test: np.ndarray,
    focal_px: float,
    threshold_px: float,
    iterations: int,
    rng: np.random.Generator,
) -> RotationFit | None:
    """RANSAC + Gauss-Newton rotation fit (module docstring); None with fewer than 3 points."""
    n = len(b_ref)
    if n < 3:
        return None
    R, inl = ransac_rotation(b_ref, b_test, threshold_px / focal_px, iterations, rng)
    if inl.sum() < 3:
        return None
    for _ in range(2):
        R, _ = refine_rotation(R, b_ref[inl], b_test[inl], focal_px)
        e, _ = image_residuals(R, b_ref, b_test, focal_px)
        new_inl = np.sum(e**2, axis=1) < threshold_px**2
        if new_inl.sum() < 3:
            break
        inl = new_inl
    R, JtJ = refine_rotation(R, b_ref[inl], b_test[inl], focal_px, iterations=2)
    e, _ = image_residuals(R, b_ref, b_test, focal_px)
    m = int(inl.sum())
    sigma2 = float(np.sum(e[inl] ** 2)) / max(2 * m - 3, 1)
    cov_d = sigma2 * np.linalg.inv(JtJ)
    Jri = right_jacobian_inv(so3_log(R))
    return RotationFit(
        R_cref_ctest=R,
        inliers=inl,
        residuals_px=e,
        sigma_px=float(np.sqrt(sigma2)),
        cov_theta_rad2=Jri @ cov_d @ Jri.T,
    )
