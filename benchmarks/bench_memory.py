"""Peak memory of ``diacube smooth -e batch`` against log length, and the simulation time of
the logs with images (docs/design.md §9).

For each simulated ``survey`` log with images: ``diacube simulate`` is timed (seconds per
hour of log), the frontend cache is removed, and ``diacube smooth -e batch`` (frontend
included) runs as a subprocess whose peak RSS is the kernel's high-water mark
(``ru_maxrss``: the largest of the process and the frontend workers it waited for), not a
sampled value. The slope in MiB per hour is fitted by least squares over the lengths run;
the 30-minute and 4-hour figures are the runs' own where logs of those lengths were run,
else read from the fit (the note says which). ``--in-memory`` also runs the in-memory
batch (one graph for the whole log: ``[smoother] batch_segment_s`` above the log length)
and ``--baseline DIACUBE`` a second installation's ``diacube`` on the same logs, interleaved
run by run, so all see the same machine load; each run prints its wall and CPU time
(process and waited-for children). ``--solver-cpu S`` times the solve alone, segment-wise
against in-memory, on a truth-fed survey log of S seconds, interleaved, with the largest
difference of their solutions.

As a script: ``python -m diacube.benchmarks.bench_memory [--quick] [--log L ...]
[--in-memory] [--baseline PATH/TO/diacube] [--solver-cpu S]`` (``--log`` reuses existing
logs instead of simulating).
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
use = resource.getrusage(resource.RUSAGE_CHILDREN)
print("\\nmaxrss_kib", use.ru_maxrss, use.ru_utime + use.ru_stime, file=sys.stderr)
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
    wall, peak, _ = peak_rss_cpu(cmd)
    return wall, peak


def peak_rss_cpu(cmd: list[str]) -> tuple[float, float, float]:
    """Run ``cmd``: ``(wall time s, peak RSS MiB, CPU time s)`` (:func:`peak_rss`; the CPU
    time is user + system of the command and the children it waited for).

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
    _, maxrss_kib, cpu_s = last[0].split()
    return wall, int(maxrss_kib) / 1024.0, float(cpu_s)


def _duration_s(log: Path) -> float:
    from diacube.logs.reader import open_log

    return open_log(log).duration_s


IN_MEMORY_TOML = "[smoother]\nbatch_segment_s = 1e9\n"
"""Config of the in-memory batch: one segment for any log."""


def _smooth(command: list[str], log: Path, folder: Path) -> tuple[float, float, float]:
    for cache in log.parent.glob(f"{log.name}.diacube-cache"):
        shutil.rmtree(cache)
    cmd = [*command[:1], "smooth", str(log), *command[1:], "-e", "batch", "-o",
           str(folder / "est.mcap"), "-q", "--summary-json", str(folder / "summary.json")]  # fmt: skip
    return peak_rss_cpu(cmd)


def _peak_at(
    length_s: float, lengths_s: list[float], peaks_mib: list[float], intercept: float, slope: float
) -> tuple[float, str]:
    """Peak RSS at ``length_s``: the run's own where a log of that length (within a minute)
    was run, else the linear fit's; with which one it is."""
    for duration, peak in zip(lengths_s, peaks_mib, strict=True):
        if abs(duration - length_s) <= 60.0:
            return peak, "measured"
    return intercept + slope * length_s / HOUR_S, "from the fit"


