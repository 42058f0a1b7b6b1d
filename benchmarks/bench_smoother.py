"""Smoother speed, scaling and memory, measured side by side.

Rows: batch time ratio for a log twice as long (target <= 2.3), 1-h batch and iSAM2 times
(targets 60 s / 120 s), fixed-lag peak RSS for 10 vs 40 min (target within 20 %, measured in
subprocesses), and a Python ``CustomFactor`` inside GTSAM's Gauss-Newton vs our
built-in-JacobianFactor loop on the same chain (docs/design.md §5). ``quick`` shortens every log.
"""

import json
import subprocess
import sys
import time

import gtsam
import numpy as np

from diacube.benchmarks.rows import BenchRow

SCALING_RATIO_MAX = 2.3
BATCH_1H_MAX_S = 60.0
ISAM2_1H_MAX_S = 120.0
FIXED_LAG_MEMORY_RATIO_MAX = 1.2
FIXED_LAG_SHORT_S = 600.0
FIXED_LAG_LONG_S = 2400.0

_CHILD = """
import gc, json, os, sys, threading, time
import numpy as np
from diacube.graph.config import SmootherConfig
from diacube.estimator_base import prepare_inputs
from diacube.graph.run import build_problem, run_batch, run_isam2, run_fixed_lag
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
name, duration = sys.argv[1], float(sys.argv[2])
log = simulate_log("survey", duration, 0, images=False, progress=False)
rot = truth_fed_rotations(log, 0)
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
gc.collect()
base = rss()
peak = [base]
done = threading.Event()
def sample():
    while not done.wait(0.02):
        peak[0] = max(peak[0], rss())
threading.Thread(target=sample, daemon=True).start()
def problem_of(cfg):
    return build_problem(prepare_inputs(log, rot, cfg.unknown_attitude_sigma_deg)[0], cfg)[0]
def arrays(obj):
    return sum(v.nbytes for v in vars(obj).values() if isinstance(v, np.ndarray))
if name == "fixed-lag-window":
    # the smoother's own memory: sampled during solve_fixed_lag only, after the inputs are
    # built, minus the per-keyframe estimates it hands back (O(log length) by definition)
    from diacube.graph.fixed_lag import solve_fixed_lag
    problem = problem_of(SmootherConfig())
    gc.collect()
    base = peak[0] = rss()
    t = time.perf_counter()
    sol = solve_fixed_lag(problem)
    dt = time.perf_counter() - t
    done.set()
    peak = max(peak[0], rss())
    out = arrays(sol) + arrays(sol.causal)
    print(json.dumps({"time_s": dt, "peak_mib": peak / 2**20, "base_mib": base / 2**20,
                      "output_mib": out / 2**20, "input_repr_mib": 0.0,
                      "keyframes": len(sol.X)}))
    sys.exit(0)
t = time.perf_counter()
run = {"batch": run_batch, "isam2": run_isam2, "fixed-lag": run_fixed_lag}[name]
res = run(log, rot, SmootherConfig())
dt = time.perf_counter() - t
done.set()
peak = max(peak[0], rss())
out = arrays(res) + arrays(res.keyframes) + (arrays(res.causal) if res.causal else 0)
inp = arrays(problem_of(SmootherConfig()).intervals)
print(json.dumps({"time_s": dt, "peak_mib": peak / 2**20, "base_mib": base / 2**20,
                  "output_mib": out / 2**20, "input_repr_mib": inp / 2**20,
                  "keyframes": len(res.keyframes.t_s)}))
"""


