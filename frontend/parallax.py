"""Is the scene at infinity? Model selection between pure rotation and two-view geometry.

A nearby scene seen from a translating camera (parallax) is not related by a rotation.
Two statistical tests on residuals decide, not a flag:

The rotation model is the focal-consistent one of :mod:`.rotation` (step 3: rotation and
focal ratio, 4 parameters; without the focal ratio a 0.5 % focal error alone leaves
0.4 px residuals at 15 deg and fails the tests).

1. Chi-square screen of the rotation fit: with the nominal KLT error ``sigma`` (config
   ``tracking_sigma_px``), ``T = sum_i |e_i|^2 / sigma^2 ~ chi2(2 m - 4)`` over the ``m``
   RANSAC inliers. A low inlier ratio, or ``P(chi2 > T) < alpha`` with an RMS residual
   above ``min_parallax_px``, means the rotation model leaves more than the nominal noise:
   parallax, or tracks noisier than nominal (a motion-blurred frame: 0.4-0.6 px, many
   gross errors).
2. Coherence screen, which tells the two apart: parallax is a displacement field that
   varies smoothly over the image (with the depth), track noise is independent from track
   to track. Over ALL tracks (RANSAC outliers included) with rotation-model residuals
   ``e_i`` and ``nn(i)`` the nearest track in the reference image,
   ``rho = sqrt(median |e_i|^2 / (median |e_i - e_nn(i)|^2 / 2))`` (:func:`residual_coherence`)
   is about 1 for independent noise (both medians estimate the same ``chi2(2) sigma^2``
   median) and large for a smooth field. Only ``rho >= parallax_coherence_min`` sends the
   frame to 3 (measured: 0.66-1.41 on the motion-blurred frames of the ``degraded``
   scenario, 0.77-1.14 on sharp ones, 4.5-6.0 on the rendered plane of
   tests/frontend/test_frontend_parallax.py); below it the rotation model stays, with the
   covariance of its own residuals.
3. Nested F-test, on the inliers of a two-view fit (pycolmap LO-RANSAC relative pose,
   ``cam2_from_cam1 = (R_21, t_21)``, docs/design.md §5). With noise in the test image only, the
   rotation model leaves ``2 m - 4`` degrees of freedom (residual sum ``RSS_R``), the
   essential model with one free depth per point ``m - 5`` (``RSS_E``: squared distances to
   the epipolar lines ``l_i = [t]_x R_21 x_ref``). Under pure rotation
   ``F = ((RSS_R - RSS_E) / (m + 1)) / (RSS_E / (m - 5)) ~ F(m + 1, m - 5)``; the rotation
   model is rejected when ``P(F' > F) < alpha`` AND the excess residual is practically
   significant, ``sqrt((RSS_R - RSS_E) / m) > min_parallax_px`` (with hundreds of points
   the F-test alone flags sub-0.1 px systematic effects of rendering or tracking at
   large rotations). The parallax is reported as the RMS of the
   rotation-model residuals on those points (px).

When rejected, the rotation ``R_cref_ctest = R_21^T`` of the two-view model is used, with
the marginal covariance of its rotation from the Gauss-Newton information of the epipolar
residuals over (rotation, translation direction) (``sigma^2 = RSS_E / (m - 5)``).
"""

import functools
from dataclasses import dataclass

import numpy as np
from scipy import special
from scipy.spatial import cKDTree

from diacube import so3
from diacube.frontend.bearings import CameraModel
from diacube.frontend.rotation import refine_rotation, refine_rotation_focal

_MIN_POINTS = 12
"""Fewest two-view inliers for the F-test and the two-view rotation."""
_TWO_VIEW_TRIALS = 100
"""Minimum LO-RANSAC trials of the two-view fit (pycolmap's default 1000 costs 0.2 s)."""


@dataclass(frozen=True, eq=False)
class ParallaxTest:
    """Outcome of :func:`test_two_view`.

    Attributes:
        pure_rotation: False when the F-test rejects the rotation model.
        p_value: of the F-test.
        parallax_px: RMS of the rotation-model residuals on the two-view inliers.
        R_cref_ctest: two-view rotation (None when the two-view fit failed).
        cov_theta_rad2: its covariance (None when not available).
        inliers: (N,) two-view inlier mask.
    """

    pure_rotation: bool
    p_value: float
    parallax_px: float
    R_cref_ctest: np.ndarray | None
    cov_theta_rad2: np.ndarray | None
    inliers: np.ndarray


def chi2_screen(residuals_px: np.ndarray, sigma_px: float, alpha: float) -> bool:
    """True when the rotation residuals (m, 2) are consistent with noise of ``sigma_px``."""
    m = len(residuals_px)
    if m < 3:
        return False
    T = float(np.sum(residuals_px**2)) / sigma_px**2
    return T <= _chi2_upper(2 * m - 4, alpha)


@functools.lru_cache(maxsize=4096)
def _chi2_upper(dof: int, alpha: float) -> float:
    """Upper ``alpha`` quantile of chi2(dof): ``P(chi2 > T) >= alpha`` iff ``T <=`` it."""
    return float(special.chdtri(dof, alpha))


