"""Every constraint's analytic Jacobian blocks against central differences, one generic test.

Each constraint module returns :class:`diacube.factors.rows.Rows` with Jacobians on named
variables; here every block of every constraint is compared with
:func:`diacube.testing.numerical_jacobian` of its residual, at random points far from and
near the identity. Attitudes are perturbed on the right (``R Exp(d)``), the others additively.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.factors.delta import delta_rows
from diacube.factors.epsilon import epsilon_rows, focal_jacobian
from diacube.factors.gyro import gyro_rows, preintegrate
from diacube.factors.measurement_space import measurement_space_rows, primary_measurement_rows
from diacube.factors.priors import PriorSigmas, attitude_drift_prior_rows, constants_prior_rows
from diacube.factors.random_walk import constants_walk_rows, drift_walk_rows
from diacube.factors.rows import (
    B_G,
    B_G_B,
    B_H,
    CONSTANTS,
    CONSTANTS_B,
    F_E,
    S_H,
    TAU_C,
    TAU_H,
    THETA_A,
    THETA_B,
    P,
    Rows,
)
from diacube.factors.shared_reference import shared_reference_rows
from diacube.factors.time_offset import shifted_epsilon_rows
from diacube.frames import DEFAULT_SECONDARY_AXIS_B, default_R_bc, earth_rate_n
from diacube.testing import numerical_jacobian
from diacube.units import DEG, DPH, PPM

JAC_REL_TOL = 1e-5
"""Analytic vs central-difference Jacobian, relative to the block's largest entry."""
JAC_ABS_FLOOR = 1e-9
"""Absolute floor of that tolerance for blocks that are (near) zero, residual units."""
EPS = 1e-6
"""Central-difference step (rad, rad/s, or fraction)."""
ANGLES_RAD = (0.0, 1e-7, 0.3)
"""Relative rotation sizes: identity, near identity, large."""
SEEDS = range(3)


@dataclass
class Case:
    """A constraint at one point: ``rows(point)`` and the point's variables."""

    rows: Callable[[dict], Rows]
    point: dict


def _rotation(rng, size):
    return so3.exp(size * rng.standard_normal(3))


def gyro_case(rng, size) -> Case:
    n_samples = 5
    omega = (size + 1e-3) * rng.standard_normal((1, n_samples, 3))
    dt = np.full((1, n_samples), 0.01)
    p_pre = 1e-3 * rng.standard_normal(9)
    b_pre = 10 * DPH * rng.standard_normal((1, 3))
    pre = preintegrate(omega, dt, p_pre, b_pre, 1e-4, DEFAULT_SECONDARY_AXIS_B)
    E = so3.exp(earth_rate_n(0.7) * pre.dT[0])[None]
    R_k = so3.exp(rng.standard_normal(3))
    R_k1 = E[0].T @ R_k @ pre.dR[0] @ _rotation(rng, size)
    point = {
        THETA_A: R_k,
        THETA_B: R_k1,
        B_G: b_pre[0] + 2 * DPH * rng.standard_normal(3),
        P: p_pre + 1e-4 * rng.standard_normal(9),
    }

    def rows(x):
        return gyro_rows(pre, x[THETA_A][None], x[THETA_B][None], x[P][None], x[B_G][None],
                         p_pre, b_pre, E)  # fmt: skip

    return Case(rows, point)


def primary_measurement_case(rng, size) -> Case:
    """Gyro rows in measurement space, ``C(p)^-1 r_g``: the p block includes the derivative
    of ``C(p)^-1``."""
    gyro = gyro_case(rng, size)
    return Case(lambda x: primary_measurement_rows(gyro.rows(x), x[P][None]), gyro.point)


def measurement_space_case(rng, size) -> Case:
    """Gyro and delta rows of one interval transformed together (secondary vs the attitude
    states), the secondary angle shifted by its latency: ``H(tau_h) = H_0 + omega_h tau_h``."""
    gyro = gyro_case(rng, size)
    T = np.array([0.05])
    W = (size + 1e-3) * rng.standard_normal((1, 3))
    omega_h = 0.3 * rng.standard_normal()
    cross = 0.999 * gyro.rows(gyro.point).cov[0] @ DEFAULT_SECONDARY_AXIS_B
    point = {
        **gyro.point,
        S_H: np.array([10 * PPM * rng.standard_normal()]),
        B_H: np.array([0.01 * DPH * rng.standard_normal()]),
        TAU_H: np.array([0.01 * rng.standard_normal()]),
    }
    H_0 = DEFAULT_SECONDARY_AXIS_B @ W[0]

    def rows(x):
        s_h, tau = x[S_H][0], x[TAU_H][0]
        H = np.array([H_0 + omega_h * tau])
        delta = delta_rows(H, W, T, x[P][None], x[B_G][None], s_h, x[B_H][0],
                           DEFAULT_SECONDARY_AXIS_B, 1e-4, 1e-6)  # fmt: skip
        J_tau = np.full((1, 1, 1), (1.0 + s_h) * omega_h)
        delta = Rows(delta.residual, {**delta.jacobians, TAU_H: J_tau}, delta.cov)
        return measurement_space_rows(
            gyro.rows(x), delta, cross[None], x[P][None], s_h, DEFAULT_SECONDARY_AXIS_B
        )

    return Case(rows, point)


