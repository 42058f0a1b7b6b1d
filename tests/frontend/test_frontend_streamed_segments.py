"""The frontend's segments started while the log is read (real MCAP file, real rendered
JPEG frames, spawned workers) give the rows of the one-process run; errors on either side
are raised and leave no worker behind."""

import dataclasses
import multiprocessing

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from diacube.app.pipeline import prepare_log
from diacube.frontend.cache import cache_path, load_or_run
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import for_estimators
from diacube.frontend.segments import SegmentPool, plan_segments, run_segmented
from diacube.logs.encoded_frames import EncodedFrames
from diacube.logs.reader import open_log
from diacube.logs.writer import write_log
from diacube.sensors import SensorSpec
from diacube.streams import Log, PrimaryGyro

SEGMENT_FRAMES = 40
GYRO_RATE_HZ = 200.0


def _assert_same(a, b) -> None:
    for name in ("t_ref_s", "t_test_s", "theta_meas_c", "cov_c_rad2", "confidence", "accepted"):
        assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.reason == b.reason
    for key in a.components:
        assert_array_equal(a.components[key], b.components[key], err_msg=key)


@pytest.fixture(scope="module")
def image_log(textured_sequence, tmp_path_factory):
    """The rendered sequence written as a diacube MCAP log, with primary gyro samples."""
    camera = textured_sequence.camera
    t = np.arange(0.0, camera.t_s[-1] + 1.0, 1.0 / GYRO_RATE_HZ)
    omega = np.random.default_rng(0).normal(0.0, 1e-3, (len(t), 3))
    path = tmp_path_factory.mktemp("streamed") / "seq.mcap"
    write_log(path, Log(sensors=SensorSpec(), primary=PrimaryGyro(t, omega), camera=camera))
    return path


class _Recorder(SegmentPool):
    """A SegmentPool that notes how many segments it had started at each offer."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.offers: list[tuple[int, int]] = []

    def offer(self, n_known, frames):
        super().offer(n_known, frames)
        self.offers.append((n_known, len(self._sent)))


def _config_file(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(f"[frontend]\nsegment_frames = {SEGMENT_FRAMES}\n")
    return path


def test_segments_streamed_during_the_read_match_the_one_process_run(image_log):
    config = FrontendConfig(segment_frames=SEGMENT_FRAMES)
    with _Recorder(config, jobs=2) as pool:
        log = open_log(image_log, on_camera=pool.offer)
        n = len(log.camera.t_s)
        assert len(plan_segments(n, SEGMENT_FRAMES, 10)) >= 3
        # Segments went to the workers before the last frames were indexed.
        assert any(known < n and sent > 0 for known, sent in pool.offers)
        streamed = pool.finish(log.camera, progress=False)
    assert multiprocessing.active_children() == []
    in_process = run_segmented(open_log(image_log).camera, config, jobs=1, progress=False)
    _assert_same(streamed, in_process)


def test_prepare_log_streams_the_frontend_with_the_same_result(image_log, tmp_path):
    link = tmp_path / "seq.mcap"
    link.symlink_to(image_log)  # the frontend cache goes beside the link
    prepared = prepare_log(link, config_path=_config_file(tmp_path), progress=False)
    assert multiprocessing.active_children() == []
    config = FrontendConfig(segment_frames=SEGMENT_FRAMES)
    expected = run_segmented(open_log(image_log).camera, config, jobs=1, progress=False)
    _assert_same(prepared.rotations, for_estimators(expected, config))


def test_an_error_in_a_worker_is_raised_and_no_worker_is_left(image_log, tmp_path):
    camera = open_log(image_log).camera
    locations = dataclasses.replace(camera.data.locations, files=(tmp_path / "gone.mcap",))
    broken = dataclasses.replace(camera, data=EncodedFrames(locations))
    n = len(broken.t_s)

    def frames(lo, hi):
        return dataclasses.replace(
            broken, t_s=broken.t_s[lo:hi], data=broken.data[lo:hi], format=broken.format[lo:hi]
        )

    with (
        pytest.raises(FileNotFoundError),
        SegmentPool(FrontendConfig(segment_frames=SEGMENT_FRAMES), jobs=2) as pool,
    ):
        pool.offer(n, frames)
        pool.finish(broken, progress=False)
    assert multiprocessing.active_children() == []


def test_an_error_while_the_workers_run_stops_them(image_log, tmp_path):
    link = tmp_path / "seq.mcap"
    link.symlink_to(image_log)

    def refuse(log):
        assert multiprocessing.active_children()  # the workers started during the read
        raise RuntimeError("stop after the read")

    with pytest.raises(RuntimeError, match="stop after the read"):
        prepare_log(link, config_path=_config_file(tmp_path), progress=False, on_read=refuse)
    assert multiprocessing.active_children() == []
    assert not (tmp_path / "seq.mcap.diacube-cache").exists()


def test_an_error_of_the_camera_hook_is_raised_not_taken_for_damage(image_log):
    def fail(n_known, frames):
        raise RuntimeError("hook failed")

    with pytest.raises(RuntimeError, match="hook failed"):
        open_log(image_log, on_camera=fail)


def test_a_segment_streamed_from_other_frames_is_run_again(image_log):
    camera = open_log(image_log).camera
    config = FrontendConfig(segment_frames=SEGMENT_FRAMES)
    shifted = dataclasses.replace(camera, t_s=camera.t_s + 1e-3)  # e.g. another t0_ns

    def frames(lo, hi):
        return dataclasses.replace(
            shifted, t_s=shifted.t_s[lo:hi], data=shifted.data[lo:hi], format=shifted.format[lo:hi]
        )

    with SegmentPool(config, jobs=2) as pool:
        pool.offer(len(camera.t_s), frames)
        rerun = pool.finish(camera, progress=False)
    _assert_same(rerun, run_segmented(camera, config, jobs=1, progress=False))


def _file_mapped(array: np.ndarray) -> bool:
    while array is not None:
        if isinstance(array, np.memmap):
            return True
        array = array.base
    return False


def test_a_cache_miss_returns_the_rows_mapped_from_the_file_it_wrote(image_log, tmp_path):
    """The rows computed on a cache miss are not held in memory to the end of the run: once
    saved, the result is the saved file's mapping (docs/design.md §9), the same rows."""
    link = tmp_path / "seq.mcap"
    link.symlink_to(image_log)
    config = FrontendConfig(segment_frames=SEGMENT_FRAMES)
    got = load_or_run(link, open_log(link), config, progress=False)
    assert cache_path(link, config).is_file()
    for name in ("t_ref_s", "t_test_s", "theta_meas_c", "cov_c_rad2", "confidence", "accepted"):
        assert _file_mapped(getattr(got, name)), name
    _assert_same(got, run_segmented(open_log(image_log).camera, config, jobs=1, progress=False))
