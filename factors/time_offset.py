"""Epsilon evaluated at the exposure times: the camera-to-gyro time offset (docs/design.md §3).

An image stamped ``t`` was exposed at primary time ``t - tau`` (``tau``: the camera latency,
:mod:`diacube.sensors`). With ``phi = int_{t - tau}^{t} omega dt`` the corrected body
rotation over the latency (``Delta = Exp(phi)``), the attitude at exposure is
``R_nb(t - tau) = Exp(omega_ie_n tau) R_nb(t) Exp(-phi)``; the Earth-rate factor is the same
for the reference and the test image and cancels in ``R_i^T R_j``, so the epsilon residual
(:func:`diacube.factors.epsilon.epsilon_residual`) is taken at ``G = R_nb(t) Exp(-phi)``.

Jacobians: a right perturbation ``R Exp(x)`` is ``G Exp(Exp(phi) x)``, so ``dr/dx =
dr/dG Exp(phi)``. A longer latency ``tau + d`` extends the rotation at its start,
``Delta(tau + d) = Exp(omega_a d) Delta(tau)`` with ``omega_a`` the corrected rate at
``t - tau``, so ``G -> G Exp(-omega_a d)`` and
``dr/dtau = -(dr/dG_i omega_a,i + dr/dG_j omega_a,j)``: the Jacobian runs through the gyro
rate (zero at rest, where the offset is unobservable).

The smoothers' regressor ``omega_a`` (docs/estimator_consistency.md §17): the held sample at
``t - tau`` is mostly angle-random-walk noise where the carrier barely turns, and that noise
is also in the residual through ``phi`` (errors in variables). They take instead the rate
predicted from the samples around the exposure, corrected and minus the drift state,
``C(p) w_hat - b_g`` (:func:`rate_instrument`: the window mean where the window is white
noise, the samples at ``t - tau`` where the rate varies faster than the window), an
instrument held where it is evaluated (the column is not differentiated in ``b_g``, ``p`` or
``tau``). The instrument is continuous in ``tau`` (the samples interpolated between their
centres, :func:`rate_between_samples_at`): with the held sample it jumped wherever
``t - tau`` crossed a sample stamp, so the Gauss-Newton fixed point in ``tau`` was not
unique under vibration and the smoothers ended where their path led them
(docs/estimator_consistency.md §23).
"""

import numpy as np

from diacube import so3
from diacube.factors.epsilon import epsilon_residual
from diacube.factors.rows import F_E, TAU_C, THETA_A, THETA_B, Rows
from diacube.streams import keep_pages, median_step, min_step

LATENCY_RATE_HALF_WINDOW_S = 0.1
"""Half width of the window of :func:`mean_rate_at` for the latency regressor: 40 samples of
the primaries at 200 Hz in all (stare 40 s, seeds 0-11, batch: tau_c ANEES 5.16 with the
held sample, docs/estimator_consistency.md §16-17)."""
NOISE_VAR_MARGIN_SE = 3.0
""":func:`rate_instrument` treats a window as white noise unless its sample variance exceeds
the noise variance by this many of its standard errors (``sqrt(2 / n)`` relative)."""


def shifted_epsilon_residual(
    R_i: np.ndarray,
    R_j: np.ndarray,
    phi_i: np.ndarray,
    phi_j: np.ndarray,
    omega_i: np.ndarray,
    omega_j: np.ndarray,
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    f_e: float,
    R_bc: np.ndarray,
):
    """Epsilon residual at the exposure times, and its Jacobians (module docstring).

    Args:
        R_i, R_j: attitudes at the reference and test image stamps (n, 3, 3).
        phi_i, phi_j: corrected body rotation vectors over ``[t - tau, t]`` (n, 3).
        omega_i, omega_j: corrected body rates at ``t - tau`` (n, 3), rad/s.
        theta_meas_c, cov_c_rad2, f_e, R_bc: as :func:`epsilon_residual`.

    Returns:
        ``r`` (n, 3), ``J_i``, ``J_j`` (n, 3, 3) for right perturbations of ``R_i``, ``R_j``,
        ``J_f`` (n, 3), ``J_tau`` (n, 3) per second of offset, covariance (n, 3, 3).
    """
    E_i, E_j = so3.exp(phi_i), so3.exp(phi_j)
    G_i = R_i @ np.swapaxes(E_i, -1, -2)
    G_j = R_j @ np.swapaxes(E_j, -1, -2)
    r, J_Gi, J_Gj, J_f, cov = epsilon_residual(G_i, G_j, theta_meas_c, cov_c_rad2, f_e, R_bc)
    J_tau = -np.einsum("nij,nj->ni", J_Gi, omega_i) - np.einsum("nij,nj->ni", J_Gj, omega_j)
    return r, J_Gi @ E_i, J_Gj @ E_j, J_f, J_tau, cov


