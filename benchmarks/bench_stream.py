"""Hours-long logs: memory against log length, the whole pipeline against read + decode,
and parallel rendering, measured side by side (fixed-lag against batch per keyframe:
:mod:`diacube.benchmarks.bench_fixed_lag`).

- memory: peak RSS of ``diacube simulate`` (images rendered while they are written) and of
  ``diacube smooth -e batch`` (frontend included, cold cache) on
  simulated ``survey`` logs with images of several lengths, sampled every 0.1 s from
  ``/proc`` over the command's process and over its whole process tree (the frontend's
  workers included; shared pages are counted once per process there). The slope in MiB per
  hour is fitted by least squares; the 4-hour and 30-minute figures are extrapolated from it
  when the logs timed are shorter (the row's note says so);
- pipeline: the same ``smooth`` run's wall time over the time to only read and decode the
  log's frames in one process (``open_log`` + ``cv2.imdecode``), run just before it. This
  read+decode floor (``_READ_DECODE``) is one process and one thread: ``open_log`` of the
  whole log (every stream: gyros, truth, the camera index), then every frame read from the
  file in time order and decoded to grey with ``cv2.imdecode`` (``frontend.pipeline.decode``,
  the frontend's own decode); nothing else;
- render: camera frames per second with 1 and 2 render processes on the same frames, and
  one hour with images extrapolated (the gyro/truth simulation of an hour is timed too);
- pipeline vs floor (:func:`pipeline_rows`): on one simulated ``survey`` log with images,
  the read+decode floor, ``diacube smooth -e batch`` (cold cache) and the floor again, one
  after the other, with the machine's load average before and after; the ratio is the
  pipeline's wall time over the mean of the two floors. Then the stages of the same
  pipeline timed one by one in one process: open, the frontend over its 2-process segments
  and its CPU per frame (decode and processing, summed over its workers; logs up to
  ``PIPELINE_STAGES_MAX_S``), and the batch estimator with the frontend's rows (from the
  cache for longer logs) with its segment-wise solve on 2 processes, on 1, and on 2 again
  (``smoother.batch_jobs``, :mod:`diacube.graph.segment_pair`), wall and CPU.
  ``python -m diacube.benchmarks.bench_stream --pipeline [--duration S] [--log L]`` runs
  this part alone (the 1-hour figure: ``--duration 3600``, on an existing 1-hour log with
  ``--log``).

Logs are written under the system temporary folder and deleted. ``quick`` shortens all.
"""

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from diacube.benchmarks.rows import BenchRow

MEMORY_RATIO_MAX = 1.2
"""Peak RSS of a 4-hour log over a 30-minute one (issue target: within 20 %)."""
MEMORY_4H_MAX_MIB = 1536.0
"""Peak RSS of the 4-hour log (target < 1.5 GB)."""
PIPELINE_RATIO_MAX = 2.0
"""Whole pipeline (read, decode, frontend, batch) over read + decode."""
SIM_1H_IMAGES_MAX_S = 360.0
"""Simulating one hour with images."""
MEMORY_LOGS_S = {True: (60.0, 120.0), False: (150.0, 300.0, 600.0)}
RENDER_FRAMES = {True: 900, False: 1800}
"""Frames timed with 1 and 2 render processes, in 3 interleaved rounds (each round pays the
pool's start, about a second)."""
PIPELINE_LOGS_S = {True: 120.0, False: 600.0}
"""Length of the pipeline-vs-floor log (quick, full)."""
PIPELINE_STAGES_MAX_S = 900.0
"""Longest log whose frontend is also timed alone (that stage repeats the frontend; longer
logs time the other stages with the frontend's rows from the cache ``smooth`` wrote)."""
HOUR_S = 3600.0
MIB = 2.0**20
SAMPLE_S = 0.1


def _rss_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def _tree(pid: int) -> list[int]:
    pids, todo = [], [pid]
    while todo:
        p = todo.pop()
        pids.append(p)
        todo += _children(p)
    return pids