def _fit_rows(label: str, lengths_s: list[float], peaks_mib: list[float]) -> list[BenchRow]:
    slope, intercept = np.polyfit(np.array(lengths_s) / HOUR_S, peaks_mib, 1)
    at_30m, how_30m = _peak_at(0.5 * HOUR_S, lengths_s, peaks_mib, intercept, slope)
    at_4h, how_4h = _peak_at(4.0 * HOUR_S, lengths_s, peaks_mib, intercept, slope)
    runs = ", ".join(f"{d:.0f} s {p:.0f} MiB" for d, p in zip(lengths_s, peaks_mib, strict=True))
    note = (
        f"{label}: {runs}; fit {intercept:.0f} MiB + {slope:.0f} MiB/h; 30 min {at_30m:.0f} "
        f"MiB ({how_30m}), 4 h {at_4h:.0f} MiB ({how_4h})"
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
    logs: list[Path],
    folder: Path,
    baseline: str | None = None,
    sim_s: dict | None = None,
    in_memory: bool = False,
) -> list[BenchRow]:
    """Rows of peak RSS against length on ``logs`` (and of the in-memory batch and of
    ``baseline``'s diacube)."""
    installs = {"this": [_diacube()]}
    if in_memory:
        config = folder / "in_memory.toml"
        config.write_text(IN_MEMORY_TOML)
        installs["in-memory"] = [_diacube(), "--config", str(config)]
    if baseline:
        installs["baseline"] = [baseline]
    lengths = [_duration_s(log) for log in logs]
    peaks: dict[str, list[float]] = {label: [] for label in installs}
    rows = []
    for log, duration in zip(logs, lengths, strict=True):
        for label, command in installs.items():
            wall, peak, cpu = _smooth(command, log, folder)
            peaks[label].append(peak)
            print(f"memory {label:9s} {duration:6.0f} s log: smooth -e batch {wall:6.1f} s wall, "
                  f"{cpu:6.1f} s CPU, peak RSS {peak:6.0f} MiB", flush=True)  # fmt: skip
            rows.append(
                BenchRow("memory", f"smooth_batch_peak_rss_{duration:.0f}s_{label}", peak,
                         "MiB", "memory",
                         note=f"{wall:.1f} s wall, {cpu:.1f} s CPU, frontend included")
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


def solver_cpu(duration_s: float, rounds: int = 2) -> list[BenchRow]:
    """CPU time of the segment-wise and the in-memory batch solve (the solve only, the same
    problem: truth-fed survey of ``duration_s``, seed 0), alternated ``rounds`` times; the
    ratio of their medians and the largest difference of their attitudes (deg)."""
    from diacube import so3
    from diacube.estimator_base import prepare_inputs
    from diacube.graph.batch import solve_batch
    from diacube.graph.config import SmootherConfig
    from diacube.graph.run import build_problem
    from diacube.graph.segments import segment_problem, solve_segmented
    from diacube.sim.simulate import simulate_log
    from diacube.testing import truth_fed_rotations
    from diacube.units import DEG

    log = simulate_log("survey", duration_s, 0, images=False, progress=False)
    inputs, _ = prepare_inputs(log, truth_fed_rotations(log, 0), 10.0)
    problem = build_problem(inputs, SmootherConfig())[0]
    del log, inputs
    segs = segment_problem(problem, problem.config.batch_segment_s)
    cpu: dict[str, list[float]] = {"segments": [], "in-memory": []}
    sols = {}
    for _ in range(rounds):
        for label, solve in (("segments", lambda: solve_segmented(problem, segs)),
                             ("in-memory", lambda: solve_batch(problem))):  # fmt: skip
            start = time.process_time()
            sols[label] = solve()
            cpu[label].append(time.process_time() - start)
            print(f"memory solver {label:9s} {duration_s:6.0f} s: {cpu[label][-1]:6.1f} s CPU, "
                  f"{sols[label].iterations} iterations", flush=True)  # fmt: skip
    a, b = sols["segments"], sols["in-memory"]
    d_deg = float(np.max(np.linalg.norm(so3.log(np.swapaxes(a.R_nb, 1, 2) @ b.R_nb), axis=1)))
    d_deg /= DEG
    ratio = float(np.median(cpu["segments"]) / np.median(cpu["in-memory"]))
    note = (
        f"survey {duration_s:.0f} s truth-fed, {problem.K} keyframes, {segs.n} segments of "
        f"{problem.config.batch_segment_s:.0f} s; CPU s segments "
        f"{', '.join(f'{c:.1f}' for c in cpu['segments'])}, in-memory "
        f"{', '.join(f'{c:.1f}' for c in cpu['in-memory'])}; attitudes differ by at most "
        f"{d_deg:.2e} deg"
    )
    return [BenchRow("memory", f"batch_segments_cpu_over_in_memory_{duration_s:.0f}s", ratio,
                     "ratio", note=note)]  # fmt: skip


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
    parser.add_argument("--in-memory", action="store_true", help="also the in-memory batch")
    parser.add_argument("--baseline", help="another installation's diacube executable")
    parser.add_argument("--solver-cpu", type=float, help="time the solve alone on S seconds")
    args = parser.parse_args()
    if args.solver_cpu:
        _print(solver_cpu(args.solver_cpu))
    if args.log:
        with tempfile.TemporaryDirectory(prefix="bench_memory_") as tmp:
            _print(measure(args.log, Path(tmp), args.baseline, in_memory=args.in_memory))
    elif not args.solver_cpu:
        _print(run(args.quick))