def _child(name: str, duration_s: float) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, name, str(duration_s)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _custom_vs_builtin(n: int) -> tuple[float, float]:
    """Chain of n vector between-factors: CustomFactor in GaussNewton vs our own linear solve."""
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)

    def err(this, values, jac):
        a, b = values.atVector(this.keys()[0]), values.atVector(this.keys()[1])
        if jac is not None:
            jac[0], jac[1] = -np.eye(3), np.eye(3)
        return b - a - 1.0

    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    g.add(gtsam.PriorFactorVector(0, np.zeros(3), noise))
    v.insert(0, np.zeros(3))
    for k in range(n - 1):
        g.add(gtsam.CustomFactor(noise, [k, k + 1], err))
        v.insert(k + 1, np.zeros(3))
    t = time.perf_counter()
    params = gtsam.GaussNewtonParams()
    params.setMaxIterations(2)
    gtsam.GaussNewtonOptimizer(g, v, params).optimize()
    t_custom = time.perf_counter() - t
    t = time.perf_counter()
    unit = gtsam.noiseModel.Unit.Create(3)
    lg = gtsam.GaussianFactorGraph()
    lg.add(gtsam.JacobianFactor(0, np.eye(3) * 10, np.zeros(3), unit))
    for _ in range(2):
        for k in range(n - 1):
            lg.add(
                gtsam.JacobianFactor(
                    k, -np.eye(3) * 10, k + 1, np.eye(3) * 10, np.full(3, 10.0), unit
                )
            )
        lg.optimize()
    return t_custom, time.perf_counter() - t


def run(quick: bool = False) -> list[BenchRow]:
    rows = []
    short = 120.0 if quick else 600.0
    a, b = _child("batch", short), _child("batch", 2 * short)
    ratio = b["time_s"] / a["time_s"]
    print(
        f"batch {short:.0f} s log: {a['time_s']:.2f} s, {2 * short:.0f} s log: {b['time_s']:.2f} s"
    )
    rows.append(BenchRow("smoother", "batch_scaling_ratio", ratio, "ratio", "speed",
                         SCALING_RATIO_MAX, note=f"{short:.0f} s vs {2 * short:.0f} s survey"))  # fmt: skip
    hour = 600.0 if quick else 3600.0
    for name, target in (("batch", BATCH_1H_MAX_S), ("isam2", ISAM2_1H_MAX_S)):
        r = _child(name, hour)
        print(f"{name} {hour:.0f} s log ({r['keyframes']} keyframes): {r['time_s']:.1f} s")
        rows.append(BenchRow("smoother", f"{name}_{hour:.0f}s_log_s", r["time_s"], "s", "speed",
                             target if not quick else None, note="survey, 10 Hz camera"))  # fmt: skip
    m_short, m_long = (120.0, 480.0) if quick else (FIXED_LAG_SHORT_S, FIXED_LAG_LONG_S)
    ma, mb = _child("fixed-lag-window", m_short), _child("fixed-lag-window", m_long)
    work = [m["peak_mib"] - m["base_mib"] - m["output_mib"] - m["input_repr_mib"] for m in (ma, mb)]
    total = [m["peak_mib"] - m["base_mib"] for m in (ma, mb)]
    print(f"fixed-lag peak RSS over baseline {total[0]:.1f} / {total[1]:.1f} MiB (incl. outputs)")
    print(
        f"fixed-lag working memory {m_short:.0f} s: {work[0]:.1f} MiB, {m_long:.0f} s: {work[1]:.1f} MiB"
    )
    rows.append(BenchRow("smoother", "fixed_lag_memory_ratio", work[1] / max(work[0], 1e-3), "ratio",
                         "memory", FIXED_LAG_MEMORY_RATIO_MAX,
                         note="peak RSS sampled during solve_fixed_lag over the baseline after the inputs "
                         "are built, minus the per-keyframe estimates returned (O(log length))"))  # fmt: skip
    n = 1000 if quick else 4000
    t_custom, t_ours = _custom_vs_builtin(n)
    print(
        f"{n}-step chain: CustomFactor+GaussNewton {t_custom:.2f} s, built-in linear loop {t_ours:.2f} s"
    )
    rows.append(BenchRow("smoother", f"customfactor_chain_{n}_s", t_custom, "s", "speed"))
    rows.append(BenchRow("smoother", f"builtin_chain_{n}_s", t_ours, "s", "speed"))
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