def shifted_epsilon_rows(
    R_i: np.ndarray,
    R_j: np.ndarray,
    phi_i: np.ndarray,
    phi_j: np.ndarray,
    omega_i: np.ndarray,
    omega_j: np.ndarray,
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    f_e: float,
    R_bc: np.ndarray,
) -> Rows:
    """The 3 rows of n camera measurements at the exposure times (arguments of
    :func:`shifted_epsilon_residual`), on ``theta_a``, ``theta_b``, ``f_e`` and ``tau_c``."""
    r, J_i, J_j, J_f, J_tau, cov = shifted_epsilon_residual(
        R_i, R_j, phi_i, phi_j, omega_i, omega_j, theta_meas_c, cov_c_rad2, f_e, R_bc
    )
    jacobians = {THETA_A: J_i, THETA_B: J_j, F_E: J_f[:, :, None], TAU_C: J_tau[:, :, None]}
    return Rows(r, jacobians, cov)


def latency_rotation(
    t_s: np.ndarray, theta_cum: np.ndarray, t_query_s: np.ndarray, tau_s: float | np.ndarray
) -> np.ndarray:
    """``int_{t - tau}^{t} omega dt`` (n, 3) from the cumulative raw angle ``theta_cum``
    (N, 3) at the gyro stamps ``t_s`` (exact for held rates; negative ``tau`` integrates
    forward with the opposite sign). The rotation over a few samples is taken as the
    rotation vector of the angle sum: the commutator terms are of order ``|omega tau|^2``
    times the change of the rate direction."""
    t_query_s = np.asarray(t_query_s, dtype=float)
    return angle_at(t_s, theta_cum, t_query_s) - angle_at(t_s, theta_cum, t_query_s - tau_s)


def angle_at(t_s: np.ndarray, theta_cum: np.ndarray, t_query_s: np.ndarray) -> np.ndarray:
    """``theta_cum`` linearly interpolated at ``t_query_s`` (clipped to the span), by binary
    search: no copy of the stream per query (the EKF asks once per measurement)."""
    q = np.clip(t_query_s, t_s[0], t_s[-1])
    k = np.clip(np.searchsorted(t_s, q, side="right") - 1, 0, len(t_s) - 2)
    frac = (q - t_s[k]) / (t_s[k + 1] - t_s[k])
    return theta_cum[k] + (theta_cum[k + 1] - theta_cum[k]) * frac[:, None]