def delta_case(rng, size) -> Case:
    T = np.array([0.1])
    W = (size + 1e-3) * rng.standard_normal((1, 3))
    H = np.array([DEFAULT_SECONDARY_AXIS_B @ W[0] * (1 + 1e-5)])
    point = {
        P: 1e-3 * rng.standard_normal(9),
        B_G: 10 * DPH * rng.standard_normal(3),
        S_H: np.array([10 * PPM * rng.standard_normal()]),
        B_H: np.array([0.01 * DPH * rng.standard_normal()]),
    }

    def rows(x):
        return delta_rows(H, W, T, x[P][None], x[B_G][None], x[S_H][0], x[B_H][0],
                          DEFAULT_SECONDARY_AXIS_B, 1e-4, 1e-6)  # fmt: skip

    return Case(rows, point)


def epsilon_case(rng, size) -> Case:
    R_bc = default_R_bc()
    R_i = so3.exp(rng.standard_normal(3))
    R_j = R_i @ _rotation(rng, size)
    f_e = 1e-3 * rng.standard_normal()
    theta = so3.log(R_bc.T @ R_i.T @ R_j @ R_bc) / np.array([1 + f_e, 1 + f_e, 1.0])
    theta = theta + 1e-5 * rng.standard_normal(3)
    cov = np.diag([1e-8, 2e-8, 4e-8])[None]
    point = {THETA_A: R_i, THETA_B: R_j, F_E: np.array([f_e])}

    def rows(x):
        return epsilon_rows(x[THETA_A][None], x[THETA_B][None], theta[None], cov, x[F_E][0], R_bc)

    return Case(rows, point)


def shifted_epsilon_case(rng, size) -> Case:
    """Epsilon at the exposure times, constant rates over the latency (``phi = omega tau``
    exactly, so the derivative in tau re-evaluates phi)."""
    base = epsilon_case(rng, size)
    w_i, w_j = 0.4 * rng.standard_normal(3), 0.4 * rng.standard_normal(3)
    R_bc, cov = default_R_bc(), np.diag([1e-8, 2e-8, 4e-8])[None]
    theta = so3.log(R_bc.T @ base.point[THETA_A].T @ base.point[THETA_B] @ R_bc)
    point = {**base.point, TAU_C: np.array([0.02 * rng.standard_normal()])}

    def rows(x):
        tau = x[TAU_C][0]
        return shifted_epsilon_rows(
            x[THETA_A][None], x[THETA_B][None], (w_i * tau)[None], (w_j * tau)[None],
            w_i[None], w_j[None], theta[None], cov, x[F_E][0], R_bc,
        )  # fmt: skip

    return Case(rows, point)


def shared_reference_case(rng, size) -> Case:
    """The reference image's attitude against its keyframe (near each other, or far)."""
    R_bc = default_R_bc()
    R_k = so3.exp(rng.standard_normal(3))
    S = np.diag([1.5e-10, 1.5e-10, 3e-10])[None]
    point = {THETA_A: R_k, THETA_B: R_k @ _rotation(rng, size)}

    def rows(x):
        return shared_reference_rows(x[THETA_A][None], x[THETA_B][None], S, R_bc)

    return Case(rows, point)


def attitude_prior_case(rng, size) -> Case:
    R_prior = so3.exp(rng.standard_normal(3))
    sigmas = PriorSigmas(DEG, 1e-3, 1e-3, 10 * DPH, 1e-5, 0.01 * DPH, 1e-3)
    point = {THETA_A: R_prior @ _rotation(rng, size), B_G: 10 * DPH * rng.standard_normal(3)}

    def rows(x):
        return attitude_drift_prior_rows(R_prior, x[THETA_A], x[B_G], sigmas)

    return Case(rows, point)


def constants_prior_case(rng, size) -> Case:
    sigma = np.abs(rng.standard_normal(5)) + 0.1
    point = {CONSTANTS: size * rng.standard_normal(5)}
    return Case(lambda x: constants_prior_rows(x[CONSTANTS], sigma), point)


def drift_walk_case(rng, size) -> Case:
    point = {B_G: 10 * DPH * rng.standard_normal(3), B_G_B: 10 * DPH * rng.standard_normal(3)}

    def rows(x):
        return drift_walk_rows(x[B_G][None], x[B_G_B][None], np.array([0.1]), 1e-6, 1e-9)

    return Case(rows, point)


