"""Full-rate outputs built block by block into file-backed arrays (docs/design.md §9): the
same values as the in-memory arrays, and the estimates writer, which writes them block by
block, writes the same file from either; their pages are dropped once written."""

import dataclasses

import numpy as np
from numpy.testing import assert_array_equal

from diacube import diagnostics
from diacube.diagnostics import CHI2_SUM_REL_TOL, diagnose
from diacube.graph import outputs
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch
from diacube.logs import estimates, spill
from diacube.logs.estimates import write_estimates
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

DURATION_S = 90.0
LEFT_MAPPED_MAX_KIB = 128
"""Resident pages of the spilled outputs left after they were filled (or written): the
kernel's fault-around maps up to 64 KiB of cached neighbours per touch, so a few of those;
the outputs themselves are about 2.2 MB."""
P_VALUE_TOL = 1e-12
"""Absolute difference allowed between p-values of chi-square sums within
:data:`diacube.diagnostics.CHI2_SUM_REL_TOL`."""
FULL_RATE = ("t_gyro_s", "omega_corrected_b_radps", "omega_fused_b_radps", "R_nb_gyro")


def test_spilled_full_rate_outputs_and_estimates_file_equal_in_memory(tmp_path, monkeypatch):
    log = simulate_log("survey", DURATION_S, 4, images=False, progress=False)
    rotations = truth_fed_rotations(log, 4)
    in_memory = run_batch(log, rotations, SmootherConfig())
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    monkeypatch.setattr(outputs, "FUSE_CHUNK", 1000)
    monkeypatch.setattr(estimates, "WRITE_CHUNK", 777)
    spilled = run_batch(log, rotations, SmootherConfig())
    assert spill.resident_kib() <= LEFT_MAPPED_MAX_KIB  # each block's pages dropped once filled
    for name in FULL_RATE:
        assert_array_equal(getattr(spilled, name), getattr(in_memory, name), err_msg=name)
    assert (
        spill.resident_kib() > 2 * LEFT_MAPPED_MAX_KIB
    )  # file-backed: read back by the comparison
    for name in FULL_RATE:
        spill.evict(getattr(spilled, name))
    assert spill.resident_kib() == 0

    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_estimates(a, in_memory, log)
    write_estimates(b, dataclasses.replace(spilled, runtime_s=in_memory.runtime_s), log)
    assert a.read_bytes() == b.read_bytes()
    assert spill.resident_kib() == 0  # every page the writer read dropped, past its blocks too


def test_estimates_written_in_blocks_equal_one_write_per_topic(tmp_path, monkeypatch):
    """The keyframe topics are written block by block (docs/design.md §9): the same bytes as
    one write per topic, the calibration topics included."""
    log = simulate_log("survey", DURATION_S, 5, images=False, progress=False)
    result = run_batch(log, truth_fed_rotations(log, 5), SmootherConfig())
    assert result.keyframes.tau_c_s is not None  # the calibration topics are written
    whole, blocks = tmp_path / "whole.mcap", tmp_path / "blocks.mcap"
    monkeypatch.setattr(estimates, "KEYFRAME_CHUNK", 10**9)
    write_estimates(whole, result, log)
    monkeypatch.setattr(estimates, "KEYFRAME_CHUNK", 77)
    write_estimates(blocks, result, log)
    assert whole.read_bytes() == blocks.read_bytes()


def test_diagnostics_block_by_block_from_spilled_outputs_equal_in_memory(monkeypatch):
    """The delta and epsilon residuals block by block drop the pages of the spilled
    full-rate arrays they read (docs/design.md §9): the same report as from the in-memory
    arrays in one block (both families' sums within their rounding tolerance), and nothing
    left resident."""
    log = simulate_log("survey", DURATION_S, 6, images=False, progress=False)
    rotations = truth_fed_rotations(log, 6)
    in_memory = run_batch(log, rotations, SmootherConfig())
    want = diagnose(in_memory, log, rotations).to_dict()
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    monkeypatch.setattr(diagnostics, "DELTA_CHUNK", 333)
    monkeypatch.setattr(diagnostics, "QUERY_CHUNK", 50)
    spilled = run_batch(log, rotations, SmootherConfig())
    for name in FULL_RATE:
        spill.evict(getattr(spilled, name))
    got = diagnose(spilled, log, rotations, drop_pages=spill.evict).to_dict()
    assert spill.resident_kib() <= LEFT_MAPPED_MAX_KIB
    assert sorted(got["families"]) == ["delta", "epsilon"]
    assert_report_close(got, want)


def assert_report_close(got, want, where: str = "report") -> None:
    """``got == want`` but for floats: within :data:`CHI2_SUM_REL_TOL` relative, p-values
    within :data:`P_VALUE_TOL`."""
    if isinstance(want, dict):
        assert sorted(got) == sorted(want), where
        for key in want:
            assert_report_close(got[key], want[key], f"{where}.{key}")
    elif isinstance(want, list):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_report_close(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        tol = P_VALUE_TOL if where.endswith("p_value") else CHI2_SUM_REL_TOL * abs(want)
        assert abs(got - want) <= tol, (where, got, want)
    else:
        assert got == want, where


def test_full_rate_leaves_no_page_of_the_states_and_intervals_it_read(monkeypatch):
    """``full_rate`` drops the pages of the file-backed keyframe states, constants, interval
    segments and streams it reads, and those a stage before it left mapped (docs/design.md
    §9): with every input's pages resident when it starts, none of the spill files' pages
    is resident when it returns (before the solution drops its own), and its outputs equal
    the in-memory ones."""
    from diacube.graph import run as graph_run

    log = simulate_log("survey", DURATION_S, 7, images=False, progress=False)
    rotations = truth_fed_rotations(log, 7)
    in_memory = run_batch(log, rotations, SmootherConfig())
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    monkeypatch.setattr(outputs, "FUSE_CHUNK", 1000)
    resident = []

    def full_rate(problem, log, states, C):
        iv = problem.intervals
        streams = [iv.seg_omega_b, iv.seg_dt_s, iv.sample_seg, log.primary.t_s, log.secondary.t_s]
        assert all(spill._mapping(array) is not None for array in streams)  # file-backed
        kept = [states.R_nb, states.b_g_radps, states.P_att_rad2, C]
        for array in streams + [a for a in kept if spill._mapping(a) is not None]:
            float(np.sum(array))  # every page mapped, as a stage before may leave them
        resident.append(spill.resident_kib())
        out = outputs.full_rate(problem, log, states, C)
        resident.append(spill.resident_kib())
        return out

    monkeypatch.setattr(graph_run, "full_rate", full_rate)
    parked = dataclasses.replace(
        log,
        primary=dataclasses.replace(log.primary, t_s=_parked(log.primary.t_s)),
        secondary=dataclasses.replace(log.secondary, t_s=_parked(log.secondary.t_s)),
    )
    spilled = run_batch(parked, rotations, SmootherConfig())
    assert resident[0] > 100 and resident[-1] == 0, resident
    for name in FULL_RATE:
        assert_array_equal(getattr(spilled, name), getattr(in_memory, name), err_msg=name)


def _parked(array: np.ndarray) -> np.ndarray:
    """``array`` in an unlinked file, as the reader keeps a long log's streams."""
    return spill.spilled(array.shape, [array], min_bytes=0)
