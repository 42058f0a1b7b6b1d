"""The memory bench reads the kernel's high-water mark of the command it runs, not of the
large process that starts it."""

import sys

import pytest

from diacube.benchmarks.bench_memory import _fit_rows, peak_rss, peak_rss_cpu

ALLOC_MIB = 200
"""Memory the measured command touches."""
INTERPRETER_MAX_MIB = 150
"""A bare Python with numpy stays below this."""
SEEN_FRACTION = 0.9
"""Of the allocation, at least this shows in the peak."""
BUSY_CPU_S = 0.5
"""CPU time the measured command spends."""


def test_peak_rss_sees_a_short_lived_allocation():
    ballast = bytearray(300 * 2**20)  # this process's pages must not count
    code = f"import numpy as np; a = np.ones({ALLOC_MIB} * 2**20 // 8); del a"
    _, peak = peak_rss([sys.executable, "-c", code])
    _, idle = peak_rss([sys.executable, "-c", "import numpy"])
    assert idle < INTERPRETER_MAX_MIB
    assert peak - idle > SEEN_FRACTION * ALLOC_MIB
    assert peak < ALLOC_MIB + INTERPRETER_MAX_MIB
    del ballast


def test_cpu_time_is_the_commands():
    code = (
        "import time\nt = time.process_time()\n"
        f"while time.process_time() - t < {BUSY_CPU_S}:\n    pass"
    )
    wall, _, cpu = peak_rss_cpu([sys.executable, "-c", code])
    assert BUSY_CPU_S <= cpu < wall + 0.1


def test_failed_command_is_an_error():
    with pytest.raises(RuntimeError, match="boom"):
        peak_rss([sys.executable, "-c", "import sys; sys.exit('boom')"])


def test_fit_reads_slope_and_ratio():
    rows = {r.name: r for r in _fit_rows("x", [1800.0, 3600.0], [300.0, 400.0])}
    assert rows["smooth_batch_rss_slope_x"].value == pytest.approx(200.0)
    assert rows["smooth_batch_rss_4h_x"].value == pytest.approx(200.0 + 4 * 200.0)
    assert rows["smooth_batch_rss_4h_over_30min_x"].value == pytest.approx(1000.0 / 300.0)


def test_fit_takes_the_measured_peak_where_that_length_was_run():
    rows = {r.name: r for r in _fit_rows("x", [1800.0, 3600.0, 14400.0], [300.0, 500.0, 900.0])}
    assert rows["smooth_batch_rss_4h_x"].value == pytest.approx(900.0)
    assert rows["smooth_batch_rss_4h_over_30min_x"].value == pytest.approx(3.0)
    assert "4 h 900 MiB (measured)" in rows["smooth_batch_rss_4h_x"].note
