"""Smoother speed, scaling and memory, measured side by side.

Rows: batch time ratio for a log twice as long (target <= 2.3), 1-h batch and iSAM2 times
(targets 60 s / 120 s), iSAM2 scaling (below), fixed-lag peak RSS for 10 vs 40 min (target
within 20 %, measured in subprocesses), and a Python ``CustomFactor`` inside GTSAM's
Gauss-Newton vs our built-in-JacobianFactor loop on the same chain (docs/design.md §5).
``quick`` shortens every log.

iSAM2 scaling: survey and stare, truth-fed, at :data:`ISAM2_LOGS_S` (one subprocess per log,
iSAM2 then batch on the same log, process CPU time): iSAM2 CPU per keyframe over batch's,
the time per update while keyframes are added (updates after the first tenth, before the
final passes) on the longest log over the shortest (target :data:`ISAM2_FLAT_MAX`), and the
whole run per keyframe likewise. GTSAM's own update on a plain chain of vector factors
(:func:`_gtsam_chain_update_ms`) is timed beside it: its cost grows with the number of
cliques (docs/design.md §5), a floor under the flatness of any iSAM2 here.
"""

import argparse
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
ISAM2_FLAT_MAX = 1.2
"""iSAM2 time per update (and per keyframe), longest log over shortest (issue target)."""
ISAM2_SCENARIOS = ("survey", "stare")
ISAM2_LOGS_S = {True: (120.0, 480.0), False: (600.0, 1200.0, 2400.0)}
CHAIN_VARIABLES = {True: (2000, 8000), False: (5000, 35000)}

_ISAM2_CASE = """
import json, sys, time
import numpy as np
from diacube.graph import isam
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch, run_isam2
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
scenario, duration = sys.argv[1], float(sys.argv[2])
log = simulate_log(scenario, duration, 0, images=False, progress=False)
rot = truth_fed_rotations(log, 0)
marks = []
update = isam.Isam2Graph.update
def timed_update(self, g, values, k, remove):
    out = update(self, g, values, k, remove)
    marks.append((k, time.process_time()))
    return out
isam.Isam2Graph.update = timed_update
cfg = SmootherConfig()
t0 = time.process_time()
res = run_isam2(log, rot, cfg)
t1 = time.process_time()
run_batch(log, rot, cfg)
t2 = time.process_time()
K = len(res.keyframes.t_s)
k, t = np.array(marks).T
run_end = int(np.flatnonzero(k == K - 1)[0])
start = run_end // 10
print(json.dumps({
    "keyframes": K, "isam2_cpu_s": t1 - t0, "batch_cpu_s": t2 - t1,
    "per_update_ms": 1e3 * (t[run_end] - t[start]) / (run_end - start),
    "final_cpu_s": t1 - t[run_end],
}))
"""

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
    from diacube.graph.batch import release_freed_memory
    problem = problem_of(SmootherConfig())
    gc.collect()
    release_freed_memory()  # else the outputs reuse heap the build freed: a negative figure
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


def _run_script(script: str, *args: str) -> dict:
    """The JSON line a fresh interpreter running ``script`` with ``args`` prints last."""
    out = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _child(name: str, duration_s: float) -> dict:
    return _run_script(_CHILD, name, str(duration_s))


def _isam2_case(scenario: str, duration_s: float) -> dict:
    return _run_script(_ISAM2_CASE, scenario, str(duration_s))


def _gtsam_chain_update_ms(n: int, updates: int = 300) -> float:
    """CPU ms of one ``gtsam.ISAM2`` update adding 10 links to a chain of ``n`` 6-vectors
    (relinearisation off, as here): GTSAM 4.3.0 frees the re-eliminated top of the Bayes
    tree breadth-first through every clique below it, so this grows with ``n``."""
    params = gtsam.ISAM2Params()
    params.enableRelinearization = False
    isam = gtsam.ISAM2(params)
    unit = gtsam.noiseModel.Unit.Create(6)
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(gtsam.PriorFactorVector(0, np.zeros(6), unit))
    v.insert(0, np.zeros(6))
    for k in range(1, n):
        g.add(gtsam.BetweenFactorVector(k - 1, k, np.zeros(6), unit))
        v.insert(k, np.zeros(6))
    isam.update(g, v)
    k = n
    t = time.process_time()
    for _ in range(updates):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for _ in range(10):
            g.add(gtsam.BetweenFactorVector(k - 1, k, np.zeros(6), unit))
            v.insert(k, np.zeros(6))
            k += 1
        isam.update(g, v)
    return 1e3 * (time.process_time() - t) / updates


