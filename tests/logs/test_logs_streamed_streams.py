"""The reader's streams decoded and cleaned chunk by chunk into their final arrays
(docs/design.md §9): the same arrays and skip counts as decoding the whole topic first and
cleaning it after, in memory or appended to an unlinked file."""

import tempfile
from pathlib import Path

import numpy as np
from numpy.testing import assert_array_equal

from diacube.logs import cdr_fast, reader, ros2_schemas, spill
from diacube.logs.mcap_scan import scan
from diacube.logs.mcap_writer import Ros2McapWriter
from diacube.logs.reader import open_log
from diacube.logs.spill import Appender
from diacube.logs.writer import imu_values, write_log
from diacube.sensors import SensorSpec
from diacube.sim.simulate import simulate_log

IMU = ros2_schemas.IMU
N_SAMPLES = 60_000
"""Primary samples written (about 330 B per Imu message, 20 MB before compression)."""
MIN_BLOCKS = 10
"""Blocks the scan hands over at least (damage is put at their seams)."""
N_BAD = 200
"""Samples of each kind of damage (non-finite value, duplicate stamp, stamp going back)."""


def _write_primary(path: Path, t_ns: np.ndarray, omega: np.ndarray) -> None:
    with Ros2McapWriter(path) as w:
        w.metadata("diacube.sensors", SensorSpec().to_metadata())
        w.write_stamped("/imu/primary", IMU, t_ns, "body", imu_values(omega))


def _block_seams(path: Path) -> np.ndarray:
    """Index of the first sample of every block the scan hands over, but the first."""
    sizes = [len(b) for b in scan(path).topics["/imu/primary"].blocks()]
    return np.cumsum(sizes)[:-1]


def _damaged_primary(rng: np.random.Generator, seams: np.ndarray):
    """Random damage of each kind, and a duplicate or a backward stamp at every seam."""
    t_ns = np.arange(N_SAMPLES, dtype=np.int64) * 5_000_000
    omega = rng.normal(size=(N_SAMPLES, 3))
    bad = rng.choice(np.arange(1, N_SAMPLES), size=3 * N_BAD, replace=False)
    omega[bad[:N_BAD], rng.integers(0, 3, N_BAD)] = np.nan
    duplicate = np.concatenate([bad[N_BAD : 2 * N_BAD], seams[::2]])
    backward = np.concatenate([bad[2 * N_BAD :], seams[1::2]])
    t_ns[duplicate] = t_ns[duplicate - 1]
    t_ns[backward] -= 7_000_000
    return t_ns, omega


def _whole_topic_then_cleaned(path: Path) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """The earlier reader's way: every block decoded and kept, concatenated, then the
    finite mask, then the monotonic mask over the whole stream."""
    data = scan(path).topics["/imu/primary"]
    t_ns, values = cdr_fast.decode_blocks(data.blocks(), cdr_fast.N_DOUBLES[IMU])
    values = values[:, cdr_fast.IMU_ANGULAR_VELOCITY]
    finite = np.isfinite(values).all(axis=1)
    t_ns, values = t_ns[finite], values[finite]
    prev_max = np.maximum.accumulate(np.concatenate([[np.iinfo(np.int64).min], t_ns[:-1]]))
    keep = t_ns > prev_max
    skipped = {
        "/imu/primary: non-finite value": int(np.sum(~finite)),
        "/imu/primary: duplicate stamp": int(np.sum(t_ns == prev_max)),
        "/imu/primary: stamp goes backwards": int(np.sum(t_ns < prev_max)),
    }
    return t_ns[keep], values[keep], skipped


def _spill_files() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).glob("diacube-spill-*")}


def test_streamed_primary_equals_whole_topic_path_in_memory_and_spilled(tmp_path, monkeypatch):
    path = tmp_path / "a.mcap"
    _write_primary(path, np.arange(N_SAMPLES) * 5_000_000, np.zeros((N_SAMPLES, 3)))
    seams = _block_seams(path)
    assert len(seams) >= MIN_BLOCKS - 1
    _write_primary(path, *_damaged_primary(np.random.default_rng(3), seams))
    assert_array_equal(_block_seams(path), seams)
    want_t, want_w, want_skipped = _whole_topic_then_cleaned(path)
    assert all(count >= N_BAD // 2 for count in want_skipped.values()), want_skipped

    in_memory = open_log(path)
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    monkeypatch.setattr(reader, "TRUTH_BLOCK", 1000)
    before = _spill_files()
    parked = open_log(path)
    assert _spill_files() == before
    assert not parked.primary.omega_b_radps.flags.writeable  # mapped from the file
    for log in (in_memory, parked):
        assert_array_equal(log.primary.t_s, want_t / 1e9)
        assert_array_equal(log.primary.omega_b_radps, want_w)
        assert log.skipped == want_skipped


def test_streamed_log_is_the_same_spilled_or_in_memory(tmp_path, monkeypatch):
    path = tmp_path / "a.mcap"
    write_log(path, simulate_log("survey", 20.0, 2, images=False, progress=False))
    in_memory = open_log(path)
    monkeypatch.setattr(spill, "SPILL_MIN_BYTES", 1)
    monkeypatch.setattr(reader, "TRUTH_BLOCK", 1000)
    parked = open_log(path)
    pairs = {
        "primary.t_s": (in_memory.primary.t_s, parked.primary.t_s),
        "primary.omega": (in_memory.primary.omega_b_radps, parked.primary.omega_b_radps),
        "secondary.t_s": (in_memory.secondary.t_s, parked.secondary.t_s),
        "secondary.omega": (in_memory.secondary.omega_h_radps, parked.secondary.omega_h_radps),
        "truth.t_s": (in_memory.truth.t_s, parked.truth.t_s),
        "truth.R_nb": (in_memory.truth.R_nb, parked.truth.R_nb),
        "truth.omega": (in_memory.truth.omega_b_radps, parked.truth.omega_b_radps),
        "truth.b_g": (in_memory.truth.b_g_radps, parked.truth.b_g_radps),
    }
    for name, (a, b) in pairs.items():
        assert_array_equal(a, b, err_msg=name)
        assert not b.flags.writeable, name
    assert parked.skipped == in_memory.skipped == {}


def test_appender_keeps_small_arrays_in_memory_and_maps_large_ones():
    rng = np.random.default_rng(0)
    blocks = [rng.normal(size=(n, 3)) for n in (5, 0, 1000, 7)]
    for min_bytes, mapped in ((10**9, False), (100, True), (0, True)):
        out = Appender((3,), min_bytes=min_bytes)
        for block in blocks:
            out.append(block)
        array = out.array()
        assert_array_equal(array, np.concatenate(blocks))
        assert array.flags.writeable != mapped, min_bytes
    empty = Appender((), np.int64, min_bytes=0).array()
    assert empty.shape == (0,) and empty.dtype == np.int64