def residual_coherence(points_px: np.ndarray, residuals_px: np.ndarray) -> float:
    """``rho = sqrt(median |e_i|^2 / (median |e_i - e_nn(i)|^2 / 2))`` (module docstring,
    step 2) of residuals (N, 2) at image points (N, 2); 0 with fewer than 3 points."""
    if len(points_px) < 3:
        return 0.0
    _, nearest = cKDTree(points_px).query(points_px, k=2)
    local = np.median(np.sum((residuals_px - residuals_px[nearest[:, 1]]) ** 2, axis=1)) / 2
    total = np.median(np.sum(residuals_px**2, axis=1))
    return float(np.sqrt(total / max(local, 1e-24)))


def epipolar_distances(
    R_21: np.ndarray, t_21: np.ndarray, b_ref: np.ndarray, b_test: np.ndarray, focal_px: float
) -> np.ndarray:
    """Distances (px) of the test points to their epipolar lines ``l = [t]_x R_21 x_ref``."""
    E = so3.skew(t_21 / np.linalg.norm(t_21)) @ R_21
    x1 = b_ref / b_ref[:, 2:3]
    x2 = b_test / b_test[:, 2:3]
    lines = x1 @ E.T
    return focal_px * np.abs(np.sum(lines * x2, axis=1)) / np.linalg.norm(lines[:, :2], axis=1)


def test_two_view(
    b_ref: np.ndarray,
    b_test: np.ndarray,
    R_init: np.ndarray,
    camera: CameraModel,
    threshold_px: float,
    alpha: float,
    seed: int,
    focal_error_sigma: float,
    min_parallax_px: float,
) -> ParallaxTest | None:
    """Two-view fit and nested F-test (module docstring); None if the two-view fit fails."""
    import pycolmap  # only here: rarely needed, and slow to import in every worker

    f = camera.focal_px
    if len(b_ref) < _MIN_POINTS:
        return None
    cam = pycolmap.Camera(
        model="PINHOLE",
        width=camera.width_px,
        height=camera.height_px,
        params=[f, f, camera.K[0, 2], camera.K[1, 2]],
    )
    c = camera.K[:2, 2]
    p1 = f * b_ref[:, :2] / b_ref[:, 2:3] + c
    p2 = f * b_test[:, :2] / b_test[:, 2:3] + c
    options = pycolmap.RANSACOptions(max_error=threshold_px)
    options.min_num_trials = _TWO_VIEW_TRIALS
    options.random_seed = seed
    result = pycolmap.estimate_relative_pose(cam, p1, cam, p2, options)
    if result is None:
        return None
    inl = np.asarray(result["inlier_mask"], bool).ravel()
    m = int(inl.sum())
    if m < _MIN_POINTS:
        return None
    pose = result["cam2_from_cam1"]
    R_21 = np.asarray(pose.rotation.matrix())
    t_21 = np.asarray(pose.translation, float).ravel()
    b1, b2 = b_ref[inl], b_test[inl]
    rss_e = float(np.sum(epipolar_distances(R_21, t_21, b1, b2, f) ** 2))
    R_rot, _ = refine_rotation(R_init, b1, b2, f)
    sigma = np.sqrt(max(rss_e / (m - 5), 1e-12))
    focal = refine_rotation_focal(R_rot, b1, b2, f, sigma, focal_error_sigma)
    rss_r = float(np.sum(focal.residuals_px**2))
    F = ((rss_r - rss_e) / (m + 1)) / max(rss_e / (m - 5), 1e-300)
    p_value = float(special.fdtrc(m + 1, m - 5, F))
    cov = _two_view_covariance(R_21, t_21, b1, b2, f, rss_e / (m - 5))
    excess_px = float(np.sqrt(max(rss_r - rss_e, 0.0) / m))
    return ParallaxTest(
        pure_rotation=p_value >= alpha or excess_px <= min_parallax_px,
        p_value=p_value,
        parallax_px=float(np.sqrt(rss_r / m)),
        R_cref_ctest=R_21.T,
        cov_theta_rad2=cov,
        inliers=inl,
    )


def _two_view_covariance(
    R_21: np.ndarray, t_21: np.ndarray, b1: np.ndarray, b2: np.ndarray, f: float, sigma2: float
) -> np.ndarray:
    """Marginal covariance of ``Log(R_21^T)`` from a numerical Jacobian of the epipolar
    distances over (rotation perturbation of ``R_cref_ctest``, 2 translation directions)."""
    t = t_21 / np.linalg.norm(t_21)
    basis = np.linalg.svd(t[None])[2][1:]  # two directions orthogonal to t
    R = R_21.T

    def residual(x: np.ndarray) -> np.ndarray:
        R_x = R @ so3.exp(x[:3])
        t_x = t + basis.T @ x[3:]
        lines = (b1 / b1[:, 2:3]) @ (so3.skew(t_x / np.linalg.norm(t_x)) @ R_x.T).T
        x2 = b2 / b2[:, 2:3]
        return f * np.sum(lines * x2, axis=1) / np.linalg.norm(lines[:, :2], axis=1)

    h = 1e-6
    r0 = residual(np.zeros(5))
    J = np.stack([(residual(h * np.eye(5)[k]) - r0) / h for k in range(5)], axis=1)
    cov_d = sigma2 * np.linalg.pinv(J.T @ J)[:3, :3]
    Jri = so3.right_jacobian_inv_one(so3.log(R))
    return Jri @ cov_d @ Jri.T