def cumulative_angle(t_s: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``theta[k] = sum_{l < k} omega[l] (t[l+1] - t[l])`` (N, 3): the raw angle at each stamp
    under the hold convention."""
    dt = np.diff(t_s)
    return np.concatenate([np.zeros((1, omega.shape[1])), np.cumsum(omega[:-1] * dt[:, None], 0)])


def stamp_steps(t_s: np.ndarray, drop_pages=keep_pages) -> tuple[float, float]:
    """Median and smallest step of the stamps ``t_s``, s (the windows of
    :func:`mean_rate_at` and :func:`rate_instrument`; passes over the steps a block at a
    time, :func:`diacube.streams.median_step`, done once per stream by the caller, which
    passes ``drop_pages`` for a file-backed ``t_s``)."""
    return median_step(t_s, drop_pages), min_step(t_s, drop_pages)


def mean_rate_at(
    t_s: np.ndarray,
    theta_cum: np.ndarray,
    t_query_s: np.ndarray,
    half_window_s: float,
    min_step_s: float,
) -> np.ndarray:
    """Mean raw rate (n, 3) over ``[t - h, t + h]`` clipped to the span of the stamps:
    ``(theta(b) - theta(a)) / (b - a)`` from the cumulative raw angle ``theta_cum`` (N, 3) at
    ``t_s`` (the window is shortened at the ends of the log, not padded with zeros), the span
    at least the smallest stamp step ``min_step_s`` (:func:`stamp_steps`)."""
    t_query_s = np.asarray(t_query_s, dtype=float)
    a = np.clip(t_query_s - half_window_s, t_s[0], t_s[-1])
    b = np.clip(t_query_s + half_window_s, t_s[0], t_s[-1])
    span = np.maximum(b - a, min_step_s)
    return (angle_at(t_s, theta_cum, b) - angle_at(t_s, theta_cum, a)) / span[:, None]


def rate_instrument(
    t_s: np.ndarray,
    omega: np.ndarray,
    theta_cum: np.ndarray,
    theta_sq_cum: np.ndarray,
    t_query_s: np.ndarray,
    half_window_s: float,
    noise_var: float,
    steps_s: tuple[float, float],
) -> np.ndarray:
    """The rate at ``t_query_s`` predicted from the raw samples around it (n, 3), per axis
    ``w_bar + k (w_t - w_bar)``: ``w_bar`` the window mean (:func:`mean_rate_at`), ``w_t``
    the samples interpolated at ``t`` (:func:`rate_between_samples_at`, continuous in
    ``t``, unlike the held sample), ``k = max(0, 1 - c noise_var / v)``, ``v`` the samples' variance over
    the window and ``c = 1 + NOISE_VAR_MARGIN_SE sqrt(2 / n)`` for its ``n`` samples (the
    shrinkage of a noisy regressor toward its smooth part, the noise variance taken
    ``NOISE_VAR_MARGIN_SE`` standard errors of ``v`` high: ``k = 0`` where the window is
    white noise, ``k ~ 1`` where the rate varies faster than the window, e.g. vibration).

    Args:
        omega: raw rates (N, 3) at ``t_s``; ``theta_cum``, ``theta_sq_cum``: cumulative
            :func:`cumulative_angle` of ``omega`` and of ``omega**2``.
        noise_var: variance of one raw sample's white noise, (rad/s)^2 (``ARW^2 / dt``).
        steps_s: the median and the smallest step of ``t_s``, s (:func:`stamp_steps`).
    """
    median_step, min_step = steps_s
    mean = mean_rate_at(t_s, theta_cum, t_query_s, half_window_s, min_step)
    var = mean_rate_at(t_s, theta_sq_cum, t_query_s, half_window_s, min_step) - mean**2
    n = 2.0 * half_window_s / median_step
    c = 1.0 + NOISE_VAR_MARGIN_SE * np.sqrt(2.0 / n)
    k = np.clip(1.0 - c * noise_var / np.maximum(var, np.finfo(float).tiny), 0.0, 1.0)
    return mean + k * (rate_between_samples_at(t_s, omega, t_query_s) - mean)


def rate_between_samples_at(
    t_s: np.ndarray, omega: np.ndarray, t_query_s: np.ndarray
) -> np.ndarray:
    """The held rates (N, 3) interpolated linearly between the centres of their intervals
    ``(t_k + t_k+1) / 2`` at ``t_query_s`` (n, 3); the first and last centres' rates beyond
    them. Continuous in ``t_query_s``, where :func:`rate_at` steps at every stamp."""
    t_query_s = np.asarray(t_query_s, dtype=float)
    n = len(t_s)
    if n < 3:
        return rate_at(t_s, omega, t_query_s)
    k = np.clip(np.searchsorted(t_s, t_query_s, side="right") - 1, 0, n - 2)
    before_centre = t_query_s < 0.5 * (t_s[k] + t_s[k + 1])
    lo = np.clip(np.where(before_centre, k - 1, k), 0, n - 3)
    c_lo = 0.5 * (t_s[lo] + t_s[lo + 1])
    c_hi = 0.5 * (t_s[lo + 1] + t_s[lo + 2])
    f = np.clip((t_query_s - c_lo) / (c_hi - c_lo), 0.0, 1.0)[:, None]
    return omega[lo] + f * (omega[lo + 1] - omega[lo])


def rate_at(t_s: np.ndarray, omega: np.ndarray, t_query_s: np.ndarray) -> np.ndarray:
    """Held rate at ``t_query_s`` (n, 3): the sample whose interval contains it."""
    k = np.clip(np.searchsorted(t_s, t_query_s, side="right") - 1, 0, len(t_s) - 1)
    return omega[k]
