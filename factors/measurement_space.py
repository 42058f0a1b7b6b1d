"""Gyro and delta rows in measurement space: the primaries' noise out of the regressors.

docs/design.md §3, docs/estimator_consistency.md §11. The gyro residual
(:func:`diacube.factors.gyro.gyro_rows`) is ``r_g ~ theta - (C(p) W - b_g T)`` to first order
(``theta`` the rotation of the attitude states over the interval, ``W`` the raw primary angle,
``C(p) = I + diag(s) + M``) and the delta residual (:func:`diacube.factors.delta.delta_rows`)
``r_d = (1 + s_h) H - b_h T - a^T (C(p) W - b_g T)``: both have the noisy ``W`` in their
p-regressor ``G(W)`` and the same noise in the residual, so least squares attenuates ``p``
(errors in variables; -25 % on a 60-min stare). The stacked rows ``[r_g; r_d]`` of one
interval are transformed with

``T(p, s_h) = [[C(p)^-1, 0], [-a^T / (1 + s_h), 1 / (1 + s_h)]]``:

- primaries in measurement space, ``r_g' = C^-1 r_g ~ C^-1 (theta + b_g T) - W``: noise the raw
  primary noise, Jacobians ``C^-1 J_x`` and, on p, the derivative of ``C^-1``: column j
  ``-C^-1 (dC/dp_j) C^-1 r_g = -C^-1 G(r_g')[:, j]``, which makes the p-regressor
  ``-C^-1 G(W + r_g') ~ -C^-1 G(C^-1 (theta + b_g T))``: the states' rotation, not ``W``;
- secondary against the attitude states, ``r_h = (r_d - a^T r_g) / (1 + s_h)
  ~ H - (b_h T + a^T theta) / (1 + s_h)``: the primaries and p drop out of it, its noise is the
  secondary's; the extra Jacobian on s_h is ``-r_h / (1 + s_h)``.

The covariance is that of the raw noises, ``T0 Sigma T0^T`` with ``T0 = T(0, 0) =
[[I, 0], [-a^T, 1]]`` and Sigma the joint covariance the gyro and delta rows carry (computed
for ``C = I``): secondary variance ``~ sigma_h^2 T``, computed exactly so that the difference
between the preintegrated ``Log`` and the angle sum (coning) keeps its share.

The p-regressor is now the rotation between the two keyframes at the point it is evaluated
at: ~1e-5 rad per interval on a staring carrier, so it needs two attitudes that agree to
that level. At a converged batch solution they do (the component along a_b is then the
secondary's, the rest the primaries' with noise independent of the residual's); an
incremental solver whose keys keep older linearisation points (a frozen neighbour, a
neighbour that moved less than the threshold) passes the residual at its current estimate
as ``regressor_residual``. At a dead-reckoned point the regressor is ``W`` again.
"""

import numpy as np

from diacube.factors.gyro import correction_matrix, rate_jacobian
from diacube.factors.rows import S_H, P, Rows, correlated


def primary_measurement_rows(
    gyro: Rows, p: np.ndarray, regressor_residual: np.ndarray | None = None
) -> Rows:
    """Gyro rows of n intervals in measurement space, ``r_g' = C(p)^-1 r_g`` (module doc).

    Args:
        gyro: the gyro rows (:func:`diacube.factors.gyro.gyro_rows`), with a ``p`` block.
        p: [s, m] at the linearisation point, (n, 9).
        regressor_residual: the gyro residual ``r_g`` (n, 3) at the attitudes the p-regressor
            is evaluated at, when they are not the linearisation point (module doc: an
            incremental solver whose keys keep older linearisation points); None: at it.

    Returns:
        The 3 rows, Jacobians ``C^-1 J_x`` (on ``p`` also ``-C^-1 G(C^-1 r_g)``), the gyro
        covariance (the raw primary noise's).
    """
    C_inv = np.linalg.inv(correction_matrix(p))
    r = np.einsum("nij,nj->ni", C_inv, gyro.residual)
    jacobians = {name: C_inv @ J for name, J in gyro.jacobians.items()}
    r_reg = r if regressor_residual is None else np.einsum("nij,nj->ni", C_inv, regressor_residual)
    jacobians[P] = jacobians[P] - C_inv @ rate_jacobian(r_reg)
    return Rows(r, jacobians, gyro.cov)


def measurement_space_rows(
    gyro: Rows,
    delta: Rows,
    cross_h: np.ndarray,
    p: np.ndarray,
    s_h: float | np.ndarray,
    axis_b: np.ndarray,
    regressor_residual: np.ndarray | None = None,
) -> Rows:
    """The 4 rows ``T(p, s_h) [r_g; r_d]`` of n intervals with the secondary (module doc).

    Args:
        gyro: gyro rows (3 per interval) with a ``p`` block; delta: delta rows (1) with an
            ``s_h`` block, both at one linearisation point.
        cross_h: covariance of the gyro noise with the delta noise, (n, 3)
            (:attr:`diacube.factors.gyro.Preintegrated.cross_h`).
        p: [s, m] at the linearisation point, (n, 9); s_h: secondary scale-factor error.
        axis_b: secondary axis a_b, (3,).
        regressor_residual: as in :func:`primary_measurement_rows`.

    Returns:
        Rows ``[r_g'; r_h]`` with covariance ``T0 Sigma T0^T``.
    """
    n = len(gyro)
    gain = 1.0 / (1.0 + np.broadcast_to(np.asarray(s_h, dtype=float), (n,)))
    r_h = gain * (delta.residual[:, 0] - gyro.residual @ axis_b)
    jacobians = {}
    for name in dict.fromkeys([*gyro.jacobians, *delta.jacobians]):
        J = delta.jacobians.get(name, 0.0)
        if name in gyro.jacobians:
            J = J - np.einsum("j,njd->nd", axis_b, gyro.jacobians[name])[:, None, :]
        jacobians[name] = gain[:, None, None] * J
    jacobians[S_H] = jacobians[S_H] - (gain * r_h)[:, None, None]
    cov = raw_noise_covariance(gyro.cov, cross_h, delta.cov[:, 0, 0], axis_b)
    secondary = Rows(r_h[:, None], jacobians, cov[:, 3:, 3:])
    primary = primary_measurement_rows(gyro, p, regressor_residual)
    return correlated(primary, secondary, cov[:, :3, 3:])


def raw_noise_covariance(
    gyro_cov: np.ndarray, cross_h: np.ndarray, delta_var: np.ndarray, axis_b: np.ndarray
) -> np.ndarray:
    """``T0 Sigma T0^T`` (n, 4, 4), ``T0 = [[I, 0], [-a^T, 1]]``, ``Sigma = [[gyro_cov,
    cross_h], [cross_h^T, delta_var]]``: the covariance of the measurement-space rows
    (module doc), from the gyro covariance (n, 3, 3), its cross-covariance with the delta
    (n, 3) and the delta variance (n,)."""
    a_cov = np.einsum("nij,j->ni", gyro_cov, axis_b)
    n = len(gyro_cov)
    cov = np.empty((n, 4, 4))
    cov[:, :3, :3] = gyro_cov
    cov[:, :3, 3] = cov[:, 3, :3] = cross_h - a_cov
    cov[:, 3, 3] = delta_var - 2.0 * cross_h @ axis_b + a_cov @ axis_b
    return cov
