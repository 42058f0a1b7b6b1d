"""``diacube bench`` output: each figure printed once (bench progress goes to stderr), tables
that fit the terminal without cutting bench or figure names."""

import sys
import types

from diacube.benchmarks.rows import BenchRow
from diacube.benchmarks.runner import print_rows, run_benches

LONG_NAME = "fixed_lag_working_memory_growth_mib_per_hour_of_log"


def _tiny_bench():
    module = types.ModuleType("diacube.benchmarks.bench_tiny")

    def run(quick: bool = False):
        print("tiny: measured 1.5 s")
        return [
            BenchRow("tiny", LONG_NAME, 1.5, "s", "speed", 2.0, note="a long note " * 12),
            BenchRow("tiny", "accuracy_deg", 0.1, "deg", "accuracy"),
        ]

    module.run = run
    return module


def test_bench_figures_are_printed_once(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "diacube.benchmarks.bench_tiny", _tiny_bench())
    rows, wall_s = run_benches(["tiny"], quick=True)
    captured = capsys.readouterr()
    assert "tiny: measured 1.5 s" in captured.err and captured.out == ""
    assert set(wall_s) == {"tiny"} and len(rows) == 2
    run_benches(["tiny"], quick=True, quiet=True)
    assert capsys.readouterr().err == ""
    print_rows(rows)
    out = capsys.readouterr().out
    assert out.count(LONG_NAME) == 1 and out.count("accuracy_deg") == 1
    assert "…" not in out
    assert out.count("speed and memory") == 1 and out.count("accuracy") == 2