def isam2_scaling(quick: bool) -> list[BenchRow]:
    """iSAM2 per keyframe and per update against log length, beside batch (module doc)."""
    rows = []
    logs = ISAM2_LOGS_S[quick]
    for scenario in ISAM2_SCENARIOS:
        res = {}
        for duration in logs:
            r = res[duration] = _isam2_case(scenario, duration)
            K = r["keyframes"]
            i_kf, b_kf = 1e3 * r["isam2_cpu_s"] / K, 1e3 * r["batch_cpu_s"] / K
            print(f"isam2 {scenario} {duration:.0f} s, {K} keyframes: {i_kf:.3f} ms CPU per "
                  f"keyframe (batch {b_kf:.3f}, ratio {i_kf / b_kf:.2f}); "
                  f"{r['per_update_ms']:.2f} ms per update, final passes {r['final_cpu_s']:.1f} s")  # fmt: skip
            rows.append(BenchRow("smoother", f"isam2_over_batch_{scenario}_{duration:.0f}s",
                                 i_kf / b_kf, "ratio",
                                 note=f"CPU {i_kf:.3f} vs {b_kf:.3f} ms per keyframe"))  # fmt: skip
        short, long = res[logs[0]], res[logs[-1]]
        span = f"{logs[-1]:.0f}s_over_{logs[0]:.0f}s_{scenario}"
        per_kf = [1e3 * r["isam2_cpu_s"] / r["keyframes"] for r in (short, long)]
        rows.append(BenchRow("smoother", f"isam2_per_update_{span}",
                             long["per_update_ms"] / short["per_update_ms"], "ratio",
                             target=ISAM2_FLAT_MAX,
                             note=f"{long['per_update_ms']:.2f} vs {short['per_update_ms']:.2f} "
                                  "ms CPU per update while adding keyframes, separate runs"))  # fmt: skip
        rows.append(BenchRow("smoother", f"isam2_per_keyframe_{span}", per_kf[1] / per_kf[0],
                             "ratio", target=ISAM2_FLAT_MAX,
                             note=f"{per_kf[1]:.3f} vs {per_kf[0]:.3f} ms CPU per keyframe, "
                                  "whole run with final passes and covariances"))  # fmt: skip
    n_short, n_long = CHAIN_VARIABLES[quick]
    chain = [_gtsam_chain_update_ms(n) for n in (n_short, n_long)]
    print(
        f"gtsam ISAM2 update on a chain of {n_short} / {n_long} variables: "
        f"{chain[0]:.2f} / {chain[1]:.2f} ms"
    )
    rows.append(BenchRow("smoother", f"gtsam_chain_update_{n_long}_over_{n_short}",
                         chain[1] / chain[0], "ratio",
                         note=f"{chain[1]:.2f} vs {chain[0]:.2f} ms CPU per update: "
                              "GTSAM's own floor"))  # fmt: skip
    return rows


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
    rows.extend(isam2_scaling(quick))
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


def _print(rows: list[BenchRow]) -> None:
    for row in rows:
        status = "" if row.passed is None else (" ok" if row.passed else " MISSED")
        target = "" if row.target is None else f" (target <= {row.target:g})"
        print(f"smoother {row.name:<44} {row.value:9.3f} {row.unit}{target}{status}  {row.note}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short logs (2-8 min)")
    parser.add_argument(
        "--isam2-only", action="store_true", help="only the iSAM2 scaling rows (module doc)"
    )
    args = parser.parse_args()
    _print(isam2_scaling(args.quick) if args.isam2_only else run(quick=args.quick))
