"""Rotation fits of the frontend: analytic vs numerical Jacobians, recovery from synthetic
bearings with noise and outliers, and the frame-by-frame timing of ``run_frontend``."""

import numpy as np
import pytest

from diacube import so3
from diacube.app.frontend_evaluation import survey_attitude
from diacube.frontend import rotation
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import FrontendTiming, run_frontend
from diacube.sensors import SensorSpec
from diacube.sim.camera import render_camera
from diacube.testing import numerical_jacobian
from diacube.units import DEG

FOCAL_PX = 500.0
JACOBIAN_RTOL = 1e-6
"""Analytic vs central-difference Jacobians, relative to the largest entry."""
ROTATION_TOL_DEG = 0.005
"""Rotation recovered from 100 bearings with 0.1 px noise and 20 % outliers."""


def _bearings(rng: np.random.Generator, n: int) -> np.ndarray:
    """Unit bearings spread over a 640x480, f = 500 px field of view."""
    x = np.stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.45, 0.45, n), np.ones(n)], 1)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_image_residual_jacobian_matches_numerical() -> None:
    rng = np.random.default_rng(3)
    b_ref = _bearings(rng, 20)
    R = so3.exp(np.array([0.05, -0.08, 0.2]))
    b_test = _bearings(rng, 20)
    _, J = rotation.image_residuals(R, b_ref, b_test, FOCAL_PX)
    J_num = numerical_jacobian(
        lambda d: rotation.image_residuals(R @ so3.exp_one(d), b_ref, b_test, FOCAL_PX)[0],
        np.zeros(3),
    )
    np.testing.assert_allclose(J, J_num, atol=JACOBIAN_RTOL * np.abs(J).max())


def test_focal_residual_jacobian_matches_numerical() -> None:
    rng = np.random.default_rng(4)
    b_ref, b_test = _bearings(rng, 20), _bearings(rng, 20)
    x_ref, x_test = b_ref[:, :2] / b_ref[:, 2:], b_test[:, :2] / b_test[:, 2:]
    R, kappa = so3.exp(np.array([0.1, 0.04, -0.15])), 1.004

    def res(x: np.ndarray) -> np.ndarray:
        R_x, kappa_x = R @ so3.exp_one(x[:3]), kappa + x[3]
        e, _ = rotation._focal_residuals(R_x, kappa_x, x_ref, x_test, FOCAL_PX)
        return e

    _, J = rotation._focal_residuals(R, kappa, x_ref, x_test, FOCAL_PX)
    J_num = numerical_jacobian(res, np.zeros(4))
    np.testing.assert_allclose(J, J_num, atol=JACOBIAN_RTOL * np.abs(J).max())


@pytest.mark.parametrize("with_prior", [True, False])
def test_fit_recovers_rotation_and_focal_ratio(with_prior: bool) -> None:
    """Bearings through a focal 0.5 % off, 0.1 px noise, 20 % gross outliers."""
    rng = np.random.default_rng(5)
    n, kappa_true, sigma_px = 100, 1.005, 0.1
    theta_true = np.array([0.06, -0.09, 0.12])
    R = so3.exp(theta_true)
    b_ref = _bearings(rng, n)
    x_ref = b_ref[:, :2] / b_ref[:, 2:]
    v = np.concatenate([kappa_true * x_ref, np.ones((n, 1))], 1) @ R
    x_test = v[:, :2] / v[:, 2:] / kappa_true + rng.normal(0, sigma_px / FOCAL_PX, (n, 2))
    offset_px = np.where(rng.random(n)[:, None] < 0.2, rng.uniform(-25, 25, (n, 2)), 0.0)
    x_test += offset_px / FOCAL_PX
    gross = np.linalg.norm(offset_px, axis=1) > 3.0
    b_test = np.concatenate([x_test, np.ones((n, 1))], 1)
    b_test /= np.linalg.norm(b_test, axis=1, keepdims=True)
    prior = R @ so3.exp_one(np.array([1e-3, -1e-3, 5e-4])) if with_prior else None
    fit = rotation.fit_rotation(b_ref, b_test, FOCAL_PX, 1.0, 100, rng, R_prior=prior)
    assert fit is not None
    assert not np.any(fit.inliers & gross)
    assert fit.inliers[~gross].mean() > 0.95
    inl = fit.inliers
    focal = rotation.refine_rotation_focal(
        fit.R_cref_ctest, b_ref[inl], b_test[inl], FOCAL_PX, fit.sigma_px, 0.01
    )
    expected = theta_true / np.array([kappa_true, kappa_true, 1.0])
    err_deg = np.abs(focal.theta_meas - expected) / DEG
    assert err_deg.max() < ROTATION_TOL_DEG, err_deg
    sd = np.sqrt(np.diag(focal.cov_theta_meas_rad2))
    assert np.all(np.abs(focal.theta_meas - expected) < 4 * sd)
    assert focal.sigma_px == pytest.approx(sigma_px, rel=0.3)
    assert np.linalg.norm(so3.log(fit.R_cref_ctest.T @ R)) < 0.05 * DEG


def test_run_frontend_times_decode_and_processing() -> None:
    t = np.arange(0.0, 1.0, 0.1)
    cam = render_camera(t, survey_attitude(), SensorSpec(), 0.005, [], 1, None)
    timing = FrontendTiming()
    rot = run_frontend(cam, FrontendConfig(), progress=False, timing=timing)
    assert timing.frames == len(t) == len(rot) + 1
    assert timing.decode_s > 0 and timing.process_s > 0
    # CPU time is measured too: positive, and at most what two cores can spend in that wall time
    for cpu, wall in (
        (timing.decode_cpu_s, timing.decode_s),
        (timing.process_cpu_s, timing.process_s),
    ):
        assert 0 < cpu <= 2.5 * wall + 0.02, (cpu, wall)
