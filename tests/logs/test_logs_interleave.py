"""The log writer interleaves topics by time: a file cut anywhere keeps every stream."""

import numpy as np
from mcap.reader import make_reader

from diacube.logs import mcap_writer
from diacube.logs.reader import read_log
from diacube.logs.writer import INTERLEAVE_WINDOW_S, write_log
from diacube.sim.simulate import simulate_log

CUT_FRACTION = 0.5
"""Where the file is cut, as a fraction of its size."""
SMALL_CHUNK_BYTES = 64 * 1024
"""Chunk size for the test, so a short log spans many chunks."""


def test_log_cut_at_half_keeps_every_stream_up_to_the_cut(tmp_path, monkeypatch):
    monkeypatch.setattr(mcap_writer, "CHUNK_SIZE_BYTES", SMALL_CHUNK_BYTES)
    log = simulate_log("survey", 40.0, seed=3, images=False, progress=False)
    full = tmp_path / "full.mcap"
    write_log(full, log)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * CUT_FRACTION)])
    back = read_log(cut)
    assert any("truncated" in w for w in back.warnings)
    t_end = back.primary.t_s[-1]
    assert 0.3 * log.duration_s < t_end < 0.7 * log.duration_s
    for name, t_s in (
        ("secondary", back.secondary.t_s),
        ("truth", back.truth.t_s),
    ):
        assert abs(t_s[-1] - t_end) <= 2 * INTERLEAVE_WINDOW_S + SMALL_CHUNK_BYTES / 1e4, name
        full_t = getattr(log, name).t_s
        np.testing.assert_array_equal(t_s, full_t[: len(t_s)])
    assert (back.truth.b_g_radps is None) == (log.truth.b_g_radps is None)


def test_camera_frames_interleaved_in_time_order(tmp_path):
    log = simulate_log("survey", 3.0, seed=1, images=True, progress=False)
    path = tmp_path / "a.mcap"
    write_log(path, log)
    with open(path, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    window_ns = INTERLEAVE_WINDOW_S * 1e9
    assert np.all(np.diff(times) > -window_ns)
    back = read_log(path)
    assert len(back.camera.t_s) == len(log.camera.t_s)
    assert len(back.primary.t_s) == len(log.primary.t_s)
