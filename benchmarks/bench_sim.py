"""Simulator speed and log size: 1-hour ``survey`` without images, with images (extrapolated).

Measured in one process on the same scenario and seed:

- ``simulate_log`` wall time for 1 h of ``survey`` without images (target < 60 s), split into
  the truth integration and the whole call;
- ``simulate_log`` with images over a shorter log (rendering is linear in the frame count,
  so the time per hour is extrapolated; the note says from how long);
- file size per hour written with ``diacube.logs.writer.write_log``: without images from the
  full hour, with images extrapolated from the shorter log;
- accuracy: re-integrating the true rates sample by sample (docs/design.md §2 kinematics) vs the
  truth attitude at the end of the hour (target 1e-9 rad; full mode only).
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from diacube import so3
from diacube.benchmarks.rows import BenchRow
from diacube.frames import earth_rate_n, matrix_from_ypr
from diacube.logs.writer import write_log
from diacube.sim.scenarios import get_scenario
from diacube.sim.simulate import simulate_log
from diacube.sim.truth import integrate_truth
from diacube.units import DEG, HOUR

SIM_1H_NO_IMAGES_TARGET_S = 60.0
"""Target: simulating one hour without images takes < 60 s."""
TRUTH_CONSISTENCY_TARGET_RAD = 1e-9
"""Integrated true rates vs truth attitude after one hour."""
SCENARIO = "survey"
SEED = 0
IMAGES_LOG_S = {True: 30.0, False: 300.0}
"""Length of the log timed with images (quick, full), extrapolated to one hour."""
MIB = 1024.0 * 1024.0


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _file_mib(log, folder: Path, name: str) -> tuple[float, float]:
    path = folder / name
    _, write_s = _timed(lambda: write_log(path, log))
    size = path.stat().st_size / MIB
    path.unlink()
    return size, write_s


def _consistency_rad(log) -> float:
    """Sample-by-sample integration of the true rates vs the truth's last attitude."""
    truth = log.truth
    dt = 1.0 / log.sensors.primary.rate_hz
    E_T = so3.exp(-earth_rate_n(log.sensors.latitude_deg * DEG) * dt)
    R = truth.R_nb[0]
    for D in so3.exp(truth.omega_b_radps[:-1] * dt):
        R = E_T @ R @ D
    M = R.T @ truth.R_nb[-1]
    return float(np.linalg.norm([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]]) / 2)


def run(quick: bool = False) -> list[BenchRow]:
    rows: list[BenchRow] = []
    scenario = get_scenario(SCENARIO)
    R0 = matrix_from_ypr(np.asarray(scenario.initial_ypr_deg) * DEG)
    omega_ie = earth_rate_n(45.0 * DEG)
    _, truth_s = _timed(lambda: integrate_truth(scenario.profile, R0, omega_ie, 200.0, 720_000))
    rows.append(
        BenchRow("sim", "truth_1h_survey_s", truth_s, "s", note="200 Hz out, 1 kHz sub-steps")
    )
    log, sim_s = _timed(lambda: simulate_log(SCENARIO, HOUR, SEED, images=False, progress=False))
    rows.append(
        BenchRow(
            "sim",
            "simulate_1h_no_images_s",
            sim_s,
            "s",
            target=SIM_1H_NO_IMAGES_TARGET_S,
            note=f"{SCENARIO}, seed {SEED}: truth, primaries, secondary (200 Hz)",
        )
    )
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
        folder = Path(tmp)
        size, write_s = _file_mib(log, folder, "no_images.mcap")
        rows.append(BenchRow("sim", "file_size_1h_no_images", size, "MiB", kind="memory"))
        rows.append(BenchRow("sim", "write_1h_no_images_s", write_s, "s", note="write_log"))
        if not quick:
            rows.append(
                BenchRow(
                    "sim",
                    "truth_consistency_1h_rad",
                    _consistency_rad(log),
                    "rad",
                    kind="accuracy",
                    target=TRUTH_CONSISTENCY_TARGET_RAD,
                    note="sample-by-sample re-integration of the true rates, 720,000 steps",
                )
            )
        del log

        short_s = IMAGES_LOG_S[quick]
        scale = HOUR / short_s
        simulate_log(SCENARIO, 1.0, SEED, images=True, progress=False)  # panorama cache
        img_log, img_s = _timed(
            lambda: simulate_log(SCENARIO, short_s, SEED, images=True, progress=False)
        )
        n_frames = len(img_log.camera.t_s)
        note = f"timed on {short_s:.0f} s ({n_frames} frames), extrapolated x{scale:.0f}"
        rows.append(BenchRow("sim", "simulate_1h_with_images_s", img_s * scale, "s", note=note))
        rows.append(
            BenchRow(
                "sim", "render_per_frame_ms", 1e3 * img_s / n_frames, "ms", note="640x480 JPEG"
            )
        )
        size, _ = _file_mib(img_log, folder, "images.mcap")
        rows.append(
            BenchRow("sim", "file_size_1h_with_images", size * scale, "MiB", "memory", note=note)
        )
    for row in rows:
        status = "" if row.passed is None else (" ok" if row.passed else " MISSED")
        target = "" if row.target is None else f" (target {row.comparison} {row.target:g})"
        print(f"sim  {row.name:<28} {row.value:12.4g} {row.unit:<4}{target}{status}  {row.note}")
    return rows
