"""The residual component measured on demand gives the rows of measuring it on every frame."""

import dataclasses

import numpy as np

from diacube.app.frontend_evaluation import RENDER_FOCAL_ERROR, survey_attitude
from diacube.frontend import confidence, pipeline
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import run_frontend
from diacube.sensors import SensorSpec
from diacube.sim.camera import render_camera
from diacube.sim.camera_effects import CameraEffect

EFFECTS = (
    CameraEffect("fog", 1.5, 3.0, 0.95),
    CameraEffect("occluder", 3.5, 5.0, 0.4),
    CameraEffect("lens_cap", 5.5, 6.5, 1.0),
    CameraEffect("motion_blur", 7.0, 8.5, 1.0),
    CameraEffect("exposure", 9.0, 10.0, 1.6),
    CameraEffect("low_texture", 10.5, 11.5, 0.97),
)
"""Every camera effect of the simulator, one after the other, with good frames between."""
MAX_CHECKED_FRACTION = 0.4
"""On good frames the residual is measured on at most this fraction of them (about one in
``residual_check_frames``, plus each new reference)."""


def _run_counting(camera, config: FrontendConfig, monkeypatch):
    calls = []
    real = confidence.registered_correlation

    def counted(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(pipeline.conf, "registered_correlation", counted)
    rot = run_frontend(camera, config, progress=False)
    monkeypatch.setattr(pipeline.conf, "registered_correlation", real)
    return rot, len(calls)


def test_residual_on_demand_matches_every_frame(monkeypatch) -> None:
    t = np.arange(0.0, 12.0, 0.1)
    camera = render_camera(t, survey_attitude(), SensorSpec(), RENDER_FOCAL_ERROR, EFFECTS, 3)
    every, n_every = _run_counting(camera, FrontendConfig(residual_check_frames=1), monkeypatch)
    demand, n_demand = _run_counting(camera, FrontendConfig(), monkeypatch)
    assert n_demand < n_every
    np.testing.assert_array_equal(demand.accepted, every.accepted)
    np.testing.assert_array_equal(demand.t_ref_s, every.t_ref_s)
    np.testing.assert_array_equal(demand.theta_meas_c, every.theta_meas_c)
    np.testing.assert_array_equal(demand.confidence, every.confidence)
    np.testing.assert_array_equal(demand.cov_c_rad2, every.cov_c_rad2)
    assert demand.reason == every.reason


def test_residual_measured_on_few_good_frames(textured_sequence, monkeypatch) -> None:
    camera = textured_sequence.camera
    rot, n_checked = _run_counting(camera, FrontendConfig(), monkeypatch)
    assert rot.accepted.all()
    assert n_checked <= MAX_CHECKED_FRACTION * len(rot), f"{n_checked} of {len(rot)} checked"
    one = dataclasses.replace(FrontendConfig(), residual_check_frames=1)
    every, n_every = _run_counting(camera, one, monkeypatch)
    assert n_every == len(rot)
    np.testing.assert_array_equal(rot.confidence, every.confidence)
