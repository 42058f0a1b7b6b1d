"""Overlapping Allan deviation of gyro rates and the standard noise-term fit (IEEE Std 952-1997).

With ``theta`` the cumulative angle (``theta_0 = 0``, ``theta_j = dt sum_{i<j} omega_i``, N + 1
points for N rate samples) and cluster time ``tau = m dt`` (IEEE Std 952, App. C, eq. C.10):

``AVAR(tau) = sum_{j=0}^{N-2m} (theta_{j+2m} - 2 theta_{j+m} + theta_j)^2 / (2 tau^2 (N - 2m + 1))``.

Noise terms and their slopes on the log-log ADEV curve (IEEE Std 952, App. C, Table C.1),
fitted by :func:`fit_noise`:

- angle random walk N: slope -1/2, ``ADEV(tau) = N / sqrt(tau)``, N read at tau = 1 s;
- bias instability B: the floor (slope 0), ``min ADEV = sqrt(2 ln 2 / pi) B = 0.664 B``;
- rate random walk K: slope +1/2, ``ADEV(tau) = K sqrt(tau / 3)``, K read at tau = 3 s.

The Allan deviation describes a gyro at rest: :func:`moving_windows` finds the windows of a
record where the rate changes by more than its noise explains (motion), which the analysis
must leave out.
"""

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from diacube.units import DPH, DPH_PER_RTH, DPRH

FLICKER_FLOOR = float(np.sqrt(2.0 * np.log(2.0) / np.pi))
"""``min ADEV / B`` for bias instability (0.664)."""
TAUS_PER_DECADE = 10
"""Density of the default log-spaced cluster times."""
MIN_DOMINANT_TAUS = 3
"""A fitted term counts as identified when it dominates the fit at this many taus."""
MIN_CLUSTERS = 20
"""Default largest tau: N / MIN_CLUSTERS samples (at least 20 independent clusters)."""


MOTION_WINDOW_S = 1.0
"""Window of the motion test, s."""
MOTION_SIGMAS = 10.0
"""A window moves when its mean rate departs from the record's median by more than this many
standard errors of its white noise (and more than MOTION_FLOOR_RADPS)."""
MOTION_FLOOR_RADPS = 0.2 * np.pi / 180.0
"""Smallest departure (0.2 deg/s) taken as motion, above MEMS bias wander over a record."""
MOTION_STD_RATIO = 3.0
"""A window also moves when its rate standard deviation exceeds this multiple of the white
sample noise (a back-and-forth motion whose mean stays put)."""


def moving_windows(
    t_s: np.ndarray, rate: np.ndarray, t_start_s: float, window_s: float = MOTION_WINDOW_S
) -> tuple[np.ndarray, float]:
    """Indices ``floor((t - t_start) / window_s)`` of the windows in which the gyro moves.

    The white sample noise is ``sigma = median_w std(diff(rate_w)) / sqrt(2)`` (first
    differences cancel a slow rate); a window w with n_w samples moves when, on any axis,
    ``|mean_w - median_w(mean_w)| > max(MOTION_SIGMAS sigma / sqrt(n_w), MOTION_FLOOR_RADPS)``
    or ``std_w > max(MOTION_STD_RATIO sigma, MOTION_FLOOR_RADPS)``.

    Args:
        t_s: sample times, s, (N,), increasing.
        rate: rates, rad/s, (N,) or (N, k).
        t_start_s: time of window 0, s.
        window_s: window length, s.

    Returns:
        ``(indices, peak_radps)``: sorted moving window indices and the largest departure of
        a window mean from the median, rad/s.
    """
    x = np.asarray(rate, dtype=float)
    x = x[:, None] if x.ndim == 1 else x
    window = np.floor((np.asarray(t_s) - t_start_s) / window_s).astype(np.int64)
    starts = np.flatnonzero(np.diff(window, prepend=window[0] - 1))
    ends = np.append(starts[1:], len(window))
    keep = (ends - starts) >= 3
    starts, ends = starts[keep], ends[keep]
    if len(starts) == 0:
        return np.zeros(0, np.int64), 0.0
    means = np.array([x[a:b].mean(axis=0) for a, b in zip(starts, ends, strict=True)])
    stds = np.array([x[a:b].std(axis=0) for a, b in zip(starts, ends, strict=True)])
    diff_std = np.array(
        [np.diff(x[a:b], axis=0).std(axis=0) for a, b in zip(starts, ends, strict=True)]
    )
    sigma = np.median(diff_std, axis=0) / np.sqrt(2.0)
    n = (ends - starts)[:, None]
    departure = np.abs(means - np.median(means, axis=0))
    bound = np.maximum(MOTION_SIGMAS * sigma / np.sqrt(n), MOTION_FLOOR_RADPS)
    moving = (departure > bound).any(axis=1) | (
        stds > np.maximum(MOTION_STD_RATIO * sigma, MOTION_FLOOR_RADPS)
    ).any(axis=1)
    return window[starts[moving]], float(departure.max())


@dataclass(frozen=True)
class NoiseFit:
    """Noise terms read from one Allan-deviation curve, data-sheet units; None where the curve
    shows no such slope region.

    Attributes:
        arw_dprh: angle random walk, deg/sqrt(h).
        bias_instability_dph: bias instability, deg/h.
        rate_rw_dph_per_rth: rate random walk, deg/h/sqrt(h).
        bias_instability_tau_s: cluster time of the floor, s (None with B).
    """

    arw_dprh: float | None
    bias_instability_dph: float | None
    rate_rw_dph_per_rth: float | None
    bias_instability_tau_s: float | None = None


