"""The frontend over segments in a process pool matches the one-chain sequential run."""

import dataclasses

import numpy as np
from numpy.testing import assert_array_equal

from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import run_frontend
from diacube.frontend.segments import plan_segments, run_segmented

SEGMENT_TOL_DEG = 5e-4
"""Largest difference of a row between the segmented and the sequential run (the KLT's
convergence tolerance through a different rate prediction after a boundary; docs/frontend.md
"Segments"); the frontend's median error is about 0.0016 deg."""
SEGMENT_FRAMES = 40


def _assert_same(a, b) -> None:
    for name in ("t_ref_s", "t_test_s", "theta_meas_c", "cov_c_rad2", "confidence", "accepted"):
        assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.reason == b.reason


def test_segments_cover_every_frame_once():
    for n in (1, 2, 40, 41, 42, 120, 121, 1000):
        segments = plan_segments(n, SEGMENT_FRAMES, 10)
        rows = [k for s in segments for k in range(s.start, s.stop)]
        assert rows == list(range(n))
        for s in segments[1:]:
            assert (s.start - 1) % SEGMENT_FRAMES == 0  # each starts after a boundary frame
            assert s.run_start == s.start - 11


def test_segmented_run_matches_sequential_run(textured_sequence):
    camera = textured_sequence.camera
    config = FrontendConfig(segment_frames=SEGMENT_FRAMES)
    sequential = run_frontend(camera, config, progress=False)
    pooled = run_segmented(camera, config, jobs=2, progress=False)
    in_process = run_segmented(camera, config, jobs=1, progress=False)
    _assert_same(pooled, in_process)  # the worker count does not change the output
    assert len(plan_segments(len(camera.t_s), SEGMENT_FRAMES, 10)) == 3
    assert_array_equal(pooled.t_test_s, sequential.t_test_s)
    assert_array_equal(pooled.t_ref_s, sequential.t_ref_s)  # same references everywhere
    assert_array_equal(pooled.accepted, sequential.accepted)
    assert pooled.accepted.mean() > 0.9
    diff_deg = np.degrees(np.abs(pooled.theta_meas_c - sequential.theta_meas_c).max())
    assert diff_deg < SEGMENT_TOL_DEG
    first = camera.t_s[SEGMENT_FRAMES + 1]  # rows up to the first boundary are identical
    head = sequential.t_test_s < first
    assert_array_equal(pooled.theta_meas_c[head], sequential.theta_meas_c[head])


def test_references_renew_at_boundaries(textured_sequence):
    camera = textured_sequence.camera
    rows = run_frontend(camera, FrontendConfig(segment_frames=SEGMENT_FRAMES), progress=False)
    for b in range(SEGMENT_FRAMES, len(camera.t_s) - 1, SEGMENT_FRAMES):
        assert rows.t_test_s[b] == camera.t_s[b + 1]  # row j is frame j + 1
        assert rows.t_ref_s[b] == camera.t_s[b]


def test_without_boundaries_one_chain_runs(textured_sequence):
    camera = textured_sequence.camera
    plain = dataclasses.replace(FrontendConfig(), segment_frames=0)
    _assert_same(
        run_segmented(camera, plain, jobs=2, progress=False),
        run_frontend(camera, plain, progress=False),
    )
