"""Real frames: the static start of EuRoC MH_01 (MicroEurocDataset, 752x480, radtan)."""

from pathlib import Path

import numpy as np
import pytest

from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import run_frontend
from diacube.logs.euroc import import_euroc
from diacube.units import DEG

EUROC = Path(__file__).parents[2].parent / "shared/data/real/euroc_mh01_kimera/MicroEurocDataset"
IDENTITY_TOL_DEG = 0.05
"""Relative rotation of a static camera."""
GYRO_AGREEMENT_TOL_DEG = 0.03
"""Camera vs bias-corrected gyro rotation over the same interval: the 5 ms IMU sampling
(intervals rounded to samples) at rates up to 2 deg/s is already 0.01 deg."""
STATIC_GYRO_DEG = 0.02
"""Frames whose gyro-integrated rotation from the reference is below this count as static."""
MIN_CONFIDENCE = 0.9
STATIC_BIAS_WINDOW_S = 4.5
"""The MAV rests for the first ~4.8 s of the IMU stream: bias = mean rate over it."""

pytestmark = pytest.mark.skipif(not EUROC.is_dir(), reason="EuRoC sample not available")


def test_euroc_static_frames() -> None:
    log = import_euroc(EUROC)
    rot = run_frontend(log.camera, FrontendConfig(), progress=False)
    assert len(rot) == len(log.camera.t_s) - 1
    assert rot.accepted.all(), f"rejected: {rot.reason}"
    assert rot.confidence.min() >= MIN_CONFIDENCE, f"confidence {rot.confidence}"
    # The last frames catch a small real motion (gyro rates up to ~2 deg/s at 0.35 s):
    # compare with the bias-corrected gyro rotation, mapped into the camera frame.
    p = log.primary
    bias = p.omega_b_radps[p.t_s < STATIC_BIAS_WINDOW_S].mean(axis=0)
    dt = np.diff(p.t_s, append=p.t_s[-1])
    gyro_c = []
    for t_ref, t_test in zip(rot.t_ref_s, rot.t_test_s, strict=True):
        m = (p.t_s >= t_ref) & (p.t_s < t_test)
        theta_b = ((p.omega_b_radps[m] - bias) * dt[m, None]).sum(axis=0)
        gyro_c.append(log.sensors.R_bc.T @ theta_b)
    gyro_c = np.array(gyro_c)
    np.testing.assert_allclose(
        rot.theta_meas_c / DEG,
        gyro_c / DEG,
        rtol=0,
        atol=GYRO_AGREEMENT_TOL_DEG,
        err_msg="camera vs gyro rotation (deg)",
    )
    static = np.linalg.norm(gyro_c, axis=1) < STATIC_GYRO_DEG * DEG
    assert static.sum() >= 5
    angle_deg = np.linalg.norm(rot.theta_meas_c[static], axis=1) / DEG
    assert angle_deg.max() <= IDENTITY_TOL_DEG, f"static frames rotate {angle_deg} deg"
