"""Peak memory of ``diacube smooth -e batch`` against log length, and the simulation time of
the logs with images (docs/design.md §9).

For each simulated ``survey`` log with images: ``diacube simulate`` is timed (seconds per
hour of log), the frontend cache is removed, and ``diacube smooth -e batch`` (frontend
included) runs as a subprocess whose peak RSS is the kernel's high-water mark
(``ru_maxrss``: the largest of the process and the frontend workers it waited for), not a
sampled value. The slope in MiB per hour is fitted by least squares over the lengths run;
the 30-minute and 4-hour figures are read from the fit when those lengths were not run
(the note says so). ``--baseline DIACUBE`` measures a second installation's ``diacube`` on
the same logs, interleaved run by run, so both see the same machine load.

As a script: ``python -m diacube.benchmarks.bench_memory [--quick] [--log L ...]
[--baseline PATH/TO/diacube]`` (``--log`` reuses existing logs instead of simulating).
"""

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from diacube.benchmarks.bench_stream import (
    HOUR_S,
    MEMORY_4H_MAX_MIB,
    MEMORY_RATIO_MAX,
    SIM_1H_IMAGES_MAX_S,
    _diacube,
)
from diacube.benchmarks.rows import BenchRow

LOGS_S = {True: (60.0, 180.0), False: (300.0, 900.0, 1800.0)}
"""Log lengths simulated, s."""


_LAUNCHER = """
import resource, subprocess, sys
code = subprocess.run(sys.argv[1:]).returncode
print("\\nmaxrss_kib", resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr)
sys.exit(code)
"""
"""Runs the command and prints its ``ru_maxrss`` (KiB). Linux carries a process's maximum
RSS across ``exec``, and a child forked from a large process starts from that process's
pages: launched from this small interpreter, the command's figure is its own."""


def peak_rss(cmd: list[str]) -> tuple[float, float]:
    """Run ``cmd``: ``(wall time s, peak RSS MiB)``, the peak being the kernel's high-water
    mark of the command and the children it waited for (``ru_maxrss``, :data:`_LAUNCHER`).

    Raises:
        RuntimeError: the command failed (its last stderr lines).
    """
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _LAUNCHER, *cmd], check=False, stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    wall = time.perf_counter() - start
    last = proc.stderr.strip().splitlines()[-1:]
    if proc.returncode != 0 or not last or not last[0].startswith("maxrss_kib "):
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[-500:]}")
    return wall, int(last[0].split()[1]) / 1024.0


def _duration_s(log: Path) -> float:
    from diacube.logs.reader import open_log

    return open_log(log).duration_s


def _smooth(diacube: str, log: Path, folder: Path) -> tuple[float, float]:
    for cache in log.parent.glob(f"{log.name}.diacube-cache"):
        shutil.rmtree(cache)
    cmd = [diacube, "smooth", str(log), "-e", "batch", "-o", str(folder / "est.mcap"), "-q"]
    return peak_rss(cmd + ["--summary-json", str(folder / "summary.json")])


def _fit_rows(label: str, lengths_s: list[float], peaks_mib: list[float]) -> list[BenchRow]:
    slope, intercept = np.polyfit(np.array(lengths_s) / HOUR_S, peaks_mib, 1)
    at_4h, at_30m = intercept + 4.0 * slope, intercept + 0.5 * slope
    runs = ", ".join(f"{d:.0f} s {p:.0f} MiB" for d, p in zip(lengths_s, peaks_mib, strict=True))
    note = (
        f"{label}: {runs}; fit {intercept:.0f} MiB + {slope:.0f} MiB/h; 30 min {at_30m:.0f} "
        f"MiB, 4 h {at_4h:.0f} MiB (from the fit)"
    )
    return [
        BenchRow("memory", f"smooth_batch_rss_slope_{label}", slope, "MiB/h", "memory", note=note),
        BenchRow(
            "memory",
            f"smooth_batch_rss_4h_over_30min_{label}",
            at_4h / at_30m,
            "ratio",
            "memory",
            MEMORY_RATIO_MAX,
            note=note,
        ),
        BenchRow(
            "memory",
            f"smooth_batch_rss_4h_{label}",
            at_4h,
            "MiB",
            "memory",
            MEMORY_4H_MAX_MIB,
            note=note,
        ),
    ]


def measure(
    logs: list[Path], folder: Path, baseline: str | None = None, sim_s: dict | None = None
) -> list[BenchRow]:
    """Rows of peak RSS against length on ``logs`` (and of ``baseline``'s diacube)."""
    installs = {"this": _diacube()} | ({"baseline": baseline} if baseline else {})
    lengths = [_duration_s(log) for log in logs]
    peaks: dict[str, list[float]] = {label: [] for label in installs}
    rows = []
    for log, duration in zip(logs, lengths, strict=True):
        for label, diacube in installs.items():
            wall, peak = _smooth(diacube, log, folder)
            peaks[label].append(peak)
            print(f"memory {label:8s} {duration:6.0f} s log: smooth -e batch {wall:6.1f} s, "
                  f"peak RSS {peak:6.0f} MiB", flush=True)  # fmt: skip
            rows.append(
                BenchRow("memory", f"smooth_batch_peak_rss_{duration:.0f}s_{label}", peak,
                         "MiB", "memory", note=f"{wall:.1f} s wall, frontend included")
            )  # fmt: skip
    for label in installs:
        if len(logs) >= 2:
            rows += _fit_rows(label, lengths, peaks[label])
    for duration, wall in (sim_s or {}).items():
        rows.append(
            BenchRow("memory", "simulate_1h_with_images_s", wall / duration * HOUR_S, "s",
                     target=SIM_1H_IMAGES_MAX_S,
                     note=f"diacube simulate of {duration:.0f} s with images in {wall:.0f} s")
        )  # fmt: skip
    return rows


def run(quick: bool = False) -> list[BenchRow]:
    """Simulate the logs of :data:`LOGS_S`, time it, measure, delete the logs."""
    with tempfile.TemporaryDirectory(prefix="bench_memory_") as tmp:
        folder = Path(tmp)
        logs, sim_s = [], {}
        for duration in LOGS_S[quick]:
            log = folder / f"survey_{duration:.0f}s.mcap"
            cmd = [_diacube(), "simulate", "-o", str(log), "--duration", str(duration), "-q"]
            sim_s[duration] = peak_rss(cmd)[0]
            logs.append(log)
        longest = max(sim_s)
        return measure(logs, folder, sim_s={longest: sim_s[longest]})


def _print(rows: list[BenchRow]) -> None:
    for row in rows:
        status = "" if row.passed is None else (" ok" if row.passed else " MISSED")
        target = "" if row.target is None else f" (target {row.comparison} {row.target:g})"
        print(f"memory {row.name:<42} {row.value:10.4g} {row.unit:<5}{target}{status}  {row.note}")


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--log", action="append", type=Path, default=[])
    parser.add_argument("--baseline", help="another installation's diacube executable")
    args = parser.parse_args()
    if args.log:
        with tempfile.TemporaryDirectory(prefix="bench_memory_") as tmp:
            _print(measure(args.log, Path(tmp), args.baseline))
    else:
        _print(run(args.quick))
