"""The EKF family keeps the rotation about the Earth's spin axis at its prior.

Without accelerometers that direction is observable only through the initial attitude
(docs/design.md §6): the filter's sigma about ``u_ie`` may grow by the relative error it
accumulates, never fall below the prior. Truth-fed camera, 120 s survey.
"""

import pytest

from diacube.app.config import RunConfig
from diacube.app.registry import get_estimator
from diacube.metrics import earth_axis_sigma_rad
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DEG

DURATION_S = 120.0
SIGMA_DEFICIT_REL_TOL = 2e-4
"""Largest fall of the Earth-axis sigma below the prior, relative (the first-order reset
``I - [dtheta/2]x`` lost 1.5e-3 to 3.6e-3 over these 120 s)."""
SIGMA_GROWTH_REL_TOL = 2e-3
"""Largest growth above the prior over 120 s, relative (relative error about that axis:
4e-4 measured)."""


@pytest.fixture(scope="module")
def survey():
    log = simulate_log("survey", DURATION_S, seed=0, images=False, progress=False)
    return log, truth_fed_rotations(log, seed=0)


@pytest.mark.parametrize("name", ["ekf", "ekf-fig5", "ekf-fig6", "camera-primaries"])
def test_sigma_about_the_earth_axis_stays_at_the_prior(survey, name):
    log, rotations = survey
    kf = get_estimator(name)(log, rotations, RunConfig()).keyframes
    sigma = earth_axis_sigma_rad(kf.R_nb, kf.P_att_rad2, log.sensors.latitude_deg * DEG)
    prior = log.sensors.initial_attitude_sigma_deg * DEG
    ratio = sigma / prior
    assert ratio.min() >= 1.0 - SIGMA_DEFICIT_REL_TOL, (
        f"{name}: sigma about the Earth axis fell to {ratio.min():.5f} of the prior"
    )
    assert ratio[-1] <= 1.0 + SIGMA_GROWTH_REL_TOL, f"{name}: grew to {ratio[-1]:.5f}"
