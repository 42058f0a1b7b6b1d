"""The diacube constraints as GTSAM nonlinear factors for anyone's graph (docs/gtsam_factors.md).

Each factor is a ``gtsam.CustomFactor`` over standard value types: attitudes ``R_nb`` as
``gtsam.Rot3`` (GTSAM's right perturbation ``R Exp(d)``), error terms as ``gtsam.Vector``
keys in data-sheet units (:data:`KEY_UNITS`): s (3) ppm, m (6, optional) urad, b_g (3)
deg/h, s_h (1) ppm, b_h (1) deg/h, f_e (1) ppm, so that values and priors stay readable and
within a few orders of magnitude of 1 (in SI an HRG drift is 5e-8 rad/s). Residuals, Jacobians and
covariances are those of the pure functions the diacube solvers use
(:func:`diacube.factors.gyro.gyro_rows`, :func:`~diacube.factors.delta.delta_residual`,
:mod:`~diacube.factors.measurement_space`, :func:`~diacube.factors.epsilon.epsilon_residual`);
the gyro rows in measurement space like the smoothers'; the factors here only read the Values,
call them and hand their blocks to GTSAM (chain rule through the first-order
preintegration correction ``u = J_p (p - p_pre) + J_b (b - b_pre)``, docs/design.md §3).

A vector key given as ``None`` holds that term at zero (not estimated). A CustomFactor's
callback receives a copy of the optimizer's Values (docs/design.md §5): the cost of one
linearisation grows as (number of factors) x (number of variables).
"""

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from diacube import so3
from diacube.errors import ConfigError
from diacube.factors.delta import DeltaLinear, delta_residual, delta_rows
from diacube.factors.epsilon import epsilon_residual
from diacube.factors.gyro import Preintegrated, gyro_rows
from diacube.factors.measurement_space import (
    measurement_space_rows,
    primary_measurement_rows,
    raw_noise_covariance,
)
from diacube.factors.robust import LOSSES
from diacube.factors.rows import B_G, B_H, S_H, THETA_A, THETA_B, P, Rows
from diacube.units import DPH, PPM

S_UNIT = PPM
"""SI value of 1 unit of the primary scale-factor key: ppm."""
M_UNIT = 1e-6
"""SI value of 1 unit of the misalignment key: urad."""
BG_UNIT = DPH
"""SI value of 1 unit of a primary drift key: deg/h."""
SH_UNIT = PPM
"""SI value of 1 unit of the secondary scale-factor key: ppm."""
BH_UNIT = DPH
"""SI value of 1 unit of the secondary drift key: deg/h."""
FE_UNIT = PPM
"""SI value of 1 unit of the focal-error key: ppm."""
KEY_UNITS = {
    "s": S_UNIT,
    "m": M_UNIT,
    "b_g": BG_UNIT,
    "s_h": SH_UNIT,
    "b_h": BH_UNIT,
    "f_e": FE_UNIT,
}
"""SI value of one unit of each vector key (multiply a key's value by it to get SI)."""


@dataclass(frozen=True, eq=False)
class PrimaryKeys:
    """Keys of the primary-gyro errors one factor reads.

    Attributes:
        s: scale-factor errors (Vector 3, ppm).
        b_g: drift over this interval (Vector 3, deg/h).
        m: misalignments ``[M01, M02, M10, M12, M20, M21]`` (Vector 6, urad), or None (zero).
    """

    s: int
    b_g: int
    m: int | None = None

    def keys(self) -> list[int]:
        return [self.s, self.b_g] + ([self.m] if self.m is not None else [])


@dataclass(frozen=True, eq=False)
class SecondaryKeys:
    """Keys of the secondary-gyro errors ``s_h`` (ppm) and ``b_h`` (deg/h), Vector 1 each, or
    None (zero)."""

    s_h: int | None = None
    b_h: int | None = None

    def keys(self) -> list[int]:
        return [k for k in (self.s_h, self.b_h) if k is not None]


@dataclass(frozen=True, eq=False)
class GyroInterval:
    """One keyframe interval of primary data, preintegrated at ``(p_pre, b_pre)``.

    Attributes:
        pre: :func:`diacube.factors.gyro.preintegrate` output of this one interval (n = 1).
        p_pre: preintegration point of ``p = [s, m]`` (9,).
        b_pre: preintegration point of the drift (3,), rad/s.
        W: primary angle sum over the interval (3,), rad (delta factor).
        H: secondary angle sum over the interval, rad (delta factor).
        omega_ie_n: Earth rate in n (3,), rad/s.
    """

    pre: Preintegrated
    p_pre: np.ndarray
    b_pre: np.ndarray
    W: np.ndarray
    H: float
    omega_ie_n: np.ndarray

    @property
    def dT(self) -> float:
        return float(self.pre.dT[0])

    def earth_rotation(self) -> np.ndarray:
        """``Exp(omega_ie_n dT)`` (3, 3)."""
        return so3.exp(self.omega_ie_n * self.dT)


