"""The segment-wise batch solve with its per-keyframe arrays in unlinked files (the
linearisation point, the pass's step and covariances, the solution's constants spread over
the keyframes; docs/design.md §9) gives the solution of the in-memory solve bit for bit, in
one process and in two, and leaves none of their pages resident."""

import dataclasses

import numpy as np
import pytest

from diacube.estimator_base import prepare_inputs
from diacube.graph import segments
from diacube.graph.config import SmootherConfig
from diacube.graph.run import build_problem
from diacube.graph.segments import row_blocks, segment_problem, solve_segmented
from diacube.logs import spill
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

SEGMENT_S = 15.0
"""4 segments of the 60-s log."""
SMALL_BLOCK = 8
"""Keyframes per block of the file-backed run (76 blocks of the 602 keyframes)."""
LEFT_RESIDENT_MAX_KIB = 128
"""Resident KiB of spill mappings allowed after the solve (the preintegration cache's, the
gyro streams' and the keyframe arrays' pages are all dropped; a few partial pages may stay)."""
FIELDS = ("R_nb", "X", "P", "c", "P_c", "camera_weights")


PROBLEM_SEED = 5
"""Seed of the 60-s truth-fed survey problem (the ``problems`` fixture, conftest.py)."""


@pytest.fixture(scope="module")
def in_memory(problems):
    """One process, every array in memory, each whole-log update in one block (the operations
    of a whole-array update)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(spill, "SPILL_MIN_BYTES", 1 << 40)
        mp.setattr(segments, "ROW_BLOCK", 1 << 40)
        problem = problems[1]
        sol = solve_segmented(problem, segment_problem(problem, SEGMENT_S))
    assert spill._mapping(sol.P_c) is None and spill._mapping(sol.X) is None
    return sol


def test_row_blocks_cover_the_rows_without_a_one_row_block(monkeypatch):
    monkeypatch.setattr(segments, "ROW_BLOCK", 4)
    assert row_blocks(9) == [(0, 4), (4, 9)]
    assert row_blocks(10) == [(0, 4), (4, 8), (8, 10)]
    assert row_blocks(1) == [(0, 1)]
    assert row_blocks(4) == [(0, 4)]


@pytest.mark.parametrize("jobs", [1, 2])
def test_file_backed_keyframe_arrays_give_the_in_memory_solution(
    problems, in_memory, monkeypatch, jobs
):
    problem = problems[jobs]
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    monkeypatch.setattr(segments, "ROW_BLOCK", SMALL_BLOCK)
    sol = solve_segmented(problem, segment_problem(problem, SEGMENT_S))
    assert spill.resident_kib() <= LEFT_RESIDENT_MAX_KIB
    for name in FIELDS:
        assert spill._mapping(getattr(sol, name)) is not None, name
    assert sol.iterations == in_memory.iterations > 1
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(sol, name), getattr(in_memory, name), err_msg=name)
    assert spill.resident_kib() > LEFT_RESIDENT_MAX_KIB  # read back from the files


def test_spill_zeros_is_zeroed_and_shared_with_a_forked_process():
    import multiprocessing

    a = spill.zeros((1000, 6), min_bytes=0)
    b = spill.zeros((10, 6))
    assert spill._mapping(a) is not None and spill._mapping(b) is None
    assert not a.any() and not b.any()

    def fill():
        a[:] = 2.0
        spill.evict(a)

    child = multiprocessing.get_context("fork").Process(target=fill)
    child.start()
    child.join()
    assert child.exitcode == 0
    assert np.all(a == 2.0)


def test_writer_and_summary_drop_the_keyframe_pages_they_read(tmp_path, monkeypatch):
    """``smooth``'s consumers of a long log's file-backed keyframe states (views of the
    solution's arrays; the attitude covariances built block by block): the estimates file is
    the same bytes as from in-memory arrays in one block, and the writer (block by block) and
    the summary leave none of their pages resident."""
    from diacube.app.summary import summarize
    from diacube.graph.run import run_batch
    from diacube.logs import estimates
    from diacube.logs.estimates import write_estimates

    log = simulate_log("survey", 60.0, 6, images=False, progress=False)
    rotations = truth_fed_rotations(log, 6)
    config = SmootherConfig(batch_segment_s=SEGMENT_S)
    in_memory = run_batch(log, rotations, config)
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    monkeypatch.setattr(estimates, "KEYFRAME_CHUNK", 77)
    monkeypatch.setattr(segments, "ROW_BLOCK", SMALL_BLOCK)
    spilled = run_batch(log, rotations, config)
    for name in ("P_s", "P_att_rad2", "R_nb"):
        assert spill._mapping(getattr(spilled.keyframes, name)) is not None, name
    assert spill.resident_kib() <= LEFT_RESIDENT_MAX_KIB
    summary = summarize(spilled, log, "log.mcap", rotations=rotations)
    assert spill.resident_kib() <= LEFT_RESIDENT_MAX_KIB
    reference = summarize(in_memory, log, "log.mcap", rotations=rotations)
    for run_time in ("runtime_s", "realtime_factor"):
        del summary[run_time], reference[run_time]
    assert summary == reference
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_estimates(b, spilled, log)
    assert spill.resident_kib() <= LEFT_RESIDENT_MAX_KIB
    write_estimates(a, dataclasses.replace(in_memory, runtime_s=spilled.runtime_s), log)
    assert a.read_bytes() == b.read_bytes()


def test_camera_rows_are_the_selection_itself_when_taken_whole_in_order():
    from diacube.graph.run import _rows

    rows = np.arange(24.0).reshape(8, 3)
    assert _rows(rows, np.arange(8)) is rows
    picked = _rows(rows, np.array([0, 2, 1, 3, 4, 5, 6, 7]))
    assert not np.shares_memory(picked, rows)
    np.testing.assert_array_equal(picked, rows[[0, 2, 1, 3, 4, 5, 6, 7]])
    np.testing.assert_array_equal(_rows(rows, np.arange(7)), rows[:7])


def test_the_problem_shares_the_selected_camera_rows():
    """The 60-s log's measurements all have keyframes, sorted by test time: no copy."""
    log = simulate_log("survey", 60.0, 5, images=False, progress=False)
    inputs, _ = prepare_inputs(log, truth_fed_rotations(log, 5), 10.0)
    problem = build_problem(inputs, SmootherConfig())[0]
    selected = inputs.camera.rotations
    assert problem.camera.cov_c_rad2 is selected.cov_c_rad2
    assert problem.camera.theta_meas_c is selected.theta_meas_c


def _resident_kib_of(array: np.ndarray) -> int:
    """Resident KiB of the file mapping behind ``array`` (``/proc/self/smaps``)."""
    origin = np.frombuffer(spill._mapping(array), dtype=np.uint8).ctypes.data
    found = False
    with open("/proc/self/smaps") as f:
        for line in f:
            fields = line.split()
            if not fields[0].endswith(":"):
                found = int(fields[0].split("-")[0], 16) == origin
            elif found and fields[0] == "Rss:":
                return int(fields[1])
    raise AssertionError("no mapping")


@pytest.mark.parametrize("jobs", [1, 2])
def test_file_backed_camera_rows_are_dropped_after_each_segment(problems, in_memory, jobs):
    """The camera rows mapped from files (the frontend cache's, the estimators' covariances)
    are read a segment at a time and left with none of their pages resident."""
    problem = problems[jobs]
    cam = problem.camera
    mapped = dataclasses.replace(
        cam,
        theta_meas_c=spill.spilled(cam.theta_meas_c.shape, [cam.theta_meas_c], min_bytes=0),
        cov_c_rad2=spill.spilled(cam.cov_c_rad2.shape, [cam.cov_c_rad2], min_bytes=0),
    )
    problem = dataclasses.replace(problem, camera=mapped)
    sol = solve_segmented(problem, segment_problem(problem, SEGMENT_S))
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(sol, name), getattr(in_memory, name), err_msg=name)
    assert _resident_kib_of(mapped.theta_meas_c) == 0
    assert _resident_kib_of(mapped.cov_c_rad2) == 0
    float(mapped.cov_c_rad2.sum())
    assert _resident_kib_of(mapped.cov_c_rad2) > 0  # the measure sees pages read
