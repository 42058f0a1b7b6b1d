"""The summary's attitude statistics and the diagnostics' gyro integration, computed block
by block, equal the whole-array computations on a real batch result."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from diacube import diagnostics, so3
from diacube.app import summary
from diacube.app.summary import attitude_summary, unobservable_direction
from diacube.frames import rotation_interpolator
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch
from diacube.logs import spill
from diacube.metrics import attitude_error_n, relative_attitude_error
from diacube.sim.simulate import simulate_log
from diacube.streams import Truth
from diacube.testing import truth_fed_rotations
from diacube.units import DEG

STATS_TOL_DEG = 1e-12
"""Block-by-block and whole-array statistics agree to this (summation order only)."""
ROTATION_TOL_RAD = 1e-12
"""Integrated rotations agree to this (products taken in a different grouping)."""
SMALL_BLOCK = 333
"""Samples per block in the tests (the logs have thousands)."""
QUERY_BLOCK = 37
"""Camera measurements per block of queries in the integration test (the log has hundreds)."""
LEFT_MAPPED_MAX_KIB = 128
"""Spill pages a block-wise pass may leave resident (the kernel's fault-around, a few pages)."""


@pytest.fixture(scope="module")
def run():
    log = simulate_log("survey", 30.0, seed=5, images=False, progress=False)
    rot = truth_fed_rotations(log, 0)
    return log, rot, run_batch(log, rot, SmootherConfig())


def _reference(R_est, R_true):
    e = attitude_error_n(R_est, R_true) / DEG
    series = np.column_stack([e, np.linalg.norm(e, axis=1)])
    rel = np.linalg.norm(relative_attitude_error(R_est, R_true), axis=1) / DEG
    return series, rel


def _check(stats, series):
    assert abs(stats["rms"] - np.sqrt(np.mean(series**2))) < STATS_TOL_DEG
    assert abs(stats["max"] - np.max(np.abs(series))) < STATS_TOL_DEG
    assert abs(stats["final"] - series[-1]) < STATS_TOL_DEG


def _check_summary(result, log, R_est, R_true):
    """The block-wise summary of ``result`` on ``log`` against whole-array statistics of
    ``R_est`` vs ``R_true``."""
    absolute, relative = attitude_summary(result, log)
    series, rel = _reference(R_est, R_true)
    for i, axis in enumerate(("north", "east", "down", "angle")):
        _check(absolute[axis], series[:, i])
    _check(relative["angle"], rel)


def test_attitude_statistics_by_blocks_equal_whole_arrays(run, monkeypatch):
    log, _, result = run
    monkeypatch.setattr(summary, "PAIR_CHUNK", SMALL_BLOCK)
    assert len(result.t_gyro_s) > 10 * SMALL_BLOCK
    n = len(log.truth.R_nb)
    _check_summary(result, log, result.R_nb_gyro[-n:] if n else result.R_nb_gyro, log.truth.R_nb)
    e_final = unobservable_direction(result, log)["error_final_deg"]
    assert e_final is not None and np.isfinite(e_final)


def test_interpolated_truth_by_blocks_equals_whole_arrays(run, monkeypatch):
    log, _, result = run
    monkeypatch.setattr(summary, "PAIR_CHUNK", SMALL_BLOCK)
    tr = log.truth
    keep = slice(7, None, 3)
    coarse = Truth(tr.t_s[keep], tr.R_nb[keep], tr.omega_b_radps[keep], tr.errors)
    shifted = dataclasses.replace(log, truth=coarse)
    t = result.t_gyro_s
    inside = (t >= coarse.t_s[0]) & (t <= coarse.t_s[-1])
    R_true = rotation_interpolator(coarse.t_s, coarse.R_nb)(t[inside])
    _check_summary(result, shifted, result.R_nb_gyro[inside], R_true)


def test_integration_by_blocks_equals_whole_array(run, monkeypatch):
    """The block-wise integration at query times equals the whole-array integration within
    rounding, and gives the same bits whatever the grouping and order of the queries
    (blocks read again are integrated again from their first rotation), with a file-backed
    stream left unmapped."""
    _, rot, result = run
    monkeypatch.setattr(diagnostics, "INTEGRATION_CHUNK", SMALL_BLOCK)
    t, omega = result.t_gyro_s, result.omega_corrected_b_radps
    inc = so3.exp(omega[:-1] * np.diff(t)[:, None])
    Q = np.concatenate([np.eye(3)[None], so3.cumulative_products(inc)])
    at = rotation_interpolator(t, Q)
    queries = (rot.t_ref_s, rot.t_test_s, np.array([t[0] - 1.0, t[-1], t[-1] + 1.0]))
    whole = diagnostics._Integration(t, omega).at(queries)
    for q, got in zip(queries, whole, strict=True):
        assert np.max(np.abs(so3.log(np.swapaxes(got, 1, 2) @ at(q)))) < ROTATION_TOL_RAD
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    t_file, omega_file = (spill.spilled(a.shape, [a]) for a in (t, omega))
    blocks = diagnostics._Integration(t_file, omega_file, spill.evict)
    ref, test = rot.t_ref_s, rot.t_test_s
    cuts = list(range(0, len(ref), QUERY_BLOCK))
    got = {}
    for a in cuts[:2] + cuts[:1] + cuts[2:][::-1]:  # forward, back to the start, backward
        got[a] = blocks.at((ref[a : a + QUERY_BLOCK], test[a : a + QUERY_BLOCK]))
    assert len(cuts) > 4 and spill.resident_kib() <= LEFT_MAPPED_MAX_KIB
    for i, want in enumerate(whole[:2]):
        assert_array_equal(np.concatenate([got[a][i] for a in cuts]), want)


def test_true_drift_from_its_two_samples_equals_whole_stream_and_drops_pages(monkeypatch):
    """The true drift at a time reads only the two truth samples around it: the same
    values as interpolating the whole stream (inside, on a sample, before the first and
    after the last), and a file-backed truth keeps no page resident."""
    rng = np.random.default_rng(5)
    n = 50_000
    t = np.cumsum(rng.uniform(0.004, 0.006, n))
    b_g = rng.normal(0.0, 1e-5, (n, 3))
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    parked = [spill.spilled(a.shape, [a]) for a in (t, b_g)]
    truth = Truth(
        parked[0], np.broadcast_to(np.eye(3), (n, 3, 3)), np.zeros((n, 3)), None, parked[1]
    )
    log = dataclasses.replace(
        simulate_log("survey", 2.0, 1, images=False, progress=False), truth=truth
    )
    for t_s in (t[0] - 1.0, t[0], 0.5 * (t[7] + t[8]), t[31_415], t[-1], t[-1] + 1.0):
        want = np.array([np.interp(t_s, t, b_g[:, k]) for k in range(3)])
        assert_array_equal(summary.true_drift_radps(log, t_s), want)
        assert spill.resident_kib() == 0


def test_same_instants_by_blocks_equals_allclose_and_drops_pages(monkeypatch):
    """Whether the truth is stamped at the gyro's instants, block by block: the answer of
    ``np.allclose`` over the whole streams (a stamp off by more than the tolerance anywhere,
    NaN, another length), and file-backed stamps left unmapped."""
    rng = np.random.default_rng(8)
    t = np.cumsum(rng.uniform(0.004, 0.006, 10_000))
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    cases = [t + 0.5 * summary.SAME_TIME_TOL_S, t[:-1]]
    for where in (0, 4321, len(t) - 1):
        for value in (2.0 * summary.SAME_TIME_TOL_S, np.nan):
            off = t.copy()
            off[where] += value
            cases.append(off)
    for other in cases:
        parked = [spill.spilled(a.shape, [a]) for a in (other, t)]
        want = len(other) == len(t) and np.allclose(other, t, rtol=0, atol=summary.SAME_TIME_TOL_S)
        assert summary._same_instants(*parked, SMALL_BLOCK) == want
        assert spill.resident_kib() == 0
    assert sum(summary._same_instants(c, t, SMALL_BLOCK) for c in cases) == 1


@pytest.mark.parametrize("interpolated", [False, True])
def test_last_block_only_equals_the_last_of_all_blocks(run, monkeypatch, interpolated):
    """The last block of the attitude pairs read alone (the final Earth-axis error) holds the
    same numbers as the last block of the whole pass, with truth at the gyro's instants and
    interpolated."""
    log, _, result = run
    monkeypatch.setattr(summary, "PAIR_CHUNK", SMALL_BLOCK)
    if interpolated:
        tr = log.truth
        keep = slice(7, -5, 3)
        coarse = Truth(tr.t_s[keep], tr.R_nb[keep], tr.omega_b_radps[keep], tr.errors)
        log = dataclasses.replace(log, truth=coarse)
    every = list(summary.attitude_pair_chunks(result, log))
    (last,) = summary.attitude_pair_chunks(result, log, last_only=True)
    assert len(every) > 2
    for got, want in zip(last, every[-1], strict=True):
        assert_array_equal(got, want)
