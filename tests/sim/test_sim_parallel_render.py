"""Frames rendered by worker processes, or streamed while the log is written, are
byte-identical to the one-process, in-memory render."""

import tracemalloc

import numpy as np

from diacube.app.frontend_evaluation import survey_attitude
from diacube.logs.reader import read_log
from diacube.logs.writer import write_log
from diacube.sensors import SensorSpec
from diacube.sim import camera
from diacube.sim.camera_effects import CameraEffect
from diacube.sim.simulate import simulate_log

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


STREAM_PEAK_FRACTION_MAX = 0.35
"""Python heap peak while streaming frames over the total bytes of the frames (a tuple of
them would be >= 1)."""


def test_streamed_log_file_is_identical_to_in_memory_one(tmp_path, monkeypatch):
    """``stream_images`` renders while writing (worker processes, small batches) and gives
    the same file, byte for byte, as rendering every frame first; a negative camera offset
    drops the first frames in both."""
    monkeypatch.setattr(camera, "PARALLEL_MIN_FRAMES", 0)
    monkeypatch.setattr(camera, "RENDER_BATCH", 7)
    paths = []
    for stream in (False, True):
        log = simulate_log(
            "degraded", 6.0, 5, progress=False, camera_time_offset_ms=-150.0, stream_images=stream
        )
        assert isinstance(log.camera.data, camera.RenderedFrames) == stream
        paths.append(tmp_path / f"stream_{stream}.mcap")
        write_log(paths[-1], log)
    back = read_log(paths[1])
    assert len(back.camera.t_s) == len(log.camera.t_s) == 58  # 60 frames, 2 before 0 s
    assert paths[0].read_bytes() == paths[1].read_bytes()


def test_streamed_frames_hold_a_few_batches(monkeypatch):
    """Iterating a lazy render holds the batches in flight, not every frame (Python heap
    peak measured by tracemalloc while the frames are consumed one by one, from the first
    frame on: the workers, and the panorama sent to them, are started by then)."""
    monkeypatch.setattr(camera, "PARALLEL_MIN_FRAMES", 0)
    monkeypatch.setattr(camera, "RENDER_BATCH", 8)
    t = np.arange(0.0, 24.0, 0.1)
    frames = camera.render_camera(t, survey_attitude(), SensorSpec(), 0.003, [], 2, lazy=True)
    assert frames.data[3:5][1] == frames.data[4]
    streamed = iter(frames.data)
    total = len(next(streamed))
    tracemalloc.start()
    try:
        total += sum(len(b) for b in streamed)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < STREAM_PEAK_FRACTION_MAX * total, (peak, total)
