"""Registration of a test image onto its reference with the infinite homography.

For a scene at infinity and ``R = R_cref_ctest``, the reference pixel ``p`` sees the
direction ``b_ref(p)``, which lies at ``b_test = R^T b_ref(p)`` in the test camera, so the
test image registered onto the reference is

``W(p) = I_test(h(p))``, ``h(p) = project(R^T bearing(p))``,

which without distortion is the homography ``h(p) ~ K R^T K^-1 p`` (the patent's
"images reajustadas", section C). With distortion the map is built from the reference
pixel rays.

Registration grid. Sampled on the reference's own pixel grid, every feature of the
registered image lies at the reference's sub-pixel phase shifted by the prediction's error
alone, the same for all features; KLT's bilinear interpolation then pulls every track
towards the prediction together (2.5-3 % of the prediction's error, a rotation error the
fit cannot see; docs/frontend.md, "Registration grid"). With ``zoom = epsilon`` the
registered image is sampled on a grid scaled by ``1 + epsilon`` about the principal point,

``W(q) = I_test(h(z(q)))``, ``z(q) = c + (1 + epsilon) (q - c)``,

so a reference point ``p`` lies at ``z^-1(p)`` in it and the sub-pixel phases of the
features spread uniformly over the image: the pulls point every way and cancel in the
rotation fit. KLT's window then matches the reference's pattern scaled by ``1 + epsilon``,
which moves each track by ``-epsilon m`` (``m`` the window's gradient-weighted first moment,
:func:`diacube.frontend.tracking.window_moments`); the tracks are corrected by it. The
default is ``epsilon = 0.01`` on every frame (``FrontendConfig.register_zoom``,
``register_angle_deg``; docs/frontend.md, "Registration grid").
"""

import cv2
import numpy as np

from diacube.frontend.bearings import CameraModel


class InfiniteWarp:
    """Warps test images of one camera into the reference view.

    Args:
        camera: nominal camera model (use :meth:`CameraModel.scaled` for a pyramid level).
        zoom: ``epsilon`` of the registration grid ``z`` (module docstring); 0: the
            reference's own grid.
    """

    def __init__(self, camera: CameraModel, zoom: float = 0.0):
        self.camera = camera
        self.size = (camera.width_px, camera.height_px)
        self._K_inv = np.linalg.inv(camera.K)
        self._scale = 1.0 + zoom
        self._centre = camera.K[:2, 2]
        Z = np.eye(3)
        Z[:2, :2] *= self._scale
        Z[:2, 2] = (1.0 - self._scale) * self._centre
        self._Z = Z
        self._rays = camera.pixel_rays(self.to_reference) if camera.distorted else None

    def to_reference(self, q_px: np.ndarray) -> np.ndarray:
        """``z(q)``: registered-image pixels (N, 2) to reference pixels (``q`` itself
        without zoom)."""
        if self._scale == 1.0:
            return q_px
        return self._centre + self._scale * (np.asarray(q_px, float) - self._centre)

    def to_registered(self, p_px: np.ndarray) -> np.ndarray:
        """``z^-1(p)``: reference pixels (N, 2) to registered-image pixels, float32."""
        if self._scale == 1.0:
            return np.asarray(p_px, np.float32).copy()
        q = self._centre + (np.asarray(p_px, float) - self._centre) / self._scale
        return q.astype(np.float32)

    def homography(self, R_cref_ctest: np.ndarray) -> np.ndarray:
        """``K R^T K^-1 Z``: registered-image pixel to test pixel (no distortion; ``Z`` the
        registration grid's scaling, the identity without zoom)."""
        return self.camera.K @ R_cref_ctest.T @ self._K_inv @ self._Z

    def warp(self, img_test: np.ndarray, R_cref_ctest: np.ndarray) -> np.ndarray:
        """``W = I_test o h o z``; pixels mapped outside the test image are 0."""
        if self._rays is None:
            H = self.homography(R_cref_ctest)
            return cv2.warpPerspective(
                img_test,
                H,
                self.size,
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
        b = cv2.transform(self._rays, np.asarray(R_cref_ctest, np.float64).T)
        uv = self.camera.project(b).astype(np.float32)
        return cv2.remap(
            img_test,
            uv[..., 0],
            uv[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )

    def inside(
        self, b_ref: np.ndarray, R_cref_ctest: np.ndarray, margin_px: float = 0.0
    ) -> np.ndarray:
        """Whether reference bearings (..., 3) map inside the test image by ``margin_px``."""
        shape = b_ref.shape[:-1]
        b = b_ref.reshape(-1, 3) @ R_cref_ctest  # rows: R^T b
        front = b[:, 2] > 1e-6
        q = self.camera.project(np.where(front[:, None], b, np.array([0.0, 0.0, 1.0])))
        return (front & within_image(q, self.camera, margin_px)).reshape(shape)


def within_image(pts_px: np.ndarray, camera: CameraModel, margin_px: float) -> np.ndarray:
    """Whether pixel positions (N, 2) lie at least ``margin_px`` inside the image."""
    W, H = camera.width_px, camera.height_px
    return (
        (pts_px[:, 0] >= margin_px)
        & (pts_px[:, 0] <= W - 1 - margin_px)
        & (pts_px[:, 1] >= margin_px)
        & (pts_px[:, 1] <= H - 1 - margin_px)
    )
