"""A near scene seen from a translating camera: the pure-rotation model must be rejected."""

import cv2
import numpy as np

from diacube import so3
from diacube.frontend.config import FrontendConfig
from diacube.frontend.parallax import residual_coherence
from diacube.frontend.pipeline import run_frontend
from diacube.sim.camera import camera_matrix, render_plane_view
from diacube.sim.panorama import procedural_panorama
from diacube.streams import CameraFrames, CameraInfo
from diacube.units import DEG

TWO_VIEW_TOL_DEG = 0.2
"""Rotation error allowed when the two-view rotation is accepted."""
MIN_PARALLAX_PX = FrontendConfig().min_parallax_px
"""The reported parallax (non-rotational residual, px) exceeds the practical threshold."""
NOISE_COHERENCE_RANGE = (0.6, 1.6)
"""Coherence of independent track noise (about 1; 100 tracks, 20 draws)."""
COHERENCE_MIN = FrontendConfig().parallax_coherence_min
TRACK_NOISE_PX = 0.15
"""Track noise on the parallax field (the nominal KLT error)."""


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


def test_coherence_separates_noise_from_a_parallax_field() -> None:
    """Independent noise gives a coherence near 1 at any level; the smooth displacement of
    a slanted plane (inverse depth linear in the image) gives far more, even under noise."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        pts = rng.uniform([0, 0], [640, 480], size=(100, 2))
        noise = rng.normal(0.0, rng.uniform(0.05, 0.6), size=(100, 2))
        rho = residual_coherence(pts, noise)
        assert NOISE_COHERENCE_RANGE[0] <= rho <= NOISE_COHERENCE_RANGE[1], rho
        inv_depth = 0.5 + pts[:, 0] / 640  # 1/m, slanted plane
        # Rotation-model residual of the plane: about 1 px rms, as on the rendered plane.
        field = 3.0 * np.outer(inv_depth - inv_depth.mean(), [1.0, 0.3])
        tracks = TRACK_NOISE_PX * noise / noise.std()
        assert residual_coherence(pts, field + tracks) >= COHERENCE_MIN
