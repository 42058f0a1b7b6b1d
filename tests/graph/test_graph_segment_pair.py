"""The segment-wise batch solve over two processes (graph/segment_pair.py) gives the same
numbers as the one-process solve, bit for bit, and reports a failure of its second process
in the parent."""

import multiprocessing
import os

import numpy as np
import pytest

from diacube.errors import EstimationError
from diacube.graph import segment_pair
from diacube.graph.segments import segment_problem, solve_segmented

PROBLEM_SEED = 4
"""Seed of the 60-s truth-fed survey problem (the ``problems`` fixture, conftest.py)."""


@pytest.mark.parametrize("segment_s", [15.0, 12.0, 30.0])
def test_two_processes_give_the_same_solution_bit_for_bit(problems, segment_s):
    """4, 5 and 2 segments: halves of equal and unequal size."""
    segs = segment_problem(problems[1], segment_s)
    one = solve_segmented(problems[1], segs)
    two = solve_segmented(problems[2], segment_problem(problems[2], segment_s))
    assert segs.n == {15.0: 4, 12.0: 5, 30.0: 2}[segment_s]
    assert one.iterations == two.iterations > 1
    for name in ("R_nb", "X", "P", "c", "P_c", "camera_weights"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name), err_msg=name)
    assert not multiprocessing.active_children()


def _fails(*args):
    raise ValueError("no such segment")


def _dies(*args):
    os._exit(3)


def test_a_failure_in_the_second_process_is_raised_here(problems, monkeypatch):
    problem = problems[2]
    segs = segment_problem(problem, 15.0)
    monkeypatch.setattr(segment_pair, "_upper", _fails)
    with pytest.raises(ValueError, match="no such segment"):
        solve_segmented(problem, segs)
    assert not multiprocessing.active_children()
    monkeypatch.setattr(segment_pair, "_upper", _dies)
    with pytest.raises(EstimationError, match="second process ended .exit code 3"):
        solve_segmented(problem, segs)
    assert not multiprocessing.active_children()


def test_one_job_or_one_segment_runs_in_this_process(problems, monkeypatch):
    """The second process would exit: these solves never start it."""
    monkeypatch.setattr(segment_pair, "_upper", _dies)
    for problem, segment_s in ((problems[1], 15.0), (problems[2], 60.0)):
        segs = segment_problem(problem, segment_s)
        assert solve_segmented(problem, segs).iterations > 1
    with pytest.raises(ValueError, match="at least 2 segments"):
        segment_pair.SegmentPair(problems[2], segment_problem(problems[2], 60.0))


def test_no_pair_inside_a_pool_worker():
    """``compare`` runs its estimators in spawned workers: their solves stay in one process."""
    from concurrent.futures import ProcessPoolExecutor

    assert segment_pair.can_fork()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(1, mp_context=context) as pool:
        assert pool.submit(segment_pair.can_fork).result() is False
