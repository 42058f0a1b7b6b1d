"""The probe's within-reference map recovers a known error map (benchmarks/probe_frontend_systematic.py)."""

import numpy as np

from diacube.benchmarks.probe_frontend_systematic import within_reference_map
from diacube.relative_rotations import RelativeRotations

MAP_TOL = 1e-9
"""Exact data: the map is recovered to rounding."""


def test_within_reference_map_recovers_map_despite_per_reference_offsets() -> None:
    rng = np.random.default_rng(0)
    m = 300
    t_ref = np.repeat([0.0, 10.0, 20.0], m // 3)
    theta = rng.normal(0.0, 0.05, (m, 3))
    A = np.array([[250e-6, 10e-6, 0.0], [0.0, -80e-6, 5e-6], [3e-6, 0.0, 40e-6]])
    offsets = {0.0: [1e-5, -2e-5, 3e-5], 10.0: [-4e-5, 0.0, 1e-5], 20.0: [2e-5, 2e-5, -2e-5]}
    err = theta @ A.T + np.array([offsets[t] for t in t_ref])
    accepted = np.ones(m, bool)
    accepted[::7] = False
    err[~accepted] = 1.0  # rejected rows must not count
    rot = RelativeRotations(
        t_ref_s=t_ref,
        t_test_s=t_ref + 1.0,
        theta_meas_c=theta + err,
        cov_c_rad2=np.tile(np.eye(3), (m, 1, 1)),
        confidence=np.ones(m),
        accepted=accepted,
        reason=tuple("" if a else "low_confidence" for a in accepted),
    )
    got = within_reference_map(rot, err, theta)
    assert np.max(np.abs(got - A)) < MAP_TOL, got
