"""Rendered frames of a scene at infinity obey the infinite homography."""

import cv2
import numpy as np
import pytest

from diacube import so3
from diacube.sensors import SensorSpec
from diacube.sim.camera import camera_matrix, render_camera
from diacube.units import DEG

HOMOGRAPHY_TOL_PX = 0.5
"""Largest allowed transfer error of a tracked corner."""
HOMOGRAPHY_MEDIAN_TOL_PX = 0.15
"""Median transfer error (KLT's translation-only window under rotation dominates it)."""
FB_TOL_PX = 0.1
"""Forward-backward KLT consistency required of a corner to count as tracked."""
MIN_TRACKED = 200
FOCAL_ERROR = 0.005


def _decode(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)


def _track(img0: np.ndarray, img1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p0 = cv2.goodFeaturesToTrack(img0, 400, 0.01, 12, blockSize=7)
    lk = {"winSize": (21, 21), "maxLevel": 3}
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(img0, img1, p0, None, **lk)
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(img1, img0, p1, None, **lk)
    fb = np.linalg.norm(p0b - p0, axis=-1).ravel()
    good = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < FB_TOL_PX)
    return p0[good, 0], p1[good, 0]


@pytest.mark.parametrize(
    ("theta_deg", "distortion"),
    [
        ((1.5, -2.0, 3.0), None),
        ((-4.0, 1.0, -1.0), None),
        ((2.0, 2.0, 0.5), (-0.12, 0.03, 0.0005, -0.0003, 0.0)),
    ],
)
def test_frames_related_by_infinite_homography(theta_deg, distortion) -> None:
    spec = SensorSpec()
    R0_nb = so3.exp(np.array([0.3, -0.5, 1.1]))
    R_cref_ctest = so3.exp(np.array(theta_deg) * DEG)
    R_bc = spec.R_bc
    R1_nb = R0_nb @ R_bc @ R_cref_ctest @ R_bc.T

    def attitude_at(t_s: np.ndarray) -> np.ndarray:
        t_s = np.atleast_1d(t_s)
        return np.where((t_s < 0.5)[:, None, None], R0_nb, R1_nb)

    frames = render_camera(
        np.array([0.0, 1.0]), attitude_at, spec, FOCAL_ERROR, [], seed=3, distortion=distortion
    )
    img0, img1 = _decode(frames.data[0]), _decode(frames.data[1])
    p0, p1 = _track(img0, img1)
    assert len(p0) >= MIN_TRACKED, f"only {len(p0)} corners tracked"

    K_nom, D = frames.info.K, frames.info.D
    K_true = camera_matrix(
        K_nom[0, 0] / (1 + FOCAL_ERROR), frames.info.width_px, frames.info.height_px
    )
    # Undistort with the true intrinsics (the renderer's lens), then transfer:
    # x_test ~ R_cref_ctest^T x_ref (scene at infinity).
    x0 = cv2.undistortPoints(
        p0[:, None].astype(np.float64),
        K_true,
        D,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12),
    )
    rays0 = np.concatenate([x0[:, 0], np.ones((len(x0), 1))], axis=1)
    rays1 = rays0 @ R_cref_ctest  # rows: R^T ray
    pred, _ = cv2.projectPoints(rays1, np.zeros(3), np.zeros(3), K_true, D)
    err = np.linalg.norm(pred[:, 0] - p1, axis=1)
    assert len(frames.data) == 2 and frames.format == ("jpeg", "jpeg")
    np.testing.assert_allclose(frames.info.K[0, 0], spec.camera.focal_nominal_px, rtol=0, atol=0)
    assert np.median(err) < HOMOGRAPHY_MEDIAN_TOL_PX, f"median {np.median(err):.3f} px"
    assert err.max() < HOMOGRAPHY_TOL_PX, (
        f"max transfer error {err.max():.3f} px > {HOMOGRAPHY_TOL_PX} px "
        f"({np.sum(err > HOMOGRAPHY_TOL_PX)} of {len(err)})"
    )
