"""Fixtures shared by the graph tests."""

import pytest

from diacube.estimator_base import prepare_inputs
from diacube.graph.config import SmootherConfig
from diacube.graph.run import build_problem
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations


@pytest.fixture(scope="module")
def problems(request):
    """The 60-s truth-fed survey problem of the module's ``PROBLEM_SEED``, built for one and
    for two batch processes (keyed by ``batch_jobs``)."""
    seed = request.module.PROBLEM_SEED
    log = simulate_log("survey", 60.0, seed, images=False, progress=False)
    inputs, _ = prepare_inputs(log, truth_fed_rotations(log, seed), 10.0)
    return {jobs: build_problem(inputs, SmootherConfig(batch_jobs=jobs))[0] for jobs in (1, 2)}