def _vector(values: gtsam.Values, key: int | None, dim: int, unit: float) -> np.ndarray:
    """SI value of a vector key (zero when ``key`` is None)."""
    return np.zeros(dim) if key is None else np.asarray(values.atVector(key), dtype=float) * unit


def _primary_point(values: gtsam.Values, keys: PrimaryKeys) -> tuple[np.ndarray, np.ndarray]:
    """``p = [s, m]`` (9,) and ``b_g`` (3,) in SI at ``values``."""
    p = np.concatenate([_vector(values, keys.s, 3, S_UNIT), _vector(values, keys.m, 6, M_UNIT)])
    return p, _vector(values, keys.b_g, 3, BG_UNIT)


def _primary_blocks(keys: PrimaryKeys, d_p: np.ndarray, d_b: np.ndarray) -> list[np.ndarray]:
    """Blocks in the order of :meth:`PrimaryKeys.keys` (key units) from SI ``d/dp``, ``d/db``."""
    blocks = [d_p[:, :3] * S_UNIT, d_b * BG_UNIT]
    if keys.m is not None:
        blocks.append(d_p[:, 3:] * M_UNIT)
    return blocks


def _secondary_blocks(keys: SecondaryKeys, d_sh: np.ndarray, d_bh: np.ndarray) -> list:
    """Blocks of the present secondary keys (key units) from SI ``d/ds_h``, ``d/db_h``."""
    pairs = ((keys.s_h, d_sh * SH_UNIT), (keys.b_h, d_bh * BH_UNIT))
    return [np.reshape(d, (-1, 1)) for k, d in pairs if k is not None]


def _measurement_blocks(
    rows: Rows, primary: PrimaryKeys, secondary: SecondaryKeys | None
) -> list[np.ndarray]:
    """Blocks ``[R_k, R_k1, *primary, *secondary]`` (key units) of measurement-space rows of
    one interval."""
    J = rows.jacobians
    blocks = [J[THETA_A][0], J[THETA_B][0], *_primary_blocks(primary, J[P][0], J[B_G][0])]
    if secondary is not None:
        blocks += _secondary_blocks(secondary, J[S_H][0, :, 0], J[B_H][0, :, 0])
    return blocks


def _measurement_rows(
    values: gtsam.Values,
    key_k: int,
    key_k1: int,
    primary: PrimaryKeys,
    interval: GyroInterval,
    secondary: SecondaryKeys | None = None,
    noise: tuple[np.ndarray, float, float] | None = None,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Measurement-space gyro rows (3) and, with ``secondary`` and the noise figures
    ``noise = (axis_b, arw_primary, arw_secondary)``, the secondary row (1) of
    :mod:`diacube.factors.measurement_space` at ``values``, with their blocks."""
    p, b = _primary_point(values, primary)
    R_k = values.atRot3(key_k).matrix()[None]
    R_k1 = values.atRot3(key_k1).matrix()[None]
    gyro = gyro_rows(
        interval.pre, R_k, R_k1, p[None], b[None], interval.p_pre, interval.b_pre[None],
        interval.earth_rotation(),
    )  # fmt: skip
    if secondary is None:
        rows = primary_measurement_rows(gyro, p[None])
        return rows.residual[0], _measurement_blocks(rows, primary, None)
    s_h = _vector(values, secondary.s_h, 1, SH_UNIT)[0]
    b_h = _vector(values, secondary.b_h, 1, BH_UNIT)[0]
    delta = delta_rows(
        np.array([interval.H]), interval.W[None], interval.pre.dT, p[None], b[None], s_h, b_h,
        *noise,
    )  # fmt: skip
    axis_b = noise[0]
    rows = measurement_space_rows(gyro, delta, interval.pre.cross_h, p[None], s_h, axis_b)
    return rows.residual[0], _measurement_blocks(rows, primary, secondary)


def _delta(
    interval: GyroInterval,
    p: np.ndarray,
    b: np.ndarray,
    s_h: float,
    b_h: float,
    axis_b: np.ndarray,
    arw_primary_radprs: float,
    arw_secondary_radprs: float,
) -> DeltaLinear:
    """:func:`diacube.factors.delta.delta_residual` of this one interval."""
    return delta_residual(
        np.array([interval.H]), interval.W[None], interval.pre.dT, p, b[None], s_h, b_h,
        axis_b, arw_primary_radprs, arw_secondary_radprs,
    )  # fmt: skip


def _delta_rows(
    values: gtsam.Values,
    primary: PrimaryKeys,
    secondary: SecondaryKeys,
    interval: GyroInterval,
    *noise: float | np.ndarray,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Delta residual (1,) and blocks ``[*primary, *secondary]`` at ``values``."""
    p, b = _primary_point(values, primary)
    s_h = _vector(values, secondary.s_h, 1, SH_UNIT)[0]
    b_h = _vector(values, secondary.b_h, 1, BH_UNIT)[0]
    d = _delta(interval, p, b, s_h, b_h, *noise)
    blocks = _primary_blocks(primary, d.J_p, d.J_b)
    return d.r, blocks + _secondary_blocks(secondary, d.J_sh, d.J_bh)


def _delta_variance(interval: GyroInterval, *noise: float | np.ndarray) -> float:
    """Noise variance of the delta residual (independent of the point), rad^2."""
    return float(_delta(interval, np.zeros(9), np.zeros(3), 0.0, 0.0, *noise).var[0])


def _gaussian(cov: np.ndarray) -> gtsam.noiseModel.Gaussian:
    """Full Gaussian noise model of ``cov`` (GTSAM's 'smart' default takes every entry below
    1e-9 as zero, i.e. every rad^2 covariance here as diagonal)."""
    return gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, dtype=float), False)


