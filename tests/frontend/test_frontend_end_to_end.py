"""End to end: the degraded scenario smoothed with the real frontend vs truth-fed rotations."""

import numpy as np
import pytest

from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import for_estimators, run_frontend
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DPH, PPM

RATIO_TOL = 1.5
"""Real-frontend errors at most this times the truth-fed ones."""
DURATION_S = 40.0
"""Covers the fog segment (10-22 s) and part of the low-texture one (28-38 s)."""


@pytest.mark.slow
def test_degraded_scenario_frontend_vs_truth_fed() -> None:
    log = simulate_log("degraded", DURATION_S, seed=3, progress=False)
    rot = run_frontend(log.camera, FrontendConfig(), progress=False)
    assert 0 < rot.accepted.sum() < len(rot), "the degraded segments must be gated out"
    truth = log.truth.errors
    norms = {}
    for name, rotations in (
        ("frontend", for_estimators(rot, FrontendConfig())),
        ("truth_fed", truth_fed_rotations(log, seed=3)),
    ):
        kf = run_batch(log, rotations, SmootherConfig()).keyframes
        norms[name] = (
            np.linalg.norm(kf.s[-1] / PPM - truth.scale_factor_ppm),
            np.linalg.norm(kf.b_g_radps[-1] / DPH - truth.drift_dph),
        )
    (s_fe, b_fe), (s_tf, b_tf) = norms["frontend"], norms["truth_fed"]
    assert s_fe <= RATIO_TOL * s_tf, f"scale error {s_fe:.0f} ppm vs truth-fed {s_tf:.0f} ppm"
    assert b_fe <= RATIO_TOL * b_tf, f"drift error {b_fe:.2f} deg/h vs truth-fed {b_tf:.2f}"
