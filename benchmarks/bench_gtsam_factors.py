"""Cost of the nonlinear GTSAM graph of a log segment (docs/gtsam_factors.md, measured).

For each segment length: build time of :func:`diacube.factors.gtsam_segment`, keyframes,
variables and factors, time of ``graph.linearize`` on Python-owned Values, GTSAM's
``LevenbergMarquardtOptimizer`` (multifrontal QR) to convergence with its iterations,
:class:`diacube.factors.gtsam_builder.DenseMarginals`, and the batch smoother on the same
log side by side. Survey scenario, seed 0, truth-fed camera rotations.

    python -m diacube.benchmarks.bench_gtsam_factors 30 60 120
"""

import sys
import time

import gtsam

from diacube.factors import GtsamGraphConfig, gtsam_segment
from diacube.factors.gtsam_builder import DenseMarginals
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations


def lm_params() -> gtsam.LevenbergMarquardtParams:
    """LM with QR elimination (Cholesky fails on these graphs) and tight tolerances."""
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_QR")
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-10)
    return params


def measure(duration_s: float) -> dict[str, float]:
    """One segment length: sizes and times, s."""
    log = simulate_log("survey", duration_s, 0, images=False, progress=False)
    rot = truth_fed_rotations(log, 0)
    t = time.perf_counter()
    seg = gtsam_segment(log, rot, GtsamGraphConfig())
    out = {"duration_s": duration_s, "build_s": time.perf_counter() - t}
    out.update(keyframes=seg.K, variables=seg.values.size(), factors=seg.graph.size())
    t = time.perf_counter()
    seg.graph.linearize(seg.values)
    out["linearize_s"] = time.perf_counter() - t
    t = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(seg.graph, seg.values, lm_params())
    est = opt.optimize()
    out["lm_s"] = time.perf_counter() - t
    out["lm_iterations"] = opt.iterations()
    if duration_s <= 120.0:
        t = time.perf_counter()
        DenseMarginals(seg.graph, est)
        out["marginals_s"] = time.perf_counter() - t
    t = time.perf_counter()
    run_batch(log, rot, SmootherConfig())
    out["batch_s"] = time.perf_counter() - t
    return out


def main(argv: list[str]) -> None:
    for arg in argv or ["30", "60", "120"]:
        row = measure(float(arg))
        print(
            " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items())
        )
        sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1:])