def constants_walk_case(rng, size) -> Case:
    sigma = np.abs(rng.standard_normal(4)) + 0.1
    point = {CONSTANTS: rng.standard_normal(4), CONSTANTS_B: rng.standard_normal(4)}
    return Case(
        lambda x: constants_walk_rows(x[CONSTANTS][None], x[CONSTANTS_B][None], sigma), point
    )


CASES = {
    "gyro": gyro_case,
    "delta": delta_case,
    "primary_measurement": primary_measurement_case,
    "measurement_space": measurement_space_case,
    "epsilon": epsilon_case,
    "shifted_epsilon": shifted_epsilon_case,
    "shared_reference": shared_reference_case,
    "attitude_drift_prior": attitude_prior_case,
    "constants_prior": constants_prior_case,
    "drift_walk": drift_walk_case,
    "constants_walk": constants_walk_case,
}


def _perturbed(point: dict, name: str, d: np.ndarray) -> dict:
    moved = dict(point)
    value = point[name]
    moved[name] = value @ so3.exp(d) if name in (THETA_A, THETA_B) else value + d
    return moved


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("size", ANGLES_RAD)
@pytest.mark.parametrize("constraint", CASES)
def test_every_jacobian_block_matches_central_differences(constraint, size, seed):
    case = CASES[constraint](np.random.default_rng(seed), size)
    rows = case.rows(case.point)
    assert set(rows.jacobians) == set(case.point), constraint
    n, m = rows.residual.shape
    assert n == 1 and rows.cov.shape == (1, m, m)
    assert np.all(np.linalg.eigvalsh(rows.cov[0]) > 0.0), f"{constraint}: covariance not PD"
    for name, J in rows.jacobians.items():
        dim = J.shape[2]

        def residual(d, name=name):
            return case.rows(_perturbed(case.point, name, d)).residual[0]

        numeric = numerical_jacobian(residual, np.zeros(dim), EPS)
        tol = max(JAC_REL_TOL * np.abs(numeric).max(), JAC_ABS_FLOOR)
        assert_allclose(J[0], numeric, rtol=0, atol=tol, err_msg=f"{constraint}: d r / d {name}")


FOCAL_MOVE_RAD = 3e-4
"""A move of the test attitude, the size of a lagging linearisation point on a stare."""
FOCAL_FIRST_ORDER_TOL_RAD = 1e-6
"""The focal column at the moved point from the first-order residual against the column of
the rows evaluated there (the second-order remainder, ``|move|^2``: 1e-7)."""


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("size", ANGLES_RAD)
@pytest.mark.parametrize("shifted", (False, True))
def test_focal_jacobian_from_the_residual(shifted, size, seed):
    """``focal_jacobian`` gives the rows' own f_e column from their residual, and at a
    moved attitude from the residual moved to first order (how the fixed-lag smoother
    takes the column at the current estimate, docs/estimator_consistency.md §21)."""
    rng = np.random.default_rng(seed)
    R_bc, cov = default_R_bc(), np.diag([1e-8, 2e-8, 4e-8])[None]
    R_i = so3.exp(rng.standard_normal(3))
    R_j = R_i @ _rotation(rng, size)
    f_e = 1e-2 * rng.standard_normal()
    theta = so3.log(R_bc.T @ R_i.T @ R_j @ R_bc) + 1e-5 * rng.standard_normal(3)
    w_i, w_j, tau = 0.4 * rng.standard_normal(3), 0.4 * rng.standard_normal(3), 0.02

    def rows(R_b):
        if not shifted:
            return epsilon_rows(R_i[None], R_b[None], theta[None], cov, f_e, R_bc)
        return shifted_epsilon_rows(
            R_i[None], R_b[None], (w_i * tau)[None], (w_j * tau)[None], w_i[None], w_j[None],
            theta[None], cov, f_e, R_bc,
        )  # fmt: skip

    here = rows(R_j)
    own = focal_jacobian(here.residual, theta[None], np.array([f_e]))
    assert_allclose(own, here.jacobians[F_E][:, :, 0], rtol=0, atol=1e-12)
    d = FOCAL_MOVE_RAD * rng.standard_normal(3)
    there = rows(R_j @ so3.exp(d))
    moved = here.residual + here.jacobians[THETA_B][0] @ d
    column = focal_jacobian(moved, theta[None], np.array([f_e]))
    assert_allclose(column, there.jacobians[F_E][:, :, 0], rtol=0, atol=FOCAL_FIRST_ORDER_TOL_RAD)
    assert np.abs(here.jacobians[F_E] - there.jacobians[F_E]).max() > 10 * FOCAL_FIRST_ORDER_TOL_RAD
