"""Frames rendered by worker processes are byte-identical to the one-process render."""

import numpy as np

from diacube.app.frontend_evaluation import survey_attitude
from diacube.sensors import SensorSpec
from diacube.sim import camera
from diacube.sim.camera_effects import CameraEffect

EFFECTS = [
    CameraEffect("motion_blur", 0.5, 1.5, 0.7),
    CameraEffect("fog", 1.0, 2.0, 0.5),
    CameraEffect("motion_blur", 2.5, 3.5, 0.4),
    CameraEffect("occluder", 3.0, 4.0, 0.3),
]
"""Effects with random draws (blur directions) interleaved with the per-frame noise seeds."""


def test_parallel_render_is_identical(monkeypatch):
    monkeypatch.setattr(camera, "PARALLEL_MIN_FRAMES", 0)
    monkeypatch.setattr(camera, "RENDER_BATCH", 7)
    t = np.arange(0.0, 4.0, 0.1)
    args = (t, survey_attitude(), SensorSpec(), 0.003, EFFECTS, 11)
    one = camera.render_camera(*args, jobs=1)
    two = camera.render_camera(*args, jobs=2)
    assert len(one.data) == len(t) == len(set(one.data))
    assert two.data == one.data
