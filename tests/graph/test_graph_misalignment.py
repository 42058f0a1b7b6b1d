"""Misalignment estimated by the smoothers and reported: results, summary, estimates MCAP.

Survey logs simulated with misalignment (``misalignment_sigma_urad`` in the data sheet, so
the simulator draws it and the smoother's prior is that sigma), full sensor noise,
truth-fed camera rotations (diacube.testing). The camera's optical axis is tilted away from
the secondary axis: along it (the default), a common scale factor ``k``, the symmetric
misalignment ``M_ij = -k/2`` and the focal error ``f_e = 3k/2`` are one unobservable
direction (docs/design.md §6), which camera noise then pulls several sigmas off."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube.app.summary import summarize
from diacube.frames import default_R_bc
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch
from diacube.logs.estimates import read_estimates, write_estimates
from diacube.sensors import SensorSpec
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

MISALIGNMENT_SIGMA_URAD = 2000.0
"""Data-sheet misalignment sigma: the simulator draws M from it, the smoother's prior."""
DURATION_S = 60.0
"""One pass of the survey's six there-and-back turns (56 s)."""
SEEDS = (1, 2, 3)
CAMERA_AXIS_B = np.array([1.0, 0.3, 0.5]) / np.linalg.norm([1.0, 0.3, 0.5])
"""Optical axis 37 deg from the secondary axis (the cube diagonal)."""
N_SIGMA = 3.0
"""Every entry of M within this many reported sigmas."""
REDUCTION = 5.0
"""The reported sigma is at least this many times below the prior on every entry."""


@pytest.fixture(scope="module")
def runs():
    base = SensorSpec()
    spec = dataclasses.replace(
        base,
        primary=dataclasses.replace(base.primary, misalignment_sigma_urad=MISALIGNMENT_SIGMA_URAD),
        R_bc=default_R_bc(CAMERA_AXIS_B),
    )
    out = []
    for seed in SEEDS:
        log = simulate_log("survey", DURATION_S, seed, images=False, sensors=spec, progress=False)
        rot = truth_fed_rotations(log, seed)
        out.append((log, run_batch(log, rot, SmootherConfig(estimate_misalignment=True))))
    return out


def test_misalignment_within_3_sigma(runs):
    off = ~np.eye(3, dtype=bool)
    for log, res in runs:
        M = res.keyframes.misalignment_matrix_rad() / 1e-6
        S = res.keyframes.misalignment_sigma_rad() / 1e-6
        truth = log.truth.errors.misalignment_urad
        z = np.abs(M - truth)[off] / S[off]
        assert (z < N_SIGMA).all(), f"{log.source}: |error| / sigma {z}"
        assert (S[off] < MISALIGNMENT_SIGMA_URAD / REDUCTION).all(), S[off]
        assert np.abs(truth[off]).max() > 3.0 * S[off].max(), "the test must see M"


def test_misalignment_reported_in_summary_and_estimates(runs, tmp_path):
    log, res = runs[0]
    s = summarize(res, log, "sim")["misalignment_urad"]
    assert_allclose(s["estimate"], res.keyframes.misalignment_matrix_rad() / 1e-6, atol=1e-9)
    assert_allclose(s["sigma"], res.keyframes.misalignment_sigma_rad() / 1e-6, atol=1e-9)
    assert_allclose(s["truth"], log.truth.errors.misalignment_urad, atol=0)
    path = tmp_path / "est.mcap"
    write_estimates(path, res, log)
    back = read_estimates(path).keyframes
    assert_allclose(back.m_rad, res.keyframes.m_rad, rtol=0, atol=0)
    assert_allclose(back.P_m, res.keyframes.P_m, rtol=0, atol=0)
    assert_allclose(back.tau_c_s, res.keyframes.tau_c_s, rtol=0, atol=0)
    assert back.tau_h_s is None


def test_not_estimated_is_null():
    log = simulate_log("survey", 5.0, 0, images=False, progress=False)
    res = run_batch(log, truth_fed_rotations(log, 0), SmootherConfig())
    s = summarize(res, log, "sim")
    assert res.keyframes.m_rad is None
    assert s["misalignment_urad"]["estimate"] is None and s["misalignment_urad"]["sigma"] is None
    assert s["misalignment_urad"]["truth"] == np.zeros((3, 3)).tolist()
