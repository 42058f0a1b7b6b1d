"""Truth parked in an unlinked memory-mapped file: the same values as in memory, no file
left behind, pages dropped from memory once read."""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from diacube.logs import reader, spill
from diacube.logs.reader import read_log
from diacube.logs.spill import evict, spilled
from diacube.logs.writer import write_log
from diacube.sim.simulate import simulate_log

MIB = 2**20
SPILL_TEST_MIB = 64
"""Size of the array whose resident pages are measured."""
EVICTED_MIN_MIB = 48
"""Resident memory given back by evicting it, at least (pages of other allocations may
move meanwhile)."""


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def _spill_files() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).glob("diacube-spill-*")}


def test_spilled_array_equals_blocks_leaves_no_file_and_evicts():
    before = _spill_files()
    rng = np.random.default_rng(0)
    rows = SPILL_TEST_MIB * MIB // (9 * 8)
    blocks = [rng.normal(size=(n, 3, 3)) for n in (rows // 3, rows // 3, rows - 2 * (rows // 3))]
    a = spilled((rows, 3, 3), iter(blocks), min_bytes=0)
    assert _spill_files() == before
    assert not a.flags.writeable
    assert_array_equal(a, np.concatenate(blocks))
    del blocks
    resident = _rss_mib()
    total = float(a.sum())
    touched = _rss_mib()
    evict(a)
    evicted = _rss_mib()
    assert touched - evicted > EVICTED_MIN_MIB, (resident, touched, evicted)
    assert float(a.sum()) == total
    evict(a, 10, 20)
    evict(np.zeros(4))


def test_spilled_rejects_wrong_block_sizes():
    for min_bytes in (0, spill.SPILL_MIN_BYTES):
        try:
            spilled((10, 3), [np.zeros((9, 3))], min_bytes=min_bytes)
        except ValueError as exc:
            assert "expected" in str(exc)
        else:
            raise AssertionError("no error on 9 rows for 10")


def test_reader_truth_is_the_same_spilled_or_in_memory(tmp_path, monkeypatch):
    path = tmp_path / "a.mcap"
    write_log(path, simulate_log("survey", 20.0, 1, images=False, progress=False))
    in_memory = read_log(path).truth
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 0)
    monkeypatch.setattr(reader, "TRUTH_BLOCK", 1000)
    parked = read_log(path).truth
    assert not parked.R_nb.flags.writeable
    for name in ("t_s", "R_nb", "omega_b_radps"):
        assert_array_equal(getattr(parked, name), getattr(in_memory, name), err_msg=name)


BLOCKWISE_MIB = 24
"""Size of the file-backed arrays read block by block below."""
BLOCKWISE_RESIDENT_MAX_KIB = 128
"""Resident KiB of their mappings left after every block was read and evicted, at most."""


def test_blocks_read_and_evicted_in_any_order_leave_no_page_resident():
    """A file written in large blocks is cached in large folios, and a read fault maps the
    whole folio, rows before and after the block included (up to 2 MiB here): blocks not
    aligned to them, read and evicted forward, backward and shuffled, leave nothing
    resident (the 64 KiB margin before each block left 6.5 MiB of 17 MiB after a forward
    pass)."""
    rng = np.random.default_rng(1)
    rows = BLOCKWISE_MIB * MIB // 24
    appender = spill.Appender((3,), np.float64, min_bytes=0)
    for a in range(0, rows, 2 * MIB // 24):
        appender.append(rng.normal(size=(min(2 * MIB // 24, rows - a), 3)))
    written = spill.zeros((rows, 3), min_bytes=0)
    for array in (appender.array(), written):
        block = 41_999  # about 984 KiB of rows, at no folio boundary
        starts = np.arange(0, rows, block)
        for order in (starts, starts[::-1], rng.permutation(starts)):
            total = 0.0
            for a in order:
                total += float(array[a : a + block].sum())
                evict(array, a, a + block)
            assert spill.resident_kib() <= BLOCKWISE_RESIDENT_MAX_KIB
            assert total == pytest.approx(float(np.sum(array, dtype=np.float64)), rel=1e-12)
            evict(array)
