"""The cumulative gyro angles of the latency factors summed block by block into file-backed
arrays, and the per-sample arrays of the keyframe intervals built into file-backed arrays
(docs/design.md §9): equal to the in-memory ones to the bit, and the batch solve that reads
them gives the same estimate as with in-memory arrays; their pages are dropped after use."""

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from diacube.factors import keyframes
from diacube.factors.keyframes import build_intervals
from diacube.factors.time_offset import cumulative_angle
from diacube.graph import problem as problem_module
from diacube.graph.config import SmootherConfig
from diacube.graph.problem import spilled_cumulative_angle
from diacube.graph.run import run_batch
from diacube.logs import spill
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

N_SAMPLES = 10_007
BLOCK = 1000
"""Samples per block in these tests (the stream spans 11 blocks, the last one partial)."""
INTERVAL_BLOCK = 70
"""Keyframe intervals per block of the build in the batch test (600 intervals: 9 blocks)."""
DURATION_S = 60.0
LEFT_MAPPED_MAX_KIB = 128
"""Resident pages of spill files left after a solve (fault-around neighbours of the last
reads, as in tests/graph/test_graph_full_rate_spill.py)."""
KEYFRAME_FIELDS = ("R_nb", "P_att_rad2", "s", "P_s", "b_g_radps", "P_bg", "tau_c_s", "var_tau_c")


def _stream(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    t_s = np.cumsum(rng.uniform(0.004, 0.006, N_SAMPLES))
    return t_s, rng.normal(0.0, 0.3, (N_SAMPLES, 3))


@pytest.mark.parametrize("squared", [False, True])
@pytest.mark.parametrize("file_backed", [False, True])
def test_blockwise_sum_equals_cumulative_angle_bit_for_bit(monkeypatch, squared, file_backed):
    monkeypatch.setattr(problem_module, "SPILL_BLOCK", BLOCK)
    t_s, omega = _stream(np.random.default_rng(7))
    if file_backed:
        monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
        t_s = spill.spilled(t_s.shape, [t_s])
        omega = spill.spilled(omega.shape, [omega])
    got = spilled_cumulative_angle(t_s, omega, squared=squared)
    assert spill.resident_kib() == 0  # every page written or read was dropped
    assert_array_equal(got, cumulative_angle(np.asarray(t_s), omega**2 if squared else omega))
    assert (spill.resident_kib() > 0) == file_backed  # read back from its file


def test_batch_with_file_backed_gyro_angles_equals_in_memory(monkeypatch):
    log = simulate_log("survey", DURATION_S, 5, images=False, progress=False)
    rotations = truth_fed_rotations(log, 5)
    in_memory = run_batch(log, rotations, SmootherConfig())
    monkeypatch.setattr(problem_module, "SPILL_BLOCK", BLOCK)
    monkeypatch.setattr(keyframes, "INTERVAL_BLOCK", INTERVAL_BLOCK)
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    spilled = run_batch(log, rotations, SmootherConfig())
    assert spill.resident_kib() <= LEFT_MAPPED_MAX_KIB
    assert in_memory.keyframes.tau_c_s is not None  # the latency factors read the angles
    for name in KEYFRAME_FIELDS:
        assert_array_equal(
            getattr(spilled.keyframes, name), getattr(in_memory.keyframes, name), err_msg=name
        )


def test_file_backed_intervals_equal_in_memory_and_leave_nothing_resident(monkeypatch):
    log = simulate_log("survey", DURATION_S, 6, images=False, progress=False)
    t_cam = np.zeros(0)
    in_memory = build_intervals(log.primary, log.secondary, t_cam, 0.1)
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    parked = build_intervals(
        log.primary, log.secondary, t_cam, 0.1, store=spill.Appender, drop_pages=spill.evict
    )
    assert spill.resident_kib() == 0  # written to the files, nothing mapped
    for name in ("seg_omega_b", "seg_dt_s", "sample_seg"):
        got, want = getattr(parked, name), getattr(in_memory, name)
        assert got.dtype == want.dtype, name
        assert_array_equal(got, want, err_msg=name)
    assert spill.resident_kib() > 0  # file-backed: read back by the comparison
    omega, dt = parked.padded(10, 200)
    problem_module.drop_interval_pages(parked, 0, len(parked.t_kf_s) - 1)
    spill.evict(parked.sample_seg)
    assert spill.resident_kib() == 0
    want_omega, want_dt = in_memory.padded(10, 200)
    assert_array_equal(omega, want_omega)
    assert_array_equal(dt, want_dt)
