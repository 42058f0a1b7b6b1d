"""EKF family (patent fig. 4-6 and the reference estimators): runtime per hour and accuracy.

Measured in one process on the same simulated ``survey`` logs (no images, truth-fed camera
rotations from :func:`diacube.testing.truth_fed_rotations`):

- speed: wall-clock and CPU time of every filter-family estimator on a 10-min log
  (quick: 2 min), scaled to one hour of log (s per hour) — 200 Hz gyros, 10 Hz loop and camera;
- accuracy: final scale-factor error (max over axes, ppm), final drift error (max over axes,
  deg/h), attitude error RMS over the log (deg) and the fraction of (keyframe, axis) errors
  of s, b_g and attitude within 3 sigma, over several seeds (quick: one).
"""

import time

import numpy as np

from diacube import so3
from diacube.app.config import RunConfig
from diacube.app.registry import ESTIMATORS, get_estimator
from diacube.benchmarks.rows import BenchRow
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_attitude_at, truth_fed_rotations
from diacube.units import DEG, DPH, HOUR, PPM

SCENARIO = "survey"
LOG_S = {True: 120.0, False: 600.0}
"""Log length (quick, full)."""
SEEDS = {True: (0,), False: (0, 1, 2)}
EKF_RUNTIME_PER_HOUR_TARGET_S = 30.0
"""The fig. 4 EKF runs one hour of 200 Hz log in at most 30 s of CPU (a 10-min log in 5 s);
held on the process CPU time, which a loaded machine inflates less than the wall clock."""
FULL_SCALE_TARGET_PPM = 150.0
"""Full estimators: final scale-factor error after 10 min of survey (prior 5000 ppm)."""
FULL_DRIFT_TARGET_DPH = 2.0
"""Full estimators: final drift error after 10 min of survey (prior 20 deg/h)."""
CONSISTENCY_TARGET = 0.99
"""Fraction of errors within 3 sigma, at least."""
FULL = ("ekf", "ekf-fig5", "ekf-fig6")
FILTERS = tuple(n for n, e in ESTIMATORS.items() if e.target.startswith("diacube.ekf."))


def _accuracy(log, result) -> dict[str, float]:
    k = result.keyframes
    truth = log.truth.errors
    ds = truth.scale_factor_ppm * PPM - k.s
    db = truth.drift_dph * DPH - k.b_g_radps
    att = so3.log(np.einsum("kji,kjl->kil", k.R_nb, truth_attitude_at(log, k.t_s)))
    inside = [
        np.abs(e) <= 3.0 * np.sqrt(np.einsum("kii->ki", P))
        for e, P in ((ds, k.P_s), (db, k.P_bg), (att, k.P_att_rad2))
    ]
    return {
        "scale_ppm": float(np.abs(ds[-1]).max() / PPM),
        "drift_dph": float(np.abs(db[-1]).max() / DPH),
        "att_rms_deg": float(np.sqrt(np.mean(att**2)) / DEG),
        "within_3sigma": float(np.mean(np.concatenate([i.ravel() for i in inside]))),
    }


def run(quick: bool = False) -> list[BenchRow]:
    duration = LOG_S[quick]
    speed: list[BenchRow] = []
    accuracy: dict[str, list[dict[str, float]]] = {name: [] for name in FILTERS}
    for i, seed in enumerate(SEEDS[quick]):
        log = simulate_log(SCENARIO, duration, seed, images=False, progress=False)
        rotations = truth_fed_rotations(log, seed)
        for name in FILTERS:
            wall0, cpu0 = time.perf_counter(), time.process_time()
            result = get_estimator(name)(log, rotations, RunConfig())
            wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
            accuracy[name].append(_accuracy(log, result))
            if i == 0:
                per_hour = HOUR / duration
                target = EKF_RUNTIME_PER_HOUR_TARGET_S if name == "ekf" else None
                note = f"{SCENARIO} {duration:.0f} s, seed {seed}, scaled to 1 h"
                speed.append(
                    BenchRow(
                        "ekf",
                        f"{name}_runtime_per_hour_s",
                        wall * per_hour,
                        "s",
                        "speed",
                        None,
                        "<=",
                        note + " (wall clock, load dependent)",
                    )
                )
                speed.append(
                    BenchRow(
                        "ekf",
                        f"{name}_cpu_per_hour_s",
                        cpu * per_hour,
                        "s",
                        "speed",
                        target,
                        "<=",
                        note + " (process CPU time)",
                    )
                )
    rows = list(speed)
    for name, runs in accuracy.items():
        note = f"{SCENARIO} {duration:.0f} s, worst of seeds {SEEDS[quick]}"
        worst = {
            key: max(r[key] for r in runs) for key in ("scale_ppm", "drift_dph", "att_rms_deg")
        }
        consistency = min(r["within_3sigma"] for r in runs)
        full = name in FULL and not quick
        rows += [
            BenchRow(
                "ekf",
                f"{name}_final_scale_error_ppm",
                worst["scale_ppm"],
                "ppm",
                "accuracy",
                FULL_SCALE_TARGET_PPM if full else None,
                "<=",
                note,
            ),
            BenchRow(
                "ekf",
                f"{name}_final_drift_error_dph",
                worst["drift_dph"],
                "deg/h",
                "accuracy",
                FULL_DRIFT_TARGET_DPH if full else None,
                "<=",
                note,
            ),
            BenchRow(
                "ekf",
                f"{name}_attitude_rms_deg",
                worst["att_rms_deg"],
                "deg",
                "accuracy",
                None,
                "<=",
                note,
            ),
            BenchRow(
                "ekf",
                f"{name}_within_3sigma",
                consistency,
                "ratio",
                "accuracy",
                CONSISTENCY_TARGET,
                ">=",
                note + " (s, b_g, attitude)",
            ),
        ]
    for row in rows:
        print(f"{row.name:40s} {row.value:12.4g} {row.unit:6s} target {row.target} {row.note}")
    return rows
