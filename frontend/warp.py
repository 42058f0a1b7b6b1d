"""Registration of a test image onto its reference with the infinite homography.

For a scene at infinity and ``R = R_cref_ctest``, the reference pixel ``p`` sees the
direction ``b_ref(p)``, which lies at ``b_test = R^T b_ref(p)`` in the test camera, so the
test image registered onto the reference is

``W(p) = I_test(h(p))``, ``h(p) = project(R^T bearing(p))``,

which without distortion is the homography ``h(p) ~ K R^T K^-1 p`` (the patent's
"images reajustadas", section C). With distortion the map is built from the reference
pixel rays.
"""

import cv2
import numpy as np

from diacube.frontend.bearings import CameraModel


class InfiniteWarp:
    """Warps test images of one camera into the reference view.

    Args:
        camera: nominal camera model (use :meth:`CameraModel.scaled` for a pyramid level).
    """

    def __init__(self, camera: CameraModel):
        self.camera = camera
        self.size = (camera.width_px, camera.height_px)
        self._K_inv = np.linalg.inv(camera.K)
        self._rays = camera.pixel_rays() if camera.distorted else None

    def homography(self, R_cref_ctest: np.ndarray) -> np.ndarray:
        """``K R^T K^-1``: reference pixel to test pixel (no distortion)."""
        return self.camera.K @ R_cref_ctest.T @ self._K_inv

    def warp(self, img_test: np.ndarray, R_cref_ctest: np.ndarray) -> np.ndarray:
        """``W = I_test o h``; pixels mapped outside the test image are 0."""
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
