"""Full-rate corrected rates with constants that change along the log (a fixed-lag solution
keeps each keyframe's constants as they were when it left the window): every sample is
corrected with its own keyframe interval's constants, whatever the block size."""

import numpy as np
import pytest

from diacube.estimator_base import prepare_inputs
from diacube.factors.gyro import correction_matrix
from diacube.graph import outputs
from diacube.graph.config import SmootherConfig
from diacube.graph.outputs import full_rate, keyframe_states
from diacube.graph.run import BatchSmoother, build_problem
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

SEED = 7
DURATION_S = 60.0
RAMP_PPM = 5000.0
"""Scale factor added linearly from the first to the last keyframe: one interval's
constants used for a whole block then move the rates by up to about 1e-3 relative."""
RATE_TOL_RADPS = 1e-15
"""Einsum against matmul of the same 3x3 products, rates below 1 rad/s."""
ROTATION_TOL = 1e-12
"""Attitude matrix entries integrated from the same rates in other blocks."""


@pytest.fixture(scope="module")
def ramped():
    log = simulate_log("survey", DURATION_S, SEED, images=False, progress=False)
    inputs, _ = prepare_inputs(log, truth_fed_rotations(log, SEED), 10.0)
    problem = build_problem(inputs, SmootherConfig())[0]
    sol = BatchSmoother().solve_problem(problem)
    C = np.array(sol.c)
    C[:, problem.layout.s] += np.linspace(0.0, RAMP_PPM * 1e-6, len(C))[:, None]
    states = keyframe_states(problem, sol.R_nb, sol.X, sol.P, C, sol.P_c)
    return problem, inputs.log, states, C


def test_each_sample_corrected_with_its_own_intervals_constants(ramped):
    problem, log, states, C = ramped
    t_s, omega_c, _, _ = full_rate(problem, log, states, C)
    t_kf_s = problem.intervals.t_kf_s
    k = np.clip(np.searchsorted(t_kf_s, t_s, side="right") - 1, 0, len(t_kf_s) - 2)
    M = correction_matrix(problem.layout.p_of(C[k]))
    expected = np.einsum("nij,nj->ni", M, log.primary.omega_b_radps) - states.b_g_radps[k]
    np.testing.assert_allclose(omega_c, expected, rtol=0, atol=RATE_TOL_RADPS)


def test_outputs_do_not_depend_on_the_block_size(ramped, monkeypatch):
    problem, log, states, C = ramped
    _, omega_one, _, R_one = full_rate(problem, log, states, C)
    monkeypatch.setattr(outputs, "CHUNK", 3)
    _, omega_blocks, _, R_blocks = full_rate(problem, log, states, C)
    np.testing.assert_allclose(omega_blocks, omega_one, rtol=0, atol=RATE_TOL_RADPS)
    np.testing.assert_allclose(R_blocks, R_one, rtol=0, atol=ROTATION_TOL)