def _custom(noise: gtsam.noiseModel.Base, keys: Sequence[int], rows) -> gtsam.CustomFactor:
    """CustomFactor whose callback is ``rows(values) -> (residual, blocks in key order)``."""

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        r, blocks = rows(values)
        if H is not None:
            for i, B in enumerate(blocks):
                H[i] = np.asarray(B, dtype=float)
        return np.asarray(r, dtype=float)

    return gtsam.CustomFactor(noise, gtsam.KeyVector(list(keys)), error)


def gyro_factor(
    key_k: int, key_k1: int, primary: PrimaryKeys, interval: GyroInterval
) -> gtsam.CustomFactor:
    """Gyro factor between ``R_nb`` at two keyframes over (s, b_g[, m]) (docs/design.md §3),
    in measurement space (:mod:`diacube.factors.measurement_space`).

    ``r = C(p)^-1 Log((dR Exp(u))^T R_k^T Exp(omega_ie_n dT) R_k1)``, ``u = J_p (p - p_pre)
    + J_b (b - b_pre)``, ``C(p) = I + diag(s) + M``: the residual of the measured primary
    angle, whose p-regressor is the states' rotation, not the noisy angle; noise: the
    preintegrated ARW covariance ``interval.pre.cov``. Keys in order: ``key_k, key_k1, s,
    b_g[, m]``.
    """
    noise = _gaussian(np.asarray(interval.pre.cov[0]))

    def rows(values):
        return _measurement_rows(values, key_k, key_k1, primary, interval)

    return _custom(noise, [key_k, key_k1, *primary.keys()], rows)


def delta_factor(
    primary: PrimaryKeys,
    secondary: SecondaryKeys,
    interval: GyroInterval,
    axis_b: np.ndarray,
    arw_primary_radprs: float,
    arw_secondary_radprs: float,
) -> gtsam.CustomFactor:
    """Delta factor of one interval over (s, b_g[, m], s_h, b_h) (patent eq. 3).

    ``r = (1 + s_h) H - b_h T - a_b^T (W + G(W) p - b_g T)``, noise variance
    ``(sigma_h^2 + sigma_p^2) T``. Alone it ignores that its primary noise is the gyro
    factor's (correlation ``interval.pre.cross_h``); next to a gyro factor of the same
    interval use :func:`gyro_delta_factor`. Its p-regressor is the raw primary angle ``W``,
    which carries the same noise as the residual: where the rotation per interval is below
    that noise (a staring carrier) it pulls ``1 + s`` toward 0 (errors in variables,
    docs/estimator_consistency.md §9). Keys in order: ``s, b_g[, m][, s_h][, b_h]``.
    """
    noise_figures = (axis_b, arw_primary_radprs, arw_secondary_radprs)
    var = _delta_variance(interval, *noise_figures)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(np.sqrt(var)))

    def rows(values):
        return _delta_rows(values, primary, secondary, interval, *noise_figures)

    return _custom(noise, [*primary.keys(), *secondary.keys()], rows)


def gyro_delta_factor(
    key_k: int,
    key_k1: int,
    primary: PrimaryKeys,
    secondary: SecondaryKeys,
    interval: GyroInterval,
    axis_b: np.ndarray,
    arw_primary_radprs: float,
    arw_secondary_radprs: float,
) -> gtsam.CustomFactor:
    """Gyro and delta factor of one interval with their joint noise, in measurement space
    (docs/design.md §3, :mod:`diacube.factors.measurement_space`).

    Residual ``[C(p)^-1 r_gyro (3), (r_delta - a_b^T r_gyro) / (1 + s_h) (1)]``, ``r_gyro``
    the gyro residual before ``C(p)^-1`` (:func:`gyro_factor`), ``r_delta`` that of
    :func:`delta_factor`: the
    primaries in measurement space and the secondary against the attitude states, so that
    no p-regressor carries the primaries' noise. Noise ``T0 [[Sigma, c], [c^T, var]] T0^T``,
    ``T0 = [[I, 0], [-a_b^T, 1]]``, ``c = interval.pre.cross_h``: the raw noises, nearly
    uncorrelated (the stacked raw residuals share the primary noise with correlation
    ``sigma_p / sqrt(sigma_p^2 + sigma_h^2)``, which two independent factors would count
    twice). This is what the diacube smoothers use. Keys in order:
    ``key_k, key_k1, s, b_g[, m][, s_h][, b_h]``.
    """
    pre = interval.pre
    noise_figures = (axis_b, arw_primary_radprs, arw_secondary_radprs)
    var = _delta_variance(interval, *noise_figures)
    noise = _gaussian(raw_noise_covariance(pre.cov, pre.cross_h, np.array([var]), axis_b)[0])

    def rows(values):
        return _measurement_rows(values, key_k, key_k1, primary, interval, secondary, noise_figures)

    return _custom(noise, [key_k, key_k1, *primary.keys(), *secondary.keys()], rows)


def epsilon_noise(cov_c_rad2: np.ndarray) -> np.ndarray:
    """Residual covariance of a camera measurement: the measurement's own ``C`` (3, 3)
    (:func:`diacube.factors.epsilon.epsilon_residual`: the noise enters additively)."""
    return np.asarray(cov_c_rad2, dtype=float)


def epsilon_factor(
    key_i: int,
    key_j: int,
    key_f_e: int | None,
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    R_bc: np.ndarray,
    robust_loss: str = "none",
    robust_threshold: float = 3.0,
) -> gtsam.CustomFactor:
    """Epsilon factor between ``R_nb`` at the reference and test times over f_e (patent eq. 7-8).

    ``r = F(f_e)^-1 Log(R_bc^T R_i^T R_j R_bc) - theta_meas``, ``F = diag(1 + f_e,
    1 + f_e, 1)``; noise: the frontend covariance ``cov_c_rad2`` (camera frame),
    :func:`epsilon_noise`, wrapped in GTSAM's Huber or Cauchy M-estimator
    at ``robust_threshold`` (whitened-norm sigmas) unless ``robust_loss`` is 'none'.
    ``key_f_e`` None holds the focal error at zero. Keys in order: ``key_i, key_j[, f_e]``.
    """
    if robust_loss not in LOSSES:
        raise ConfigError(
            f"unknown robust loss {robust_loss!r} (choose from {', '.join(LOSSES)})",
            field="robust_loss",
        )
    noise = _gaussian(epsilon_noise(cov_c_rad2))
    if robust_loss == "huber":
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(robust_threshold), noise
        )
    elif robust_loss == "cauchy":
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Cauchy.Create(robust_threshold), noise
        )
    keys = [key_i, key_j] + ([key_f_e] if key_f_e is not None else [])

    def rows(values):
        R_i = values.atRot3(key_i).matrix()[None]
        R_j = values.atRot3(key_j).matrix()[None]
        f_e = float(_vector(values, key_f_e, 1, FE_UNIT)[0])
        r, J_i, J_j, J_f, _ = epsilon_residual(
            R_i, R_j, theta_meas_c[None], cov_c_rad2[None], f_e, R_bc
        )
        blocks = [J_i[0], J_j[0]] + ([J_f[0][:, None] * FE_UNIT] if key_f_e is not None else [])
        return r[0], blocks

    return _custom(noise, keys, rows)
