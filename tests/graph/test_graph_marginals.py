"""The batch smoother's marginals from one top-down pass over the Bayes tree equal GTSAM's
own ``marginalFactor`` on a real linearised smoothing problem."""

import gtsam
import numpy as np

from diacube.estimator_base import prepare_inputs
from diacube.graph.batch import dead_reckoning, linearize, marginal_covariances
from diacube.graph.config import SmootherConfig
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import STATE_DIM
from diacube.graph.marginals import tree_marginals
from diacube.graph.run import build_problem
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

MARGINAL_REL_TOL = 1e-8
"""Covariance entries agree to this fraction of ``sqrt(P_ii P_jj)`` (both are exact; they
differ by rounding through differently ordered eliminations)."""


def test_tree_marginals_equal_gtsam_marginal_factor():
    log = simulate_log("survey", 30.0, 4, images=False, progress=False)
    rot = truth_fed_rotations(log, 0)
    inputs, _ = prepare_inputs(log, rot, 10.0)
    problem, _, _ = build_problem(inputs, SmootherConfig(const_block_s=5.0))
    K, n_c, J = problem.K, problem.layout.dim, problem.n_blocks
    X, C = np.zeros((K, STATE_DIM)), np.zeros((J, n_c))
    g, _ = linearize(problem, dead_reckoning(problem, X, C), X, C)
    ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
    tree = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    keys = [state_key(k) for k in range(K)] + [const_key(j) for j in range(J)]
    dims = {key: STATE_DIM for key in keys[:K]} | {key: n_c for key in keys[K:]}
    assert J > 2 and len(rot) > 100
    ours = tree_marginals(tree, ordering, dims, set(keys))
    for group in (keys[:K], keys[K:]):
        theirs = marginal_covariances(tree, group)
        mine = np.array([ours[key] for key in group])
        d = np.sqrt(np.einsum("kii->ki", theirs))
        scale = d[:, :, None] * d[:, None, :]
        assert np.max(np.abs(mine - theirs) / scale) < MARGINAL_REL_TOL
