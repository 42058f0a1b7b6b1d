"""The segment-wise batch solve (graph/segments.py) equals the in-memory batch: the same
Gauss-Newton step and marginal covariances of one linear system on real GTSAM graphs, and the
same converged solution."""

import dataclasses

import gtsam
import numpy as np
import pytest

from diacube import so3
from diacube.estimator_base import prepare_inputs
from diacube.graph.batch import dead_reckoning, linearize, solve_batch, whole_log
from diacube.graph.config import SmootherConfig
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.marginals import tree_marginals
from diacube.graph.run import build_problem
from diacube.graph.segments import (
    SpilledPreintegrations,
    _Pass,
    _pass,
    segment_problem,
    solve_segmented,
)
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

STEP_TOL = 1e-9
"""Largest difference of the Gauss-Newton step, prior sigmas (both exact; rounding through
differently ordered eliminations)."""
MARGINAL_REL_TOL = 1e-9
"""Covariance entries agree to this fraction of ``sqrt(P_ii P_jj)``."""
SOLUTION_TOL = 1e-7
"""Converged attitudes, drifts and constants of both solvers agree to this many posterior
sigmas, covariances to this fraction of ``sqrt(P_ii P_jj)``."""
WEIGHT_TOL = 1e-7
"""Robust camera weights at both solutions agree to this."""


def _problem(scenario: str, duration_s: float, seed: int):
    log = simulate_log(scenario, duration_s, seed, images=False, progress=False)
    inputs, _ = prepare_inputs(log, truth_fed_rotations(log, seed), 10.0)
    return build_problem(inputs, SmootherConfig())[0]


def _normalised(P_a: np.ndarray, P_b: np.ndarray) -> float:
    d = np.sqrt(np.einsum("kii->ki", P_b))
    return float(np.max(np.abs(P_a - P_b) / (d[:, :, None] * d[:, None, :])))


@pytest.mark.parametrize(("scenario", "segment_s"), [("survey", 15.0), ("stare", 8.0)])
def test_one_pass_equals_the_whole_linear_system(scenario, segment_s):
    """Stare with 8 s segments: a camera reference (held up to 30 s) straddles several seams,
    so the separators carry it past segments where it has no factor of its own."""
    problem = _problem(scenario, 60.0 if scenario == "survey" else 90.0, 3)
    segs = segment_problem(problem, segment_s)
    K, n_c, J = problem.K, problem.layout.dim, problem.n_blocks
    X, C = np.zeros((K, STATE_DIM)), np.zeros((J, n_c))
    R = dead_reckoning(problem, X, C)
    g, weights = linearize(problem, R, X, C)
    ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
    tree = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    delta = tree.optimize()
    keys = [state_key(k) for k in range(K)] + [const_key(j) for j in range(J)]
    dims = dict.fromkeys(keys[:K], STATE_DIM) | dict.fromkeys(keys[K:], n_c)
    marginals = tree_marginals(tree, ordering, dims, set(keys))

    out = _Pass.empty(problem)
    _pass(problem, segs, R, X, C, SpilledPreintegrations(), out)

    assert segs.n >= 4
    if scenario == "stare":
        seams = {state_key(p.k0) for p in segs.parts[1:]}
        carried = [
            key
            for i in range(segs.n - 1)
            for key in segs.separator(i)
            if gtsam.Symbol(key).chr() == ord("x") and key not in seams
        ]
        assert len(carried) > len(set(carried)) > 0
    D = np.array([delta.at(key) for key in keys[:K]])
    DC = np.array([delta.at(key) for key in keys[K:]])
    assert np.max(np.abs(D)) > 0.1
    assert np.max(np.abs(out.D - D)) < STEP_TOL
    assert np.max(np.abs(out.DC - DC)) < STEP_TOL
    assert _normalised(out.P, np.array([marginals[key] for key in keys[:K]])) < MARGINAL_REL_TOL
    assert _normalised(out.P_c, np.array([marginals[key] for key in keys[K:]])) < MARGINAL_REL_TOL
    np.testing.assert_array_equal(out.weights, weights)


def test_segments_cover_every_factor_once():
    problem = _problem("survey", 60.0, 1)
    assert segment_problem(problem, 300.0).n == 1
    segs = segment_problem(problem, 13.0)
    whole = whole_log(problem)
    parts = segs.parts
    assert len(parts) == 5 and parts[0].prior and not any(p.prior for p in parts[1:])
    for name in ("k", "m", "j"):
        lo = [getattr(p, f"{name}0") for p in parts]
        hi = [getattr(p, f"{name}1") for p in parts]
        assert lo[0] == getattr(whole, f"{name}0") and hi[-1] == getattr(whole, f"{name}1")
        assert lo[1:] == hi[:-1]


@pytest.mark.parametrize("max_iterations", [None, 2])
def test_solution_equals_in_memory_batch(max_iterations):
    """Converged, and stopped by ``batch_max_iterations`` (covariances of a last pass at the
    final point, whose step is not applied)."""
    problem = _problem("vehicle", 90.0, 2)
    if max_iterations is not None:
        config = dataclasses.replace(problem.config, batch_max_iterations=max_iterations)
        problem = dataclasses.replace(problem, config=config)
    ref = solve_batch(problem)
    sol = solve_segmented(problem, segment_problem(problem, 20.0))
    assert sol.iterations == ref.iterations == (max_iterations or ref.iterations) > 1
    sigma_x = np.sqrt(np.einsum("kii->ki", ref.P))
    sigma_c = np.sqrt(np.einsum("kii->ki", ref.P_c))
    dtheta = so3.log(np.einsum("kji,kjl->kil", ref.R_nb, sol.R_nb))
    assert np.max(np.abs(dtheta) / sigma_x[:, ATT]) < SOLUTION_TOL
    assert np.max(np.abs(sol.X - ref.X)[:, DRIFT] / sigma_x[:, DRIFT]) < SOLUTION_TOL
    assert np.max(np.abs(sol.c - ref.c) / sigma_c) < SOLUTION_TOL
    assert _normalised(sol.P, ref.P) < SOLUTION_TOL
    assert _normalised(sol.P_c, ref.P_c) < SOLUTION_TOL
    assert np.max(np.abs(sol.camera_weights - ref.camera_weights)) < WEIGHT_TOL