def default_cluster_sizes(n_samples: int) -> np.ndarray:
    """Log-spaced distinct cluster sizes m from 1 to ``n_samples // MIN_CLUSTERS``."""
    m_max = max(1, n_samples // MIN_CLUSTERS)
    n = max(1, int(np.ceil(np.log10(m_max) * TAUS_PER_DECADE)) + 1)
    return np.unique(np.round(np.logspace(0.0, np.log10(m_max), n)).astype(int))


def overlapping_adev(
    rate: np.ndarray, rate_hz: float, taus_s: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation of rate samples (module docstring equation).

    Args:
        rate: rate samples at a constant rate, any unit (rad/s in, rad/s out), (N,) or (N, k).
        rate_hz: sample rate, Hz.
        taus_s: cluster times, s; each is rounded to a whole number of samples m with
            ``1 <= m <= (N - 1) / 2`` (others are dropped). Default log-spaced up to
            ``N / MIN_CLUSTERS`` samples.

    Returns:
        ``(taus_s, adev)``: the cluster times used (M,) and the deviations, (M,) or (M, k),
        in the unit of ``rate``.

    Raises:
        ValueError: fewer than 3 samples or no usable tau.
    """
    rate = np.asarray(rate, dtype=float)
    single = rate.ndim == 1
    x = rate[:, None] if single else rate
    n = len(x)
    if n < 3:
        raise ValueError(f"Allan deviation needs at least 3 samples, got {n}")
    dt = 1.0 / rate_hz
    if taus_s is None:
        m = default_cluster_sizes(n)
    else:
        m = np.unique(np.round(np.asarray(taus_s, dtype=float) * rate_hz).astype(int))
    m = m[(m >= 1) & (2 * m <= n - 1)]
    if len(m) == 0:
        raise ValueError("no cluster time between one sample and half the record")
    theta = np.zeros((n + 1, x.shape[1]))
    np.cumsum((x - x.mean(axis=0)) * dt, axis=0, out=theta[1:])
    avar = np.empty((len(m), x.shape[1]))
    for i, mi in enumerate(m):
        d = theta[2 * mi :] - 2.0 * theta[mi:-mi] + theta[: n + 1 - 2 * mi]
        avar[i] = np.sum(d * d, axis=0) / (2.0 * (mi * dt) ** 2 * (n + 1 - 2 * mi))
    adev = np.sqrt(avar)
    return m * dt, adev[:, 0] if single else adev


def fit_noise(taus_s: np.ndarray, adev: np.ndarray, n_samples: int | None = None) -> NoiseFit:
    """Angle random walk, bias instability and rate random walk from one ADEV curve.

    Weighted non-negative least squares of the Allan variance on the three standard terms
    (IEEE Std 952-1997, App. C, eq. C.23-C.25, Table C.1):
    ``AVAR(tau) = N^2 / tau + (0.664 B)^2 + K^2 tau / 3``,
    i.e. the -1/2 slope (N = the line's value at tau = 1 s), the floor (min ADEV = 0.664 B)
    and the +1/2 slope (K = the line's value at tau = 3 s), fitted on all points at once so
    a noisy floor is not read at its lowest fluctuation. Residuals are relative and weighted
    by ``sqrt(clusters)`` (``n_samples / m``; equal weights when ``n_samples`` is None). A
    term is reported only where the curve shows it: where it is the largest of the three
    at ``MIN_DOMINANT_TAUS`` measured taus at least; otherwise it is None.

    Args:
        taus_s: cluster times, s, (M,), increasing (from :func:`overlapping_adev`).
        adev: Allan deviation of one gyro axis, rad/s, (M,).
        n_samples: number of rate samples behind the curve (for the weights).

    Returns:
        The fit in data-sheet units; ``bias_instability_tau_s`` is the tau of the fitted
        curve's minimum within the measured range.
    """
    taus = np.asarray(taus_s, dtype=float)
    adev = np.asarray(adev, dtype=float)
    if taus.ndim != 1 or adev.shape != taus.shape or len(taus) < 3:
        raise ValueError("fit_noise needs matching 1-D taus and adev with at least 3 points")
    if np.any(adev <= 0.0) or not np.all(np.isfinite(adev)):
        raise ValueError("fit_noise needs positive, finite Allan deviations")
    avar = adev * adev
    basis = np.column_stack([1.0 / taus, np.ones_like(taus), taus / 3.0])
    clusters = np.ones_like(taus) if n_samples is None else n_samples * taus[0] / taus
    weight = np.sqrt(clusters) / avar
    coef, _ = nnls(basis * weight[:, None], avar * weight)
    terms = basis * coef
    largest_at = np.bincount(np.argmax(terms, axis=1), minlength=3)
    shown = (largest_at >= MIN_DOMINANT_TAUS) & (coef > 0.0)
    model = terms.sum(axis=1)
    return NoiseFit(
        arw_dprh=float(np.sqrt(coef[0]) / DPRH) if shown[0] else None,
        bias_instability_dph=float(np.sqrt(coef[1]) / FLICKER_FLOOR / DPH) if shown[1] else None,
        rate_rw_dph_per_rth=float(np.sqrt(coef[2]) / DPH_PER_RTH) if shown[2] else None,
        bias_instability_tau_s=float(taus[np.argmin(model)]) if shown[1] else None,
    )
