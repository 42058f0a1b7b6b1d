"""Corner detection on reference images and KLT tracking with a forward-backward check.

The test image is first registered onto the reference with the predicted rotation
(:mod:`diacube.frontend.warp`), so KLT only has to find a small residual shift and its
translation-only window model holds even under large rotations about the optical axis.
A track is kept when both directions converge and the backward track returns within
``fb_max_px`` of its start (Kalal et al. 2010, forward-backward error).
"""

import cv2
import numpy as np

from diacube.frontend.config import FrontendConfig

_LK_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.001)
_SINGULAR_G = 1e-9
"""``det G`` below this times ``trace(G)^2``: the window has no corner (:func:`window_moments`)."""


def detect_corners(img_half: np.ndarray, config: FrontendConfig) -> np.ndarray:
    """Shi-Tomasi corners (N, 2) float32 in FULL-resolution pixels, detected on the
    half-resolution image (``cv2.pyrDown``; four times cheaper, and KLT only needs textured
    spots), at least a KLT window away from the full-resolution border."""
    margin = (config.klt_window_px + 1) // 2
    mask = np.zeros(img_half.shape, np.uint8)
    mask[margin:-margin, margin:-margin] = 255
    pts = cv2.goodFeaturesToTrack(
        img_half,
        maxCorners=config.max_corners,
        qualityLevel=config.corner_quality,
        minDistance=config.min_corner_distance_px / 2,
        mask=mask,
        blockSize=5,
    )
    if pts is None:
        return np.zeros((0, 2), np.float32)
    # pyrDown pixel centres: p_full + 0.5 = 2 (p_half + 0.5).
    return (2.0 * pts.reshape(-1, 2) + 0.5).astype(np.float32)


def track(
    img_ref: np.ndarray,
    img_warped: np.ndarray,
    pts_ref: np.ndarray,
    config: FrontendConfig,
    pts_init: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Track reference corners into the registered test image.

    Args:
        img_ref: reference image (normalised uint8).
        img_warped: test image registered onto the reference (same size).
        pts_ref: corners in the reference, (N, 2) float32.
        config: KLT window, levels and forward-backward threshold.

    Returns:
        ``(pts, ok)``: positions in the registered image (N, 2) and the kept mask (N,).
    """
    if len(pts_ref) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    lk = {
        "winSize": (config.klt_window_px, config.klt_window_px),
        "maxLevel": config.klt_levels,
        "criteria": _LK_CRITERIA,
    }
    p0 = pts_ref.reshape(-1, 1, 2)
    init = p0.copy() if pts_init is None else pts_init.reshape(-1, 1, 2).astype(np.float32)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(
        img_ref, img_warped, p0, init, **lk, flags=cv2.OPTFLOW_USE_INITIAL_FLOW
    )
    # The backward track starts at the true answer's neighbourhood: the base level suffices.
    lk["maxLevel"] = 0
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(
        img_warped, img_ref, p1, p0.copy(), **lk, flags=cv2.OPTFLOW_USE_INITIAL_FLOW
    )
    fb = np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < config.fb_max_px)
    return p1.reshape(-1, 2), ok


def window_moments(img: np.ndarray, pts_px: np.ndarray, window_px: int) -> np.ndarray:
    """Gradient-weighted first moments ``m = G^-1 sum_u g(p + u) (g(p + u) . u)`` (N, 2) px of
    the KLT windows of ``img`` centred on ``pts_px`` (N, 2), with ``G = sum_u g g^T``, ``u``
    the window's pixel offsets and ``g`` the Scharr gradient (docs/frontend.md,
    "Registration grid").

    KLT's translation-only window matched against the same pattern scaled by ``s = 1 + e``
    about the window's centre finds ``s t = -e m`` to first order in ``e`` (minimise
    ``sum_u [T(p + u) - T(p + s (t + u))]^2`` with ``T(p + s t + s u) ~ T(p + u) +
    g . (s t + e u)``): the track is off by ``-e m``. A window whose ``G`` is singular (no
    corner) gets ``m = 0``.
    """
    if len(pts_px) == 0:
        return np.zeros((0, 2))
    f = img.astype(np.float32)
    gx = cv2.Scharr(f, cv2.CV_32F, 1, 0) / 32.0
    gy = cv2.Scharr(f, cv2.CV_32F, 0, 1) / 32.0
    size = (window_px, window_px)
    wx = np.stack([cv2.getRectSubPix(gx, size, (float(x), float(y))) for x, y in pts_px])
    wy = np.stack([cv2.getRectSubPix(gy, size, (float(x), float(y))) for x, y in pts_px])
    u = np.arange(window_px, dtype=np.float64) - (window_px - 1) / 2.0
    ux, uy = u[None, None, :], u[None, :, None]
    gx, gy = wx.astype(np.float64), wy.astype(np.float64)
    gu = gx * ux + gy * uy
    gxx = np.sum(gx * gx, axis=(1, 2))
    gyy = np.sum(gy * gy, axis=(1, 2))
    gxy = np.sum(gx * gy, axis=(1, 2))
    bx, by = np.sum(gx * gu, axis=(1, 2)), np.sum(gy * gu, axis=(1, 2))
    det = gxx * gyy - gxy * gxy
    ok = det > _SINGULAR_G * (gxx + gyy) ** 2
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    return np.stack([(gyy * bx - gxy * by) * inv, (gxx * by - gxy * bx) * inv], axis=1)