def _run_sampled(cmd: list[str]) -> dict:
    """Run ``cmd``; its wall time and peak RSS (own, whole tree), MiB."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak = {"own": 0, "tree": 0}
    done = threading.Event()

    def sample() -> None:
        while not done.wait(SAMPLE_S):
            pids = _tree(proc.pid)
            peak["own"] = max(peak["own"], _rss_kib(proc.pid))
            peak["tree"] = max(peak["tree"], sum(_rss_kib(p) for p in pids))

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    _, err = proc.communicate()
    wall = time.perf_counter() - start
    done.set()
    thread.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {err.strip()[-500:]}")
    return {"wall_s": wall, "own_mib": peak["own"] / 1024, "tree_mib": peak["tree"] / 1024}


_READ_DECODE = """
import sys, time
from diacube.frontend.pipeline import decode
from diacube.logs.reader import open_log
t = time.perf_counter()
log = open_log(sys.argv[1])
n = sum(decode(b) is not None for b in log.camera.data)
print(time.perf_counter() - t, n)
"""


def _diacube() -> str:
    return str(Path(sys.executable).with_name("diacube"))


def _memory_rows(quick: bool, folder: Path) -> list[BenchRow]:
    rows, lengths, own, tree = [], [], [], []
    for duration in MEMORY_LOGS_S[quick]:
        log = folder / f"survey_{duration:.0f}s.mcap"
        sim = _run_sampled(
            [_diacube(), "simulate", "-o", str(log), "--duration", str(duration), "--quiet"]
        )
        out = subprocess.run(
            [sys.executable, "-c", _READ_DECODE, str(log)],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        read_decode_s, n_frames = (float(x) for x in out.stdout.split())
        smooth = _run_sampled(
            [_diacube(), "smooth", str(log), "-e", "batch", "-o", str(folder / "est.mcap"),
             "--quiet"]
        )  # fmt: skip
        size_mib = log.stat().st_size / MIB
        print(
            f"stream {duration:6.0f} s log ({n_frames:.0f} frames, {size_mib:.0f} MiB): simulate "
            f"{sim['wall_s']:.1f} s; read+decode {read_decode_s:.1f} s; smooth -e batch "
            f"{smooth['wall_s']:.1f} s, peak RSS {smooth['own_mib']:.0f} MiB "
            f"(tree {smooth['tree_mib']:.0f} MiB)"
        )
        lengths.append(duration)
        own.append(smooth["own_mib"])
        tree.append(smooth["tree_mib"])
        ratio = smooth["wall_s"] / read_decode_s
        rows.append(
            BenchRow("stream", f"pipeline_over_read_decode_{duration:.0f}s", ratio, "ratio",
                     target=PIPELINE_RATIO_MAX if duration == max(MEMORY_LOGS_S[quick]) else None,
                     note=f"smooth -e batch {smooth['wall_s']:.1f} s / read+decode "
                          f"{read_decode_s:.1f} s, {n_frames:.0f} frames")
        )  # fmt: skip
        rows.append(BenchRow("stream", f"smooth_peak_rss_{duration:.0f}s", smooth["own_mib"],
                             "MiB", "memory", note=f"process tree {smooth['tree_mib']:.0f} MiB"))  # fmt: skip
        rows.append(BenchRow("stream", f"simulate_{duration:.0f}s_with_images_s", sim["wall_s"],
                             "s", note="diacube simulate, 2 render processes"))  # fmt: skip
        rows.append(BenchRow("stream", f"simulate_peak_rss_{duration:.0f}s", sim["tree_mib"],
                             "MiB", "memory", note="diacube simulate with images, process "
                             f"tree (own {sim['own_mib']:.0f} MiB): frames streamed to the "
                             "writer, flat in length"))  # fmt: skip
        for f in folder.iterdir():
            if f.is_file():
                f.unlink()
        for d in folder.iterdir():
            subprocess.run(["rm", "-rf", str(d)], check=True)
    for name, peaks in (("own", own), ("tree", tree)):
        slope, intercept = np.polyfit(np.array(lengths) / HOUR_S, peaks, 1)
        at_4h, at_30m = intercept + 4 * slope, intercept + 0.5 * slope
        note = (
            f"fitted on {', '.join(f'{d:.0f}' for d in lengths)} s logs: {intercept:.0f} MiB + "
            f"{slope:.0f} MiB/h; 4 h {at_4h:.0f} MiB, 30 min {at_30m:.0f} MiB (extrapolated)"
        )
        print(f"stream memory ({name}): {note}")
        rows.append(BenchRow("stream", f"smooth_rss_slope_{name}", slope, "MiB/h", "memory",
                             note=note))  # fmt: skip
        rows.append(BenchRow("stream", f"smooth_rss_4h_over_30min_{name}", at_4h / at_30m,
                             "ratio", "memory", MEMORY_RATIO_MAX, note=note))  # fmt: skip
        rows.append(BenchRow("stream", f"smooth_rss_4h_{name}", at_4h, "MiB", "memory",
                             MEMORY_4H_MAX_MIB, note=note))  # fmt: skip
    return rows


_RENDER = """
import json, sys, time
import numpy as np
from diacube.app.frontend_evaluation import survey_attitude
from diacube.sensors import SensorSpec
from diacube.sim.camera import render_camera
from diacube.sim.simulate import simulate_log
ROUNDS = 3
if __name__ == "__main__":
    n = int(sys.argv[1])
    t = np.arange(n) / 10.0
    render_camera(t[:2], survey_attitude(), SensorSpec(), 0.003, [], 0)  # panorama cache
    out = {"jobs1_s": 0.0, "jobs2_s": 0.0}
    for start_frame in range(0, n, n // ROUNDS):  # interleaved: both see the same load
        part = t[start_frame : start_frame + n // ROUNDS]
        for jobs in (1, 2):
            start = time.perf_counter()
            render_camera(part, survey_attitude(), SensorSpec(), 0.003, [], 0, jobs=jobs)
            out[f"jobs{jobs}_s"] += time.perf_counter() - start
    start = time.perf_counter()
    simulate_log("survey", 600.0, 0, images=False, progress=False)
    out["gyros_600s_s"] = time.perf_counter() - start
    print(json.dumps(out))
"""


def _render_rows(quick: bool, folder: Path) -> list[BenchRow]:
    n = RENDER_FRAMES[quick]
    script = folder / "render_bench.py"
    script.write_text(_RENDER)
    out = subprocess.run([sys.executable, str(script), str(n)], capture_output=True, text=True,
                         check=True)  # fmt: skip
    script.unlink()
    r = json.loads(out.stdout.strip().splitlines()[-1])
    frames_1h = HOUR_S * 10.0
    hour_s = r["jobs2_s"] / n * frames_1h + 6.0 * r["gyros_600s_s"]
    print(f"stream render {n} frames: 1 process {r['jobs1_s']:.1f} s, 2 processes "
          f"{r['jobs2_s']:.1f} s; 1 h with images (extrapolated) {hour_s:.0f} s")  # fmt: skip
    return [
        BenchRow("stream", "render_speedup_2_processes", r["jobs1_s"] / r["jobs2_s"], "ratio",
                 note=f"{n} frames rendered with 1 and 2 processes, 3 interleaved rounds"),
        BenchRow("stream", "simulate_1h_with_images_s", hour_s, "s", target=SIM_1H_IMAGES_MAX_S,
                 note=f"render of {n} frames x{frames_1h / n:.0f} + 6 x the gyro/truth "
                      "simulation of 600 s"),
    ]  # fmt: skip


_STAGES = """
import dataclasses, json, os, sys, time
from diacube.app.config import RunConfig
from diacube.app.pipeline import run_estimator
from diacube.frontend.cache import load_or_run
from diacube.frontend.pipeline import FrontendTiming, for_estimators
from diacube.frontend.segments import run_segmented
from diacube.logs.reader import open_log
def cpu():
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system
if __name__ == "__main__":
    config, out = RunConfig(), {}
    t = time.perf_counter()
    log = open_log(sys.argv[1])
    out["open_s"] = time.perf_counter() - t
    if sys.argv[2] == "frontend":
        timing = FrontendTiming()
        t = time.perf_counter()
        rotations = run_segmented(log.camera, config.frontend, progress=False, timing=timing)
        out["frontend_s"] = time.perf_counter() - t
        n = max(timing.frames, 1)
        out.update(frames=timing.frames, decode_cpu_ms=1e3 * timing.decode_cpu_s / n,
                   process_cpu_ms=1e3 * timing.process_cpu_s / n)
    else:
        rotations = load_or_run(sys.argv[1], log, config.frontend, progress=False)
    rotations = for_estimators(rotations, config.frontend)
    for jobs in (2, 1, 2):
        smoother = dataclasses.replace(config.smoother, batch_jobs=jobs)
        t, c = time.perf_counter(), cpu()
        run_estimator("batch", log, rotations, dataclasses.replace(config, smoother=smoother))
        out.setdefault(f"batch_{jobs}_s", []).append(time.perf_counter() - t)
        out.setdefault(f"batch_{jobs}_cpu_s", []).append(cpu() - c)
    print(json.dumps(out))
"""


def _timed(cmd: list[str]) -> dict:
    """Wall time and CPU seconds (user + system, children included) of ``cmd``."""
    before = os.times()
    start = time.perf_counter()
    out = subprocess.run(cmd, check=False, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = os.times()
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {out.stderr.strip()[-500:]}")
    cpu = (after.children_user - before.children_user) + (
        after.children_system - before.children_system
    )
    return {"wall_s": wall, "cpu_s": cpu, "stdout": out.stdout}


def pipeline_rows(duration_s: float, folder: Path, log_path: Path | None = None) -> list[BenchRow]:
    """The whole pipeline against the read+decode floor on one log (module docstring): a
    simulated ``survey`` of ``duration_s``, or the existing ``log_path`` of that length
    (linked into ``folder``, so the frontend cache goes there and the log stays as it is)."""
    log = folder / f"pipeline_{duration_s:.0f}s.mcap"
    if log_path is None:
        _timed([_diacube(), "simulate", "-o", str(log), "--duration", str(duration_s), "--quiet"])
    else:
        log.symlink_to(Path(log_path).resolve())
    load_before = os.getloadavg()[0]
    floor = [_timed([sys.executable, "-c", _READ_DECODE, str(log)])]
    smooth = _timed([_diacube(), "smooth", str(log), "-e", "batch", "-o",
                     str(folder / "est.mcap"), "--quiet"])  # fmt: skip
    floor.append(_timed([sys.executable, "-c", _READ_DECODE, str(log)]))
    load_after = os.getloadavg()[0]
    floor_s = float(np.mean([f["wall_s"] for f in floor]))
    n_frames = int(float(floor[0]["stdout"].split()[1]))
    ratio = smooth["wall_s"] / floor_s
    load = f"load average {load_before:.1f} -> {load_after:.1f} on {os.cpu_count()} cores"
    note = (
        f"{duration_s:.0f} s survey, {n_frames} frames: smooth -e batch {smooth['wall_s']:.1f} s "
        f"wall ({smooth['cpu_s']:.1f} s CPU), read+decode {floor[0]['wall_s']:.1f} / "
        f"{floor[1]['wall_s']:.1f} s wall ({floor[0]['cpu_s']:.1f} s CPU); {load}"
    )
    print(f"stream pipeline: {note}")
    rows = [
        BenchRow("stream", f"pipeline_vs_floor_{duration_s:.0f}s", ratio, "ratio",
                 target=PIPELINE_RATIO_MAX, note=note),
        BenchRow("stream", f"pipeline_vs_floor_cpu_{duration_s:.0f}s",
                 smooth["cpu_s"] / floor[0]["cpu_s"], "ratio",
                 note="CPU seconds of smooth over those of read+decode (load-independent)"),
    ]  # fmt: skip
    frontend = duration_s <= PIPELINE_STAGES_MAX_S
    script = folder / "stages.py"
    script.write_text(_STAGES)
    out = _timed([sys.executable, str(script), str(log), "frontend" if frontend else "cached"])
    stages = json.loads(out["stdout"].strip().splitlines()[-1])
    script.unlink()
    two, one = np.mean(stages["batch_2_s"]), np.mean(stages["batch_1_s"])
    walls, cpus = stages["batch_2_s"], stages["batch_2_cpu_s"]
    note = (
        f"open {stages['open_s']:.1f} s; batch estimator (solve and outputs) with 2 processes "
        f"{walls[0]:.1f} / {walls[1]:.1f} s wall ({cpus[0]:.1f} / {cpus[1]:.1f} s CPU), with 1 "
        f"{one:.1f} s wall ({stages['batch_1_cpu_s'][0]:.1f} s CPU), in the order 2, 1, 2; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    print(f"stream pipeline stages: {note}")
    rows.append(
        BenchRow("stream", f"batch_two_process_speedup_{duration_s:.0f}s", one / two, "ratio",
                 note=note)
    )  # fmt: skip
    if frontend:
        per_frame_ms = 1e3 * stages["frontend_s"] / max(stages["frames"], 1)
        note = (
            f"frontend {stages['frontend_s']:.1f} s ({per_frame_ms:.2f} ms/frame wall, 2 "
            f"processes; CPU per frame: decode {stages['decode_cpu_ms']:.2f} ms, processing "
            f"{stages['process_cpu_ms']:.2f} ms)"
        )
        print(f"stream pipeline stages: {note}")
        rows += [
            BenchRow("stream", f"frontend_wall_ms_per_frame_{duration_s:.0f}s", per_frame_ms,
                     "ms", note=note),
            BenchRow("stream", f"frontend_cpu_ms_per_frame_{duration_s:.0f}s",
                     stages["process_cpu_ms"], "ms",
                     note="processing CPU per frame, decode excluded, summed over workers"),
        ]  # fmt: skip
    for f in folder.iterdir():
        subprocess.run(["rm", "-rf", str(f)], check=True)
    return rows


def _print(rows: list[BenchRow]) -> None:
    for row in rows:
        status = "" if row.passed is None else (" ok" if row.passed else " MISSED")
        target = "" if row.target is None else f" (target {row.comparison} {row.target:g})"
        print(f"stream {row.name:<40} {row.value:10.4g} {row.unit:<5}{target}{status}  {row.note}")


def run(quick: bool = False) -> list[BenchRow]:
    with tempfile.TemporaryDirectory(prefix="bench_stream_") as tmp:
        folder = Path(tmp)
        rows = _render_rows(quick, folder)
        rows += _memory_rows(quick, folder)
        rows += pipeline_rows(PIPELINE_LOGS_S[quick], folder)
    _print(rows)
    return rows


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter logs")
    parser.add_argument("--pipeline", action="store_true", help="only the pipeline vs floor")
    parser.add_argument("--duration", type=float, help="with --pipeline: the log's length, s")
    parser.add_argument("--log", type=Path, help="with --pipeline: an existing log to time")
    args = parser.parse_args()
    if args.pipeline:
        with tempfile.TemporaryDirectory(prefix="bench_stream_") as tmp:
            duration = args.duration or PIPELINE_LOGS_S[args.quick]
            _print(pipeline_rows(duration, Path(tmp), args.log))
    else:
        run(quick=args.quick)
