"""A near scene seen from a translating camera: the pure-rotation model must be rejected."""

import cv2
import numpy as np

from diacube import so3
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import run_frontend
from diacube.sim.camera import camera_matrix, render_plane_view
from diacube.sim.panorama import procedural_panorama
from diacube.streams import CameraFrames, CameraInfo
from diacube.units import DEG

TWO_VIEW_TOL_DEG = 0.2
"""Rotation error allowed when the two-view rotation is accepted."""
MIN_PARALLAX_PX = FrontendConfig().min_parallax_px
"""The reported parallax (non-rotational residual, px) exceeds the practical threshold."""


def _plane_sequence(n: int, step_m: float) -> tuple[CameraFrames, list[np.ndarray]]:
    tex = procedural_panorama(0)[512:1536, 1024:3072]
    K = camera_matrix(500.0, 640, 480)
    rng = np.random.default_rng(0)
    frames, truth = [], []
    for k in range(n):
        R = so3.exp(np.array([0.2, -0.3, 0.5]) * DEG * k)
        c = np.array([1.0, 0.5, 0.0]) * step_m * k
        img = render_plane_view(tex, K, 640, 480, R, c, 2.0, 0.0015)
        img8 = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
        frames.append(cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
        truth.append(R)
    cam = CameraFrames(np.arange(n) * 0.1, tuple(frames), ("jpeg",) * n, CameraInfo(640, 480, K))
    return cam, truth


def test_parallax_detected_and_handled() -> None:
    cam, truth = _plane_sequence(6, step_m=0.15)
    rot = run_frontend(cam, FrontendConfig(), progress=False)
    assert len(rot) == 5
    for i in range(len(rot)):
        two_view = rot.components["two_view"][i] == 1.0
        assert two_view or rot.reason[i] == "parallax", (
            f"frame {i + 1}: pure rotation kept (reason {rot.reason[i]!r})"
        )
        assert rot.components["parallax_px"][i] >= MIN_PARALLAX_PX
        if rot.accepted[i]:
            j, r = i + 1, round(rot.t_ref_s[i] * 10)
            err = so3.log(truth[r].T @ truth[j]) - rot.theta_meas_c[i]
            assert np.abs(err).max() < TWO_VIEW_TOL_DEG * DEG
        else:
            assert rot.reason[i] == "parallax"


def test_scene_at_infinity_is_not_flagged(textured_sequence) -> None:
    comps = textured_sequence.rotations.components
    assert comps["two_view"].sum() == 0
