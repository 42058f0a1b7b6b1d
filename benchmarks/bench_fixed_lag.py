"""Fixed-lag against batch per keyframe, side by side on the same logs, and flat in length.

For ``survey``, ``stare`` and ``vehicle`` at several lengths (truth-fed camera, no images),
one subprocess per log simulates it, then times ``run_fixed_lag`` and ``run_batch`` on it one
after the other (default :class:`~diacube.graph.config.SmootherConfig`). Both the wall time
and the process CPU time are recorded: on a machine shared with other work the CPU time is
the steadier figure, and the ratios are taken on it (the wall-time ratio is in the note).
Rows: fixed-lag over batch per keyframe on each log (target 1.5), and per scenario the
fixed-lag time per keyframe on the longest log over the shortest (target 1.2), and in the
longest log the last fifth over the first fifth after one lag (one run: free of the load
changes between runs). ``quick``: 2 and 6 minutes; else 10, 20, 40 and 60 minutes
(``--minutes`` and ``--scenario`` choose others). ``--baseline PYTHON`` runs every case also
with another interpreter (e.g. another checkout's venv), alternating which goes first, and
adds its fixed-lag CPU time over this one's per log (the speed-up, measured side by side).
"""

import argparse
import json
import subprocess
import sys

from diacube.benchmarks.rows import BenchRow

RATIO_MAX = 1.5
"""Fixed-lag time per keyframe over batch's on the same log (issue target)."""
FLAT_MAX = 1.2
"""Fixed-lag time per keyframe, long log over short log (issue target)."""
SCENARIOS = ("survey", "stare", "vehicle")
LOGS_S = {True: (120.0, 360.0), False: (600.0, 1200.0, 2400.0, 3600.0)}
SEED = 0
TIMEOUT_S = 3600.0

_CASE = """
import json, sys, time
import numpy as np
from diacube.graph import solution
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch, run_fixed_lag
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
scenario, duration, seed = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
log = simulate_log(scenario, duration, seed, images=False, progress=False)
rot = truth_fed_rotations(log, seed)
cfg = SmootherConfig()
marks = []
put = solution.SolutionCollector.put
def timed_put(self, k, *rest):
    put(self, k, *rest)
    newest = int(np.max(k))
    if not marks or newest > marks[-1][0]:
        marks.append((newest, time.process_time()))
solution.SolutionCollector.put = timed_put
wall, cpu = time.perf_counter(), time.process_time()
res = run_fixed_lag(log, rot, cfg)
fl_wall, fl_cpu = time.perf_counter() - wall, time.process_time() - cpu
wall, cpu = time.perf_counter(), time.process_time()
run_batch(log, rot, cfg)
b_wall, b_cpu = time.perf_counter() - wall, time.process_time() - cpu
t_kf = res.keyframes.t_s
kf = np.array([k for k, _ in marks if t_kf[k] >= cfg.fixed_lag_s])
tm = np.array([x for k, x in marks if t_kf[k] >= cfg.fixed_lag_s])
n = max(1, len(kf) // 5)
print(json.dumps({
    "keyframes": len(t_kf), "fl_wall_s": fl_wall, "fl_cpu_s": fl_cpu,
    "batch_wall_s": b_wall, "batch_cpu_s": b_cpu,
    "early_cpu_s_per_kf": (tm[n] - tm[0]) / (kf[n] - kf[0]),
    "late_cpu_s_per_kf": (tm[-1] - tm[-1 - n]) / (kf[-1] - kf[-1 - n]),
}))
"""


