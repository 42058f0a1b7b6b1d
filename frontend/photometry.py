"""Grey-level matching of a test image to its reference over the region both images see.

KLT (:mod:`.tracking`) has no photometric model: it minimises ``sum_w (J(p + d) - I(p))^2``
over a window ``w``, so a grey-level offset ``o`` between the two images shifts every track
by ``d = G^-1 sum_w grad(I) o`` (``G = sum_w grad(I) grad(I)^T``, Lucas and Kanade 1981),
which is not zero wherever the window is darker on one side than on the other, and a gain
mismatch acts like a window-dependent offset. Normalising each image by its OWN mean and
standard deviation (what the frontend did first) makes such a mismatch out of nothing as
soon as the two views differ: after a rotation of 12 deg perpendicular to the optical axis
the tracks were off by 0.28 px rms (0.02 px without it), the rotation about the optical
axis by 0.007 deg rms per measurement, and the same error was shared by every measurement
against one reference (docs/frontend.md, "Photometric matching").

Here the affine map ``J' = a J + b`` is chosen so that the test image's grey levels have the
reference's mean and standard deviation ON THE COMMON REGION: a grid of reference pixels
(every :data:`GRID_STEP_PX`) is mapped into the test image with the predicted rotation and
sampled at the nearest pixel (nearest, not bilinear: interpolation would lower the test
samples' variance, so the gain); ``a = s_ref / s_test``, ``b = m_ref - a m_test``. The
samples of both images see the same scene points to half a pixel, so their moments agree
to well below a grey level unless the exposure changed (the lens gain of an ``exposure``
effect is then undone).
"""

import cv2
import numpy as np

from diacube.frontend.bearings import CameraModel

GRID_STEP_PX = 8
"""Spacing of the reference pixels whose grey levels are compared (px)."""
MIN_COMMON_FRACTION = 0.1
"""Below this fraction of the grid inside the test image, the test image is normalised by
its own moments (nothing better is known)."""
_TARGET_MEAN_DN = 128.0
_TARGET_STD_DN = 40.0


def normalize_image(img: np.ndarray) -> np.ndarray:
    """Affine grey-level normalisation of an image by its own moments to mean 128, std 40
    (uint8): how a reference image is stored."""
    mean, std = cv2.meanStdDev(img)
    return _affine(img, float(mean[0, 0]), float(std[0, 0]), _TARGET_MEAN_DN, _TARGET_STD_DN)


def _affine(img: np.ndarray, m_from: float, s_from: float, m_to: float, s_to: float):
    gain = s_to / max(s_from, 1.0)
    return cv2.convertScaleAbs(img, alpha=gain, beta=m_to - gain * m_from)


class PhotometricGrid:
    """The comparison grid of one camera: pixel positions and their bearings (computed once).

    Args:
        camera: nominal camera model.
    """

    def __init__(self, camera: CameraModel):
        self.camera = camera
        u = np.arange(GRID_STEP_PX // 2, camera.width_px, GRID_STEP_PX)
        v = np.arange(GRID_STEP_PX // 2, camera.height_px, GRID_STEP_PX)
        uu, vv = np.meshgrid(u, v)
        self.cols, self.rows = uu.ravel(), vv.ravel()
        self.bearings = camera.bearings(np.stack([self.cols, self.rows], axis=1).astype(float))

    def reference_values(self, ref_image: np.ndarray) -> np.ndarray:
        """Grey levels (N,) float32 of a (normalised) reference image on the grid."""
        return ref_image[self.rows, self.cols].astype(np.float32)

    def _test_pixels(self, R_cref_ctest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest test-image pixel (column, row) of every grid point mapped with
        ``R_cref_ctest``, and whether it lies inside the test image (and in front)."""
        cam = self.camera
        if cam.distorted:
            b = self.bearings @ R_cref_ctest  # rows: R^T b, the grid directions in the test camera
            front = b[:, 2] > 1e-6
            b[:, 2] = np.maximum(b[:, 2], 1e-6)  # behind the camera: excluded by ``front``
            q = cam.project(b)
            col, row = np.rint(q[:, 0]), np.rint(q[:, 1])
        else:
            # Without distortion, K R^T b in one product: (u z, v z, z).
            h = self.bearings @ (R_cref_ctest @ cam.K.T)
            z = h[:, 2]
            front = z > 1e-6
            z = np.maximum(z, 1e-6)  # behind the camera: excluded by ``front``
            col, row = np.rint(h[:, 0] / z), np.rint(h[:, 1] / z)
        half_w, half_h = 0.5 * (cam.width_px - 1), 0.5 * (cam.height_px - 1)
        inside = front & (np.abs(col - half_w) <= half_w) & (np.abs(row - half_h) <= half_h)
        return col, row, inside

    def match(self, ref_values: np.ndarray, img: np.ndarray, R_cref_ctest: np.ndarray):
        """The test image ``img`` (uint8) mapped affinely to the reference's grey levels on
        the region both see, with ``R_cref_ctest`` the (predicted) rotation (module
        docstring)."""
        col, row, inside = self._test_pixels(R_cref_ctest)
        if np.count_nonzero(inside) < MIN_COMMON_FRACTION * len(inside):
            return normalize_image(img)
        flat = (row[inside] * img.shape[1] + col[inside]).astype(np.intp)
        m_test, s_test = cv2.meanStdDev(np.take(img, flat))
        m_ref, s_ref = cv2.meanStdDev(ref_values[inside])
        return _affine(img, m_test.item(), s_test.item(), m_ref.item(), s_ref.item())
