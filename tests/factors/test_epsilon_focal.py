"""The epsilon factor's focal model against a staring camera: the focal error must come out
unbiased where the rotations are of the size of the noise (docs/design.md §3), and stay at
its prior where the camera does not rotate at all."""

import numpy as np

from diacube import so3
from diacube.factors.epsilon import epsilon_rows
from diacube.factors.rows import F_E
from diacube.frames import default_R_bc
from diacube.units import DEG

N_MEASUREMENTS = 4000
SIGMA_DEG = 0.01
"""Perpendicular and axial noise, deg (the truth-fed camera's perpendicular class)."""
ROTATION_DEG = 0.02
"""RMS true rotation per axis, deg: twice the noise, as on the `stare` scenario."""
TRUE_F_E = 0.005
PRIOR_SIGMA = 0.01
N_SIGMA = 3.0
"""Estimate within this many posterior sigmas of the truth."""


def _solve_focal(R_i, R_j, theta, cov, R_bc, iterations=8):
    """Gauss-Newton on f_e alone (attitudes known) with its N(0, PRIOR_SIGMA^2) prior."""
    f_e, var = 0.0, PRIOR_SIGMA**2
    for _ in range(iterations):
        rows = epsilon_rows(R_i, R_j, theta, cov, f_e, R_bc)
        J = rows.jacobians[F_E][:, :, 0]
        W = np.linalg.inv(rows.cov)
        info = np.einsum("ni,nij,nj->", J, W, J) + 1.0 / PRIOR_SIGMA**2
        grad = np.einsum("ni,nij,nj->", J, W, rows.residual) + f_e / PRIOR_SIGMA**2
        f_e -= grad / info
        var = 1.0 / info
    return f_e, var


def _staring_pairs(rng, rotation_deg):
    R_bc = default_R_bc()
    R_i = so3.exp(rng.normal(0.0, 1.0, (N_MEASUREMENTS, 3)))
    R_j = R_i @ so3.exp(rng.normal(0.0, rotation_deg * DEG, (N_MEASUREMENTS, 3)))
    theta_true = so3.log(R_bc.T @ np.swapaxes(R_i, 1, 2) @ R_j @ R_bc)
    unscale = np.array([1.0 / (1.0 + TRUE_F_E), 1.0 / (1.0 + TRUE_F_E), 1.0])
    theta = unscale * theta_true + rng.normal(0.0, SIGMA_DEG * DEG, (N_MEASUREMENTS, 3))
    cov = np.repeat(np.eye(3)[None] * (SIGMA_DEG * DEG) ** 2, N_MEASUREMENTS, axis=0)
    return R_i, R_j, theta, cov, R_bc


def test_focal_error_unbiased_when_rotations_are_of_the_noise_size():
    """A residual scaling the noisy measurement gives f_e about -20 % here (-sigma^2 /
    (theta^2 + sigma^2)), 25 posterior sigmas off."""
    for seed in range(3):
        R_i, R_j, theta, cov, R_bc = _staring_pairs(np.random.default_rng(seed), ROTATION_DEG)
        f_e, var = _solve_focal(R_i, R_j, theta, cov, R_bc)
        assert abs(f_e - TRUE_F_E) < N_SIGMA * np.sqrt(var), (seed, f_e, np.sqrt(var))


def test_focal_error_stays_at_its_prior_without_rotation():
    """No rotation: no focal information, the estimate stays at the prior mean and sigma."""
    R_i, R_j, theta, cov, R_bc = _staring_pairs(np.random.default_rng(7), 0.0)
    f_e, var = _solve_focal(R_i, R_j, theta, cov, R_bc)
    assert abs(f_e) < 1e-9 and np.isclose(np.sqrt(var), PRIOR_SIGMA, rtol=1e-9), (f_e, var)