def _case(scenario: str, duration_s: float, python: str = sys.executable) -> dict:
    out = subprocess.run(
        [python, "-c", _CASE, scenario, str(duration_s), str(SEED)],
        capture_output=True, text=True, check=True, timeout=TIMEOUT_S,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _cases(scenario: str, duration_s: float, baseline: str | None, first: bool) -> tuple:
    """This interpreter's result and the baseline's (None without), the baseline run
    first when ``first``."""
    if baseline is None:
        return _case(scenario, duration_s), None
    if first:
        b = _case(scenario, duration_s, baseline)
        return _case(scenario, duration_s), b
    r = _case(scenario, duration_s)
    return r, _case(scenario, duration_s, baseline)


def run(
    quick: bool = False,
    scenarios: tuple[str, ...] = SCENARIOS,
    logs_s: tuple[float, ...] | None = None,
    baseline: str | None = None,
) -> list[BenchRow]:
    rows = []
    logs = logs_s or LOGS_S[quick]
    n_case = 0
    for scenario in scenarios:
        per_kf = {}
        for duration in logs:
            r, r_b = _cases(scenario, duration, baseline, first=n_case % 2 == 0)
            n_case += 1
            K = r["keyframes"]
            fl, b = 1e3 * r["fl_cpu_s"] / K, 1e3 * r["batch_cpu_s"] / K
            fl_w, b_w = 1e3 * r["fl_wall_s"] / K, 1e3 * r["batch_wall_s"] / K
            per_kf[duration] = (fl, r)
            print(f"fixed_lag {scenario} {duration:.0f} s, {K} keyframes: fixed-lag {fl:.3f}, "
                  f"batch {b:.3f} ms CPU per keyframe (ratio {fl / b:.2f}); wall {fl_w:.3f} vs "
                  f"{b_w:.3f} ms (ratio {fl_w / b_w:.2f})")  # fmt: skip
            rows.append(BenchRow("fixed_lag", f"over_batch_{scenario}_{duration:.0f}s", fl / b,
                                 "ratio", target=RATIO_MAX,
                                 note=f"CPU {fl:.3f} vs {b:.3f} ms per keyframe, {K} keyframes; "
                                      f"wall ratio {fl_w / b_w:.2f}"))  # fmt: skip
            if r_b is not None:
                fl_b, b_b = 1e3 * r_b["fl_cpu_s"] / K, 1e3 * r_b["batch_cpu_s"] / K
                print(f"fixed_lag {scenario} {duration:.0f} s baseline: fixed-lag {fl_b:.3f}, "
                      f"batch {b_b:.3f} ms CPU per keyframe (ratio {fl_b / b_b:.2f})")  # fmt: skip
                rows.append(BenchRow("fixed_lag", f"baseline_over_this_{scenario}_{duration:.0f}s",
                                     fl_b / fl, "ratio",
                                     note=f"fixed-lag CPU per keyframe, baseline {fl_b:.3f} vs "
                                          f"{fl:.3f} ms; baseline over its batch {fl_b / b_b:.2f}"))  # fmt: skip
        short, long = logs[0], logs[-1]
        (fl_s, _), (fl_l, r_l) = per_kf[short], per_kf[long]
        rows.append(BenchRow("fixed_lag", f"per_keyframe_{long:.0f}s_over_{short:.0f}s_{scenario}",
                             fl_l / fl_s, "ratio", target=FLAT_MAX,
                             note=f"CPU {fl_l:.3f} vs {fl_s:.3f} ms per keyframe, separate runs"))  # fmt: skip
        early, late = r_l["early_cpu_s_per_kf"], r_l["late_cpu_s_per_kf"]
        rows.append(BenchRow("fixed_lag", f"last_over_first_fifth_{long:.0f}s_{scenario}",
                             late / early, "ratio", target=FLAT_MAX,
                             note=f"one run: first fifth {1e3 * early:.3f}, last {1e3 * late:.3f} ms CPU per "
                                  "keyframe after one lag"))  # fmt: skip
    for row in rows:
        status = "" if row.passed is None else (" ok" if row.passed else " MISSED")
        target = "" if row.target is None else f" (target <= {row.target:g})"
        print(f"fixed_lag {row.name:<44} {row.value:8.3f} {row.unit}{target}{status}  {row.note}")
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 and 6 minute logs")
    parser.add_argument("--scenario", action="append", choices=SCENARIOS, help="repeatable")
    parser.add_argument("--minutes", type=float, nargs="+", help="log lengths, minutes")
    parser.add_argument("--baseline", help="another Python interpreter to run every case with")
    args = parser.parse_args()
    run(
        quick=args.quick,
        scenarios=tuple(args.scenario or SCENARIOS),
        logs_s=tuple(60.0 * m for m in args.minutes) if args.minutes else None,
        baseline=args.baseline,
    )
