"""Rotation helpers and frame conventions of diacube.frames (docs/design.md §2)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.frames import (
    DEFAULT_SECONDARY_AXIS_B,
    OMEGA_E_RADPS,
    attitude_error_ypr,
    default_R_bc,
    earth_rate_n,
    matrix_from_quat_wxyz,
    matrix_from_ypr,
    quat_wxyz_from_matrix,
    ypr_from_matrix,
)

ROT_TOL_RAD = 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_exp_log_quaternion_and_ypr_round_trips(seed):
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=(50, 3))
    theta *= np.minimum(1.0, 3.0 / np.linalg.norm(theta, axis=1))[:, None]
    R = so3.exp(theta)
    assert_allclose(so3.log(R), theta, rtol=0, atol=1e-10)
    assert_allclose(matrix_from_quat_wxyz(quat_wxyz_from_matrix(R)), R, rtol=0, atol=ROT_TOL_RAD)
    assert (quat_wxyz_from_matrix(R)[:, 0] >= 0).all()
    assert_allclose(matrix_from_ypr(ypr_from_matrix(R)), R, rtol=0, atol=1e-10)


def test_skew_is_cross_product_and_exp_matches_rodrigues():
    a, b = np.array([0.3, -1.2, 2.0]), np.array([-0.7, 0.1, 0.4])
    assert_allclose(so3.skew(a) @ b, np.cross(a, b), rtol=0, atol=1e-15)
    angle, axis = np.linalg.norm(a), a / np.linalg.norm(a)
    K = so3.skew(axis)
    rodrigues = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    assert_allclose(so3.exp(a), rodrigues, rtol=0, atol=1e-14)


def test_earth_rate_is_ned_and_of_earth_magnitude():
    w = earth_rate_n(np.radians(45.0))
    assert_allclose(np.linalg.norm(w), OMEGA_E_RADPS, rtol=1e-12)
    assert w[0] > 0 and w[1] == 0 and w[2] < 0, "NED: north component positive, down negative"


def test_default_camera_looks_along_the_secondary_axis():
    R_bc = default_R_bc()
    assert_allclose(R_bc @ [0, 0, 1], DEFAULT_SECONDARY_AXIS_B, rtol=0, atol=1e-15)
    assert_allclose(R_bc.T @ R_bc, np.eye(3), rtol=0, atol=1e-15)
    assert np.linalg.det(R_bc) == pytest.approx(1.0)
    assert_allclose(default_R_bc(np.array([0.0, 0.0, 1.0])) @ [0, 0, 1], [0, 0, 1], atol=1e-15)


def test_attitude_error_wraps_heading():
    R_true = matrix_from_ypr(np.array([np.radians(179.9), 0.0, 0.0]))
    R_est = matrix_from_ypr(np.array([np.radians(-179.9), 0.0, 0.0]))
    assert_allclose(np.degrees(attitude_error_ypr(R_est, R_true)), [0.2, 0.0, 0.0], atol=1e-9)
