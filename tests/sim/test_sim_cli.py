"""`diacube simulate`: real MCAP output, errors, and rendered camera frames."""

import cv2
import numpy as np
from numpy.testing import assert_allclose

from diacube.app.cli import main
from diacube.logs.reader import read_log
from diacube.sim.simulate import simulate_log
from diacube.units import PPM

RATE_TOL_RADPS = 1e-9
"""Rates after the MCAP round trip (float64 fields)."""
EXPOSURE_TOL_S = 1e-9
"""Exposure times (stamp minus the drawn camera latency) after the ns round trip."""


def test_simulate_writes_a_readable_log(tmp_path):
    out = tmp_path / "survey.mcap"
    args = ["simulate", "--scenario", "survey", "--duration", "5", "--seed", "3"]
    assert main([*args, "-o", str(out), "--no-images", "--quiet"]) == 0
    log = read_log(out)
    ref = simulate_log("survey", 5.0, 3, images=False, progress=False)
    assert log.camera is None
    assert len(log.primary.t_s) == 1000 and len(log.secondary.t_s) == 1000
    assert_allclose(log.primary.omega_b_radps, ref.primary.omega_b_radps, rtol=0, atol=1e-9)
    assert_allclose(log.truth.errors.drift_dph, ref.truth.errors.drift_dph, rtol=0, atol=0)
    assert_allclose(log.sensors.initial_q_nb_wxyz, ref.sensors.initial_q_nb_wxyz, atol=1e-12)


def test_simulate_unknown_scenario_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    assert main(["simulate", "--scenario", "nope", "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: scenario: unknown scenario 'nope' (choose from static,")
    assert "\n" not in err
    assert list(tmp_path.iterdir()) == []
    assert main(["simulate", "--duration", "-1", "-o", str(out), "--quiet"]) == 2
    assert list(tmp_path.iterdir()) == []


def test_simulate_list(capsys):
    assert main(["simulate", "--list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines] == [
        "static",
        "survey",
        "stare",
        "vehicle",
        "degraded",
    ]


def test_images_on_gyro_stamps_with_nominal_intrinsics(tmp_path):
    out = tmp_path / "d.mcap"
    args = ["simulate", "--scenario", "degraded", "--duration", "1.5", "--seed", "1"]
    assert main([*args, "-o", str(out), "-q"]) == 0
    log = read_log(out)
    cam = log.camera
    assert len(cam.t_s) == 15
    exposed_s = cam.t_s - log.truth.errors.camera_time_offset_ms * 1e-3
    nearest = log.primary.t_s[np.searchsorted(log.primary.t_s, exposed_s - 1e-6)]
    assert_allclose(exposed_s, nearest, rtol=0, atol=EXPOSURE_TOL_S)
    img = cv2.imdecode(np.frombuffer(cam.data[0], np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (log.sensors.camera.height_px, log.sensors.camera.width_px)
    assert img.std() > 5.0, "the rendered scene must have texture"
    assert cam.info.K[0, 0] == log.sensors.camera.focal_nominal_px
    assert abs(log.truth.errors.focal_error_ppm * PPM) > 0.0
