"""Pixels to unit bearing vectors and back, through the NOMINAL intrinsics of CameraInfo.

``b = normalize([x, y, 1])``, ``(x, y) = undistort(K^-1 [u, v, 1], D)`` (plumb_bob, OpenCV).
Everything downstream (rotation fit, warps) works on bearings, so lens distortion is
handled once here. Rotations estimated through the nominal K are what the contract
``theta_meas_c`` asks for (diacube/relative_rotations.py).
"""

import functools
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from diacube.streams import CameraInfo

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 1e-9)
"""Iterate undistortion to convergence (OpenCV's default stops after 5 iterations)."""


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Nominal pinhole + plumb_bob model of one camera.

    Attributes:
        K: (3, 3) intrinsics, px.
        D: plumb_bob coefficients (k1, k2, p1, p2[, k3]) or empty.
        width_px, height_px: image size.
    """

    K: np.ndarray
    D: np.ndarray
    width_px: int
    height_px: int

    @classmethod
    def from_info(cls, info: CameraInfo) -> "CameraModel":
        return cls(
            np.asarray(info.K, float), np.asarray(info.D, float), info.width_px, info.height_px
        )

    @functools.cached_property
    def distorted(self) -> bool:
        return bool(np.any(self.D != 0))

    @property
    def focal_px(self) -> float:
        return float(0.5 * (self.K[0, 0] + self.K[1, 1]))

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view ``2 atan(W / (2 f_x))`` (undistorted approximation)."""
        return float(2.0 * np.arctan(0.5 * self.width_px / self.K[0, 0]))

    def scaled(self, scale: float) -> "CameraModel":
        """The same camera at image scale ``scale`` (a pyramid level: 0.5 for pyrDown).

        Pixel centres map as ``p' + 0.5 = scale (p + 0.5)``; D applies to normalised
        coordinates, so it is unchanged.
        """
        S = np.diag([scale, scale, 1.0])
        S[:2, 2] = 0.5 * scale - 0.5
        return CameraModel(
            S @ self.K, self.D, round(self.width_px * scale), round(self.height_px * scale)
        )

    def bearings(self, pts_px: np.ndarray) -> np.ndarray:
        """Unit bearings (N, 3) of distorted pixel positions (N, 2)."""
        pts = np.asarray(pts_px, dtype=np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 3))
        if self.distorted:
            xy = cv2.undistortPoints(pts, self.K, self.D, criteria=_UNDISTORT_CRITERIA)[:, 0]
        else:
            xy = (pts[:, 0] - self.K[:2, 2]) / np.array([self.K[0, 0], self.K[1, 1]])
        b = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return b / np.linalg.norm(b, axis=1, keepdims=True)

    def project(self, b_c: np.ndarray) -> np.ndarray:
        """Distorted pixel positions (..., 2) of directions (..., 3) with positive z."""
        b = np.asarray(b_c, dtype=np.float64)
        x = b[..., 0] / b[..., 2]
        y = b[..., 1] / b[..., 2]
        if self.distorted:
            x, y = _distort(x, y, self.D)
        u = self.K[0, 0] * x + self.K[0, 1] * y + self.K[0, 2]
        v = self.K[1, 1] * y + self.K[1, 2]
        return np.stack([u, v], axis=-1)

    def pixel_rays(self, to_pixel: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """Unit bearings of every pixel centre ``q``, (H, W, 3) float32; with ``to_pixel``,
        those of the pixels ``to_pixel(q)`` ((N, 2) -> (N, 2), e.g. a registration grid's
        map, :class:`diacube.frontend.warp.InfiniteWarp`)."""
        u, v = np.meshgrid(np.arange(self.width_px, dtype=float), np.arange(self.height_px))
        q = np.stack([u.ravel(), v.ravel()], axis=1)
        b = self.bearings(q if to_pixel is None else to_pixel(q))
        return b.reshape(self.height_px, self.width_px, 3).astype(np.float32)


def _distort(x: np.ndarray, y: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """plumb_bob distortion of normalised coordinates (OpenCV's model, up to k3)."""
    d = np.zeros(5)
    d[: min(5, len(D))] = D[:5]
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd
