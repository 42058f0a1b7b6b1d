"""Error metrics shared by the summary, the report and the benchmark suite (docs/design.md §6).

Attitude error as a rotation vector in the navigation frame (NED):
``e_n = Log(R_nb_est R_nb_true^T)`` (a left error, in n: north, east, down components, and
its angle ``|e_n|``). Euler-angle differences are not an attitude error: they mix axes during
turns and blow up near 90 deg pitch. The maintenance figure is the error of the attitude
relative to the start, ``Log((R_true0^T R_true)^T (R_est0^T R_est))`` (in body axes).

Without accelerometers, a rotation about the Earth's spin axis is observable only through the
initial-attitude prior: :func:`earth_axis_n` gives that direction in NED.

Consistency: the normalised estimation error squared ``NEES = e^T P^-1 e`` of an n-dof
estimate; the average over N independent trials, times N, is chi-square with N n dof when the
covariance is honest (:func:`average_nees_interval`).
"""

import numpy as np
from scipy.special import gammaincinv

from diacube import so3


def attitude_error_n(R_nb_est: np.ndarray, R_nb_true: np.ndarray) -> np.ndarray:
    """Rotation-vector attitude error in NED, rad: ``Log(R_est R_true^T)``, shape (..., 3)."""
    R_err = np.einsum("...ij,...kj->...ik", R_nb_est, R_nb_true)
    return so3.log(R_err)


def relative_attitude_error(
    R_nb_est: np.ndarray,
    R_nb_true: np.ndarray,
    *,
    R_nb_est0: np.ndarray | None = None,
    R_nb_true0: np.ndarray | None = None,
) -> np.ndarray:
    """Error of the attitude relative to the first sample, rad, body axes, shape (N, 3):
    ``Log((R_true0^T R_true)^T (R_est0^T R_est))``; ``R_nb_est0`` and ``R_nb_true0`` (3, 3)
    give the start when the series is passed block by block (default: its first sample)."""
    R_est0 = R_nb_est[0] if R_nb_est0 is None else R_nb_est0
    R_true0 = R_nb_true[0] if R_nb_true0 is None else R_nb_true0
    rel_true = np.einsum("ji,njk->nik", R_true0, R_nb_true)
    rel_est = np.einsum("ji,njk->nik", R_est0, R_nb_est)
    return so3.log(np.einsum("nji,njk->nik", rel_true, rel_est))


def relative_attitude_covariance(
    R_nb0: np.ndarray, R_nb: np.ndarray, P_joint_att_rad2: np.ndarray
) -> np.ndarray:
    """Covariance (3, 3) of :func:`relative_attitude_error` at one sample, body axes.

    With right perturbations ``R_true = R_est Exp(dtheta)`` at the start (``dtheta_0``) and
    at the sample (``dtheta``), ``R_est0^T R_est = Exp(dtheta_0) R_true0^T R_true Exp(-dtheta)``,
    so the relative error is ``Log(Exp(A dtheta_0) Exp(-dtheta)) ~ A dtheta_0 - dtheta`` with
    ``A = R_nb^T R_nb0``, and its covariance
    ``A P_00 A^T + P_11 - A P_01 - P_10 A^T``.

    Args:
        R_nb0, R_nb: attitudes at the start and at the sample (3, 3).
        P_joint_att_rad2: joint covariance (6, 3 + 3) of ``[dtheta_0, dtheta]``, rad^2.
    """
    P = np.asarray(P_joint_att_rad2, dtype=float)
    A = np.asarray(R_nb, float).T @ np.asarray(R_nb0, float)
    P00, P01, P11 = P[:3, :3], P[:3, 3:], P[3:, 3:]
    cov = A @ P00 @ A.T + P11 - A @ P01 - P01.T @ A.T
    return 0.5 * (cov + cov.T)


def earth_axis_n(latitude_rad: float) -> np.ndarray:
    """Unit vector of the Earth's spin axis in NED at ``latitude_rad``: ``[cos L, 0, -sin L]``."""
    return np.array([np.cos(latitude_rad), 0.0, -np.sin(latitude_rad)])


def ned_covariance_rad2(R_nb: np.ndarray, P_att_rad2: np.ndarray) -> np.ndarray:
    """Covariance of the NED attitude error from the body-perturbation covariance.

    With ``R_nb_true = R_nb Exp(dtheta_b)`` (diacube.results),
    ``e_n = Log(R_nb R_nb_true^T) = -R_nb dtheta_b``, so ``P_n = R_nb P R_nb^T``.
    Shapes (..., 3, 3).
    """
    R_nb = np.asarray(R_nb, dtype=float)
    return R_nb @ np.asarray(P_att_rad2, dtype=float) @ np.swapaxes(R_nb, -1, -2)


def earth_axis_sigma_rad(R_nb: np.ndarray, P_att_rad2: np.ndarray, latitude_rad: float):
    """1-sigma of the attitude error along the Earth's spin axis ``u`` (NED,
    :func:`earth_axis_n`): ``sqrt(u^T P_n u)`` per keyframe, rad."""
    u = earth_axis_n(latitude_rad)
    P_n = ned_covariance_rad2(R_nb, P_att_rad2)
    return np.sqrt(np.maximum(np.einsum("i,...ij,j->...", u, P_n, u), 0.0))


def nees(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``e^T P^-1 e`` per row: ``error`` (..., n), ``cov`` (..., n, n)."""
    error = np.asarray(error, dtype=float)
    sol = np.linalg.solve(cov, error[..., None])[..., 0]
    return np.einsum("...i,...i->...", error, sol)


def average_nees_interval(n_trials: int, dof: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` interval of the AVERAGE NEES over ``n_trials`` trials of ``dof``
    each: ``chi2.ppf([a, 1 - a], N dof) / N``."""
    a = (1.0 - level) / 2.0
    k = n_trials * dof
    # chi2.ppf(q, k) = 2 gammaincinv(k / 2, q) (scipy.special: scipy.stats costs ~1 s to import).
    return (
        float(2.0 * gammaincinv(0.5 * k, a) / n_trials),
        float(2.0 * gammaincinv(0.5 * k, 1.0 - a) / n_trials),
    )


def mean_in_standard_errors(errors: np.ndarray) -> np.ndarray:
    """Mean error over trials (axis 0) in units of its standard error, ``mean / (std/sqrt N)``
    (0 where the spread is 0)."""
    errors = np.asarray(errors, dtype=float)
    n = errors.shape[0]
    se = errors.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(errors.shape[1:])
    mean = errors.mean(axis=0)
    return np.divide(mean, se, out=np.zeros_like(mean), where=se > 0)
