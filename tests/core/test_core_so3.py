"""diacube.so3: batched and single-rotation functions agree, and agree with their definitions."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from diacube import so3
from diacube.testing import numerical_jacobian

ROT_TOL = 1e-13
"""Agreement of two evaluations of the same rotation matrix (dimensionless)."""
JAC_TOL = 1e-7
"""Analytic vs central-difference Jacobian, absolute (dimensionless)."""


def _with_angles(v: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True) * angle_rad[:, None]


def _vectors(seed: int) -> np.ndarray:
    """Rotation vectors below pi (Log's range): large, near zero, zero, near pi."""
    rng = np.random.default_rng(seed)
    return np.concatenate(
        [
            _with_angles(rng.normal(0, 1.0, (4, 3)), rng.uniform(0.1, 3.0, 4)),
            rng.normal(0, 1e-6, (2, 3)),
            np.zeros((1, 3)),
            (np.pi - 1e-3) * np.array([[0.0, 0.6, 0.8]]),
        ]
    )


@pytest.mark.parametrize("seed", range(3))
def test_batched_and_single_functions_agree(seed):
    phi = _vectors(seed)
    R = so3.exp(phi)
    assert_allclose(R, Rotation.from_rotvec(phi).as_matrix(), rtol=0, atol=ROT_TOL)
    E, Jr = so3.exp_and_right_jacobian(phi)
    assert_allclose(E, R, rtol=0, atol=ROT_TOL)
    assert_allclose(so3.right_jacobian(phi), Jr, rtol=0, atol=0)
    Jinv = so3.right_jacobian_inv(phi[:-1])
    assert_allclose(Jinv @ Jr[:-1], np.broadcast_to(np.eye(3), Jinv.shape), rtol=0, atol=1e-10)
    assert_allclose(so3.log(R), phi, rtol=0, atol=1e-9)
    for k, p in enumerate(phi):
        for stack in (p, p[None]):
            single = so3.exp(stack)
            assert single.shape == (*stack.shape[:-1], 3, 3)
            assert_allclose(single.reshape(3, 3), R[k], rtol=0, atol=ROT_TOL)
            assert_allclose(so3.log(single).reshape(3), p, rtol=0, atol=1e-9)
            J1 = so3.exp_and_right_jacobian(stack)[1]
            assert_allclose(J1.reshape(3, 3), Jr[k], rtol=0, atol=ROT_TOL)
        assert_allclose(so3.exp_one(p), R[k], rtol=0, atol=ROT_TOL)
        assert_allclose(so3.log_one(R[k]), p, rtol=0, atol=1e-9)
        J1 = so3.exp_and_right_jacobian_one(p)[1]
        assert_allclose(J1, Jr[k], rtol=0, atol=ROT_TOL)
        if k < len(phi) - 1:
            assert_allclose(so3.right_jacobian_inv_one(p), Jinv[k], rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_right_jacobian_is_the_derivative_of_exp(seed):
    for p in _vectors(seed)[:-1]:
        numeric = numerical_jacobian(
            lambda d, p=p: so3.log(so3.exp(p).T @ so3.exp(p + d)), np.zeros(3)
        )
        assert_allclose(so3.right_jacobian(p), numeric, rtol=0, atol=JAC_TOL)


def test_quaternion_helpers_match_the_matrices():
    phi = _vectors(0)
    q = so3.quat_exp(phi)
    R = Rotation.from_quat(q, scalar_first=True).as_matrix()
    assert_allclose(R, so3.exp(phi), rtol=0, atol=ROT_TOL)
    assert_allclose(so3.quat_log(q), phi, rtol=0, atol=1e-9)
    pq = so3.quat_multiply(q[:-1], q[1:])
    R_pq = Rotation.from_quat(pq, scalar_first=True).as_matrix()
    assert_allclose(R_pq, so3.exp(phi[:-1]) @ so3.exp(phi[1:]), rtol=0, atol=1e-12)
