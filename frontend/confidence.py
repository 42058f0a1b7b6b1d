"""The patent's confidence index of an optical-flow measurement (section C).

The patent analyses "the amount of exploitable pixels in the image, and the value of the
image formed by subtracting the two images registered onto each other". Here three
components in [0, 1], combined by product (any failing component vetoes):

- ``texture``: fraction of exploitable pixels, i.e. with gradient magnitude above
  ``texture_gradient_dn`` grey levels per pixel (Sobel), in the poorer of the reference and
  test images, divided by ``texture_full_fraction`` and clipped;
- ``residual``: the difference image after registering the test image onto the reference
  with the estimated rotation (infinite homography K R^T K^-1, :mod:`.warp`), measured as
  the normalised cross-correlation ``rho`` of the high-passed images. For zero-mean
  unit-variance images the mean squared difference is ``2 (1 - rho)``, so this is the
  patent's subtraction residual made independent of exposure and contrast. It is the
  median over a grid of blocks (robust to occluders up to half the image) that lie wholly
  inside the registered overlap (their corners map into the test image), mapped
  linearly from ``ncc_zero`` (score 0) to ``ncc_full`` (score 1). A correlation score alone
  is not a confidence index (docs/design.md §5: ECC converged on an unrelated image), hence the
  product with the geometric terms;
- ``inliers``: ``min(1, ratio / INLIER_RATIO_FULL) min(1, n / inliers_full)`` with the
  RANSAC inlier ratio over the tracked points and the inlier count ``n``.

The covariance grows as confidence falls: ``cov = (scale cov_ls + floor^2 I) / confidence``.
"""

import cv2
import numpy as np

from diacube.frontend.config import FrontendConfig

INLIER_RATIO_FULL = 0.6
"""Inlier ratio giving full credit (a 30 % occluder leaves about 0.7)."""
_BLOCKS = (6, 8)
"""Grid of blocks (rows, columns) over which the correlation's median is taken."""


def exploitable_fraction(img_half: np.ndarray, gradient_dn: float) -> float:
    """Fraction of pixels of a half-resolution image (``cv2.pyrDown``) whose Sobel gradient
    magnitude exceeds ``gradient_dn`` grey levels per FULL-resolution pixel."""
    gx, gy = cv2.spatialGradient(img_half)
    g = cv2.magnitude(gx.astype(np.float32), gy.astype(np.float32))
    # The 3x3 Sobel of a ramp of slope 1 DN/px is 8; one half-resolution px spans 2 px.
    return cv2.countNonZero(cv2.compare(g, 16.0 * gradient_dn, cv2.CMP_GT)) / g.size


def texture_score(fraction: float, config: FrontendConfig) -> float:
    return min(max(float(fraction) / config.texture_full_fraction, 0.0), 1.0)


def highpass(img_half: np.ndarray) -> np.ndarray:
    """float32 high-pass of a half-resolution image: the image minus its low-pass
    ``pyrUp(pyrDown(img))`` (one Laplacian-pyramid level, Burt and Adelson 1983)."""
    f = img_half.astype(np.float32)
    h, w = f.shape
    return f - cv2.pyrUp(cv2.pyrDown(f), dstsize=(w, h))


def block_corners_px(shape: tuple[int, int]) -> np.ndarray:
    """Corners ``(rows + 1, cols + 1, 2)`` (x, y px) of the correlation blocks of an image of
    ``shape`` (pixel edges; the last partial row and column of blocks are dropped)."""
    br, bc = _BLOCKS
    h, w = shape[0] // br, shape[1] // bc
    x, y = np.meshgrid(np.arange(bc + 1) * w - 0.5, np.arange(br + 1) * h - 0.5)
    return np.stack([x, y], axis=-1)


def block_means(x: np.ndarray) -> np.ndarray:
    """Means (rows, cols) float64 of ``x`` over the correlation blocks (the last partial
    row and column of blocks dropped, as in :func:`block_corners_px`)."""
    br, bc = _BLOCKS
    h, w = x.shape
    # INTER_AREA over an integer factor is the exact block average.
    x = x[: h - h % br, : w - w % bc]
    return cv2.resize(x, (bc, br), interpolation=cv2.INTER_AREA).astype(np.float64)


def registered_correlation(
    hp_ref: np.ndarray, hp_warp: np.ndarray, corners_inside: np.ndarray, ref_energy: np.ndarray
) -> float:
    """Median normalised cross-correlation of two high-passed images over the blocks whose
    four corners (:func:`block_corners_px`) are inside the registered overlap.

    ``ref_energy`` is ``block_means(hp_ref**2)`` (fixed per reference). Returns 0 when no
    block is inside.
    """
    c = corners_inside
    ok = c[:-1, :-1] & c[:-1, 1:] & c[1:, :-1] & c[1:, 1:]
    if not ok.any():
        return 0.0
    num = block_means(cv2.multiply(hp_ref, hp_warp))
    den = np.sqrt(np.maximum(ref_energy * block_means(cv2.multiply(hp_warp, hp_warp)), 0.0))
    ncc = np.where(den > 0, num / np.maximum(den, 1e-12), 0.0)
    v = np.sort(ncc[ok])
    m = len(v)
    return float(0.5 * (v[(m - 1) // 2] + v[m // 2]))  # the median, without np.median's cost


def residual_score(ncc: float, config: FrontendConfig) -> float:
    return min(max((float(ncc) - config.ncc_zero) / (config.ncc_full - config.ncc_zero), 0.0), 1.0)


def inlier_score(n_inliers: int, n_tracked: int, config: FrontendConfig) -> float:
    if n_tracked == 0:
        return 0.0
    ratio = n_inliers / n_tracked
    return float(min(1.0, ratio / INLIER_RATIO_FULL) * min(1.0, n_inliers / config.inliers_full))


def combine(texture: float, residual: float, inliers: float) -> float:
    """The confidence index: product of the components, in [0, 1]."""
    return float(texture * residual * inliers)


def inflate_covariance(
    cov_ls_rad2: np.ndarray, confidence: float, config: FrontendConfig
) -> np.ndarray:
    """``(covariance_scale cov_ls + sigma_floor^2 I) / confidence`` (rad^2)."""
    floor = np.radians(config.sigma_floor_deg) ** 2 * np.eye(3)
    return (config.covariance_scale * cov_ls_rad2 + floor) / max(confidence, 1e-3)
