"""Hours-long logs: memory against log length, the whole pipeline against read + decode,
and parallel rendering, measured side by side (fixed-lag against batch per keyframe:
:mod:`diacube.benchmarks.bench_fixed_lag`).

- memory: peak RSS of ``diacube smooth -e batch`` (frontend included, cold cache) on
  simulated ``survey`` logs with images of several lengths, sampled every 0.1 s from
  ``/proc`` over the command's process and over its whole process tree (the frontend's
  workers included; shared pages are counted once per process there). The slope in MiB per
  hour is fitted by least squares; the 4-hour and 30-minute figures are extrapolated from it
  when the logs timed are shorter (the row's note says so);
- pipeline: the same ``smooth`` run's wall time over the time to only read and decode the
  log's frames in one process (``open_log`` + ``cv2.imdecode``), run just before it;
- render: camera frames per second with 1 and 2 render processes on the same frames, and
  one hour with images extrapolated (the gyro/truth simulation of an hour is timed too).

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


def run(quick: bool = False) -> list[BenchRow]:
    with tempfile.TemporaryDirectory(prefix="bench_stream_") as tmp:
        folder = Path(tmp)
        rows = _render_rows(quick, folder)
        rows += _memory_rows(quick, folder)
    for row in rows:
        status = "" if row.passed is None else (" ok" if row.passed else " MISSED")
        target = "" if row.target is None else f" (target {row.comparison} {row.target:g})"
        print(f"stream {row.name:<40} {row.value:10.4g} {row.unit:<5}{target}{status}  {row.note}")
    return rows


if __name__ == "__main__":
    run(quick="--quick" in sys.argv)
