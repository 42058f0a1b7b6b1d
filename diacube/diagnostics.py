"""Diagnostics after a solve: does the data contradict the model? (docs/design.md §2-§3)

Three tests on an estimation result, each finding one line naming the sensor, the figure,
the likely cause and the config key to look at:

- **Residual families** (post-fit, normalised by the declared noise), each with a
  chi-square test overall and per time segment (:func:`chi2_family`):

  - ``delta``, the secondary against the primaries (docs/design.md §3, patent eq. 5):
    ``r_k = a_b . omega_corr_b(t_k) - ((1 + s_h) omega_h,k - b_h)`` at the secondary samples,
    with ``omega_corr_b`` the corrected primaries (interpolated to ``t_k``) and the
    per-sample white-noise variance ``sigma_k^2 = N_p^2 f_p + N_h^2 f_h`` (ARW N in
    rad/sqrt(s), sample rates f);
  - ``epsilon``, the camera against the corrected gyro (docs/design.md §3, patent eq. 7-8):
    ``r_j = F^-1 Log(R_bc^T R_bi_bj R_bc) - theta_meas_c``, ``F = diag(1 + f_e, 1 + f_e, 1)``
    (the epsilon factor's residual, factors/epsilon.py), with
    the body rotation between the two images integrated from the corrected primaries,
    ``R_bi_bj = Exp(-R_nb_i^T omega_ie_n (t_j - t_i)) Q_i^T Q_j``,
    ``Q_k+1 = Q_k Exp(omega_corr_b,k dt_k)`` (so a filter's update jumps do not count), and
    covariance ``C_j + N_p^2 (t_j - t_i) I + J var(f_e) J^T``, ``J = (theta_x, theta_y, 0)``
    (measurement, the gyro's angle random walk between the two images, and the focal
    error's remaining uncertainty: its prior where the estimator only considers it);
    ``t_i``, ``t_j`` are the exposure times, the stamps minus the estimated camera latency
    ``tau_c`` where the estimator estimates it (docs/design.md §3).

  A family fails when its chi-square p-value is below ``alpha`` AND its RMS normalised
  residual exceeds ``noise_ratio_max`` (so that millions of samples do not turn a 5 %
  noise mismatch into an alarm), and also when the residuals are far BELOW their noise
  (lower-tail p below ``alpha`` and RMS under ``noise_ratio_min``): an estimate better
  than its noise allows means the fit is degenerate (scale factors near -1 absorb the
  measurement: 0.08x its noise in the collapse case). The lower bound sits well below 1
  because conservative covariances are healthy: the frontend's per-reference shared error is
  added to each measurement, so a correct fit reads 0.6-0.9x per measurement.
- **Prior conflict** per constant error term: ``z = estimate / prior_sigma`` (the priors
  are zero-mean); ``|z| > prior_conflict_sigmas`` says the data pull the estimate far
  outside its prior: the prior is too narrow (the estimate is shrunk toward it).
- **Range**: a scale factor with ``|s| > scale_factor_bound`` (30 % by default) is outside
  the model's range (a small-error model): an error, not an estimate (a gyro on the wrong
  axis, in the wrong units or of the wrong sign makes ``s`` run toward -1).

Attitude about the Earth's spin axis is observable only through the initial attitude prior
(no accelerometers); no test here can detect an error of that prior.
"""

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy.special import chdtr, chdtrc

from diacube import so3
from diacube.frames import earth_rate_n
from diacube.relative_rotations import RelativeRotations
from diacube.results import EstimationResult, KeyframeStates
from diacube.sensors import SensorSpec
from diacube.streams import DropPages, Log, interp_bracketed, keep_pages, median_step
from diacube.units import DEG, DPH, DPRH, PPM
from diacube.validation import bounded, check_fields

SEVERITIES = ("error", "warning")


@dataclass(frozen=True)
class DiagnosticsConfig:
    """Thresholds of the diagnostics (``[diagnostics]`` of a run config).

    Attributes:
        alpha: chi-square test level (p-value below it: the residuals exceed the noise).
        noise_ratio_max: RMS normalised residual a failing family must also exceed.
        noise_ratio_min: RMS normalised residual a family too far below its noise (a
            degenerate fit) must also fall under.
        segments: number of equal time segments tested on their own.
        prior_conflict_sigmas: |estimate| beyond this many prior sigmas is a conflict.
        scale_factor_bound: largest plausible |scale-factor error| (fraction).
    """

    alpha: float = bounded(1e-3, 0.0, 0.5, lo_open=True)
    noise_ratio_max: float = bounded(1.5, 1.0, None)
    noise_ratio_min: float = bounded(0.3, 0.0, 1.0, hi_open=True)
    segments: int = bounded(10, 1, 1000)
    prior_conflict_sigmas: float = bounded(4.0, 1.0, None)
    scale_factor_bound: float = bounded(0.30, 0.0, 1.0, lo_open=True)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Finding:
    """One diagnostic: what (``figure``) about which ``sensor``, its likely ``cause`` and the
    config ``key`` to check; ``kind`` is 'residuals', 'prior_conflict' or 'range'."""

    kind: str
    severity: str
    sensor: str
    figure: str
    cause: str
    key: str

    @property
    def line(self) -> str:
        return f"{self.sensor} {self.figure}: {self.cause} `{self.key}`"

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "severity": self.severity,
            "sensor": self.sensor,
            "figure": self.figure,
            "cause": self.cause,
            "key": self.key,
            "line": self.line,
        }


@dataclass(frozen=True)
class Chi2Test:
    """Chi-square test of normalised residuals: ``chi2 = sum r^2`` with ``dof`` terms."""

    chi2: float
    dof: int
    p_value: float
    rms_ratio: float
    passed: bool
    t_start_s: float
    t_end_s: float

    def to_dict(self) -> dict:
        return {
            "t_start_s": json_float(self.t_start_s),
            "t_end_s": json_float(self.t_end_s),
            "chi2": json_float(self.chi2),
            "dof": int(self.dof),
            "p_value": json_float(self.p_value),
            "rms_ratio": json_float(self.rms_ratio),
            "passed": bool(self.passed),
        }


@dataclass(frozen=True)
class FamilyReport:
    """A residual family's overall and per-segment tests, and the size of the residual in
    the measurement's own unit (``rms`` with ``rms_unit``) and relative to the signal."""

    family: str
    overall: Chi2Test
    segments: tuple[Chi2Test, ...]
    rms: float
    rms_unit: str
    relative_rms: float | None

    def to_dict(self) -> dict:
        return {
            **self.overall.to_dict(),
            "rms": json_float(self.rms),
            "rms_unit": self.rms_unit,
            "relative_rms": None if self.relative_rms is None else json_float(self.relative_rms),
            "segments": [s.to_dict() for s in self.segments],
        }


@dataclass(frozen=True)
class PriorTest:
    """One constant error term against its zero-mean prior (user units)."""

    term: str
    sensor: str
    estimate: float
    prior_sigma: float
    unit: str
    z: float
    passed: bool

    def to_dict(self) -> dict:
        return {
            "sensor": self.sensor,
            "estimate": json_float(self.estimate),
            "prior_sigma": json_float(self.prior_sigma),
            "unit": self.unit,
            "z": json_float(self.z),
            "passed": bool(self.passed),
        }


@dataclass(frozen=True)
class Diagnostics:
    """Everything the diagnostics found about one estimation result."""

    families: tuple[FamilyReport, ...] = ()
    priors: tuple[PriorTest, ...] = ()
    findings: tuple[Finding, ...] = ()
    config: DiagnosticsConfig = field(default_factory=DiagnosticsConfig)

    @property
    def passed(self) -> bool:
        return not self.findings

    def to_dict(self) -> dict:
        """The ``diagnostics`` record of summary.json (docs/summary_json.md)."""
        return {
            "passed": self.passed,
            "findings": [f.to_dict() for f in self.findings],
            "families": {f.family: f.to_dict() for f in self.families},
            "priors": {p.term: p.to_dict() for p in self.priors},
            "thresholds": {
                "alpha": self.config.alpha,
                "noise_ratio_max": self.config.noise_ratio_max,
                "noise_ratio_min": self.config.noise_ratio_min,
                "segments": self.config.segments,
                "prior_conflict_sigmas": self.config.prior_conflict_sigmas,
                "scale_factor_bound": self.config.scale_factor_bound,
            },
        }


def json_float(value: float) -> float | None:
    """A JSON-safe float: None for NaN or infinity."""
    value = float(value)
    return value if np.isfinite(value) else None


def chi2_test(
    r: np.ndarray, t_start_s: float, t_end_s: float, config: DiagnosticsConfig
) -> Chi2Test:
    """Chi-square test of normalised residuals ``r`` (any shape; every entry one degree of
    freedom). Fails when ``p < alpha`` and ``sqrt(chi2 / dof) > noise_ratio_max``."""
    r = np.asarray(r, dtype=float).ravel()
    return chi2_sum_test(float(np.sum(r * r)), len(r), t_start_s, t_end_s, config)


def chi2_sum_test(
    chi2: float, dof: int, t_start_s: float, t_end_s: float, config: DiagnosticsConfig
) -> Chi2Test:
    """:func:`chi2_test` from the sum of squares ``chi2`` of ``dof`` normalised residuals."""
    if dof == 0:
        return Chi2Test(0.0, 0, 1.0, 0.0, True, t_start_s, t_end_s)
    p = float(chdtrc(dof, chi2))  # chi2(dof) survival function
    ratio = float(np.sqrt(chi2 / dof))
    too_large = p < config.alpha and ratio > config.noise_ratio_max
    too_small = chdtr(dof, chi2) < config.alpha and ratio < config.noise_ratio_min
    passed = not (too_large or too_small)
    return Chi2Test(chi2, dof, p, ratio, passed, t_start_s, t_end_s)


def chi2_family(
    t_s: np.ndarray, r: np.ndarray, config: DiagnosticsConfig
) -> tuple[Chi2Test, tuple[Chi2Test, ...]]:
    """Overall test and one test per equal time segment of normalised residuals ``r``
    ((n,) or (n, k)) at times ``t_s`` (n,)."""
    t_s = np.asarray(t_s, dtype=float)
    r = np.asarray(r, dtype=float).reshape(len(t_s), -1)
    if len(t_s) == 0:
        return chi2_test(r, 0.0, 0.0, config), ()
    t0, t1 = float(t_s[0]), float(t_s[-1])
    overall = chi2_test(r, t0, t1, config)
    edges = np.linspace(t0, t1, config.segments + 1)
    seg = np.clip(np.searchsorted(edges, t_s, side="right") - 1, 0, config.segments - 1)
    segments = tuple(
        chi2_test(r[seg == k], float(edges[k]), float(edges[k + 1]), config)
        for k in range(config.segments)
        if np.any(seg == k)
    )
    return overall, segments


CHI2_SUM_REL_TOL = 1e-12
"""Relative difference allowed between a chi-square or RMS sum accumulated block by block
(:class:`Chi2Sums`) and the same sum over the whole array (rounding of the summation
order, docs/design.md §9); p-values move with their chi-square."""


class Chi2Sums:
    """The tests of :func:`chi2_family` from time-ordered blocks of normalised residuals
    (docs/design.md §9): each block's sum of squares, overall and per time segment, is
    summed pairwise (``np.sum``) and the blocks' sums added exactly (``math.fsum``), so
    nothing of the residuals is kept. The sums differ from those over the whole arrays only
    in rounding: within :data:`CHI2_SUM_REL_TOL`.

    Args:
        t0_s, t1_s: times of the first and last residual (the segments split
            ``[t0_s, t1_s]`` as :func:`chi2_family` does).
        config: thresholds and number of segments.
    """

    def __init__(self, t0_s: float, t1_s: float, config: DiagnosticsConfig) -> None:
        self.config = config
        self.edges = np.linspace(t0_s, t1_s, config.segments + 1)
        self.parts: list[float] = []
        self.segment_parts: list[list[float]] = [[] for _ in range(config.segments)]
        self.segment_dof = [0] * config.segments

    def add(self, t_s: np.ndarray, r: np.ndarray) -> None:
        """Add residuals ``r`` ((n,) or (n, k): each entry one degree of freedom) at sorted
        times ``t_s`` (n,)."""
        n_seg = self.config.segments
        seg = np.clip(np.searchsorted(self.edges, t_s, side="right") - 1, 0, n_seg - 1)
        bounds = np.searchsorted(seg, np.arange(n_seg + 1))
        for k in np.flatnonzero(np.diff(bounds)):
            part = r[bounds[k] : bounds[k + 1]]
            self.segment_parts[k].append(float(np.sum(part * part)))
            self.segment_dof[k] += part.size
        self.parts.append(float(np.sum(r * r)))

    def tests(self) -> tuple[Chi2Test, tuple[Chi2Test, ...]]:
        """The overall test and one per time segment holding residuals."""
        cfg, edges = self.config, self.edges
        dof = sum(self.segment_dof)
        t0, t1 = float(edges[0]), float(edges[-1])
        overall = chi2_sum_test(math.fsum(self.parts), dof, t0, t1, cfg)
        segments = tuple(
            chi2_sum_test(math.fsum(parts), n, float(edges[k]), float(edges[k + 1]), cfg)
            for k, (parts, n) in enumerate(zip(self.segment_parts, self.segment_dof, strict=True))
            if n
        )
        return overall, segments


def corrected_rates(log: Log, result: EstimationResult) -> np.ndarray:
    """Corrected primaries at ``result.t_gyro_s`` (N, 3) for the post-fit residuals.

    A smoother's own corrected rates; for a filter (its causal states are its final ones),
    whose corrected rates carry the unconverged early estimates, the final estimates applied
    to the raw rates: ``omega_corr = (1 + s) omega_meas - b_g`` (docs/design.md §2).
    """
    if result.causal is not result.keyframes or log.primary is None:
        return result.omega_corrected_b_radps
    kf = result.keyframes
    raw = np.column_stack(
        [
            np.interp(result.t_gyro_s, log.primary.t_s, log.primary.omega_b_radps[:, i])
            for i in range(3)
        ]
    )
    return raw * (1.0 + kf.s[-1]) - kf.b_g_radps[-1]


DELTA_CHUNK = 65536
"""Secondary samples per block of the delta residuals."""

QUERY_CHUNK = 4096
"""Camera measurements whose attitude is read per block by the epsilon residuals."""


def delta_family(
    log: Log,
    result: EstimationResult,
    config: DiagnosticsConfig,
    drop_pages: DropPages = keep_pages,
) -> FamilyReport | None:
    """The delta family's tests and sizes (module docstring) over the residuals
    ``r_k / sigma_k`` at the secondary samples inside the primary span; None without
    secondary.

    Computed :data:`DELTA_CHUNK` secondary samples at a time, each block reading only the
    primary samples around it (the same residuals as over the whole stream: every residual
    depends on its own sample and the two primary samples bracketing it), its pages dropped
    with ``drop_pages`` once read; the chi-square and RMS sums are accumulated block by block
    (:class:`Chi2Sums`, docs/design.md §9), so no per-sample array is kept."""
    sec = log.secondary
    if sec is None or len(sec.t_s) < 2 or len(result.t_gyro_s) < 2:
        return None
    t_p, t_h = result.t_gyro_s, sec.t_s
    i0 = int(np.searchsorted(t_h, t_p[0], side="left"))
    i1 = int(np.searchsorted(t_h, t_p[-1], side="right"))
    if i1 <= i0:
        return None
    spec = log.sensors
    f_p = 1.0 / median_step(t_p, drop_pages)
    f_h = 1.0 / median_step(t_h, drop_pages)
    n_p, n_h = spec.primary.arw_dprh * DPRH, spec.secondary.arw_dprh * DPRH
    sigma = max(np.sqrt(n_p**2 * f_p + n_h**2 * f_h), 1e-12)
    corrected = corrected_rates(log, result)
    kf = result.keyframes
    causal = result.causal is result.keyframes
    sums = Chi2Sums(float(t_h[i0]), float(t_h[i1 - 1]), config)
    r2, projected2 = [], []
    for a in range(i0, i1, DELTA_CHUNK):
        b = min(a + DELTA_CHUNK, i1)
        t = t_h[a:b]
        p0 = max(0, int(np.searchsorted(t_p, t[0], side="right")) - 2)
        p1 = min(len(t_p), int(np.searchsorted(t_p, t[-1], side="right")) + 2)
        projected = np.interp(t, t_p[p0:p1], corrected[p0:p1] @ spec.secondary_axis_b)
        s_h = kf.s_h[-1] if causal else interp_bracketed(t, kf.t_s, kf.s_h, drop_pages)
        b_h = kf.b_h_radps[-1] if causal else interp_bracketed(t, kf.t_s, kf.b_h_radps, drop_pages)
        r = projected - ((1.0 + s_h) * sec.omega_h_radps[a:b] - b_h)
        sums.add(t, r / sigma)
        r2.append(float(np.sum(r**2)))
        projected2.append(float(np.sum(projected**2)))
        for array, lo, hi in ((t_p, p0, p1), (corrected, p0, p1), (t_h, a, b)):
            drop_pages(array, lo, hi)
        drop_pages(sec.omega_h_radps, a, b)
    for array in (t_p, corrected, t_h, sec.omega_h_radps):
        drop_pages(array)  # and the pages the kernel mapped around each block's reads
    overall, segments = sums.tests()
    n = i1 - i0
    signal = float(np.sqrt(math.fsum(projected2) / n))
    rms = float(np.sqrt(math.fsum(r2) / n))
    relative = rms / signal if signal > 0 else None
    return FamilyReport("delta", overall, segments, rms / DEG, "deg/s", relative)


def epsilon_family(
    log: Log,
    result: EstimationResult,
    rotations: RelativeRotations | None,
    config: DiagnosticsConfig,
    drop_pages: DropPages = keep_pages,
) -> FamilyReport | None:
    """The epsilon family's tests and RMS (module docstring) over the whitened residuals of
    the accepted measurements inside the primary span; None without any.

    Computed :data:`QUERY_CHUNK` measurements at a time (:func:`_epsilon_blocks`: the same
    rows as over all measurements at once), the chi-square and RMS sums accumulated block
    by block (:class:`Chi2Sums`, docs/design.md §9): nothing per measurement is kept but
    the indices of the accepted ones."""
    t_p = result.t_gyro_s
    if rotations is None or len(t_p) < 2:
        return None
    kf = result.keyframes
    tau_c = 0.0 if kf.tau_c_s is None else float(kf.tau_c_s[-1])
    ok = (
        rotations.accepted
        & (rotations.t_ref_s - tau_c >= t_p[0])
        & (rotations.t_test_s - tau_c <= t_p[-1])
        & (rotations.t_test_s > rotations.t_ref_s)
    )
    idx = np.flatnonzero(ok)
    if not len(idx):
        return None
    t_j = rotations.t_test_s
    sums = Chi2Sums(float(t_j[idx[0]]), float(t_j[idx[-1]]), config)
    norm2 = []
    for t_test, white, norm in _epsilon_blocks(log, result, rotations, idx, tau_c, drop_pages):
        order = np.argsort(t_test, kind="stable")
        sums.add(t_test[order], white[order])
        norm2.append(float(np.sum(norm**2)))
    overall, segments = sums.tests()
    rms_deg = float(np.sqrt(math.fsum(norm2) / len(idx))) / DEG
    return FamilyReport("epsilon", overall, segments, rms_deg, "deg", None)


def _epsilon_blocks(
    log: Log,
    result: EstimationResult,
    rotations: RelativeRotations,
    idx: np.ndarray,
    tau_c: float,
    drop_pages: DropPages,
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(t_test, whitened r_j (m, 3), |r_j| rad)`` of the measurements ``idx`` (in order),
    :data:`QUERY_CHUNK` at a time, with their exposure times shifted by ``-tau_c``. Each
    block reads the integrated body rotations at its exposure times from an
    :class:`_Integration` and the attitude at its references; the full-rate arrays' pages
    are dropped with ``drop_pages`` once read."""
    t_p, kf, spec = result.t_gyro_s, result.keyframes, log.sensors
    integration = _Integration(t_p, corrected_rates(log, result), drop_pages)
    for a in range(0, len(idx), QUERY_CHUNK):
        rows = idx[a : a + QUERY_CHUNK]
        t_ref, t_test = rotations.t_ref_s[rows], rotations.t_test_s[rows]
        Q_ref, Q_test = integration.at((t_ref - tau_c, t_test - tau_c))
        R_nb_i = _interpolated(t_p, result.R_nb_gyro, t_ref - tau_c)
        for array in (t_p, result.R_nb_gyro):
            drop_pages(array)  # each query maps the pages around it
        meas = (t_ref, t_test, rotations.theta_meas_c[rows], rotations.cov_c_rad2[rows])
        yield t_test, *_epsilon_rows(*meas, Q_ref, Q_test, R_nb_i, kf, spec, drop_pages)


def _epsilon_rows(
    t_ref_s: np.ndarray,
    t_test_s: np.ndarray,
    theta_meas_c: np.ndarray,
    cov_c_rad2: np.ndarray,
    Q_ref: np.ndarray,
    Q_test: np.ndarray,
    R_nb_i: np.ndarray,
    kf: KeyframeStates,
    spec: SensorSpec,
    drop_pages: DropPages = keep_pages,
) -> tuple[np.ndarray, np.ndarray]:
    """Whitened epsilon residuals (m, 3) and their norms |r_j| (m,) of m measurements
    (stamps, measured rotation and covariance; module docstring), from the integrated body
    rotations at their exposure times and the attitude at the reference's; row by row, so
    a block of measurements at a time gives the same numbers as all at once."""
    omega_ie_b = np.einsum("kji,j->ki", R_nb_i, earth_rate_n(spec.latitude_deg * DEG))
    dt = t_test_s - t_ref_s
    R_bi_bj = so3.exp(-omega_ie_b * dt[:, None]) @ np.swapaxes(Q_ref, 1, 2) @ Q_test
    f_e = interp_bracketed(t_test_s, kf.t_s, kf.f_e, drop_pages)
    scale = np.column_stack([1.0 + f_e, 1.0 + f_e, np.ones_like(f_e)])
    R_gyro = spec.R_bc.T @ R_bi_bj @ spec.R_bc
    r = so3.log(R_gyro) / scale - theta_meas_c
    n_p = spec.primary.arw_dprh * DPRH
    var_f_e = interp_bracketed(t_test_s, kf.t_s, kf.var_f_e, drop_pages)
    J = theta_meas_c * np.array([1.0, 1.0, 0.0])
    cov = cov_c_rad2 + (n_p**2 * dt)[:, None, None] * np.eye(3)
    cov = cov + var_f_e[:, None, None] * J[:, :, None] * J[:, None, :]
    L = np.linalg.cholesky(cov + 1e-30 * np.eye(3))
    white = np.linalg.solve(L, r[:, :, None])[:, :, 0]
    return white, np.linalg.norm(r, axis=1)


INTEGRATION_CHUNK = 65536
"""Gyro samples integrated per block by the epsilon residuals (bounds their temporaries)."""


def _interpolated(t_s: np.ndarray, R: np.ndarray, t_query_s: np.ndarray) -> np.ndarray:
    """``R`` (N, 3, 3) at ``t_s`` slerped to ``t_query_s`` (M,), clipped to the span:
    ``R_k Exp(u Log(R_k^T R_k+1))``, ``u = (t - t_k) / (t_k+1 - t_k)``; (M, 3, 3)."""
    k, u = _bracket(t_s, t_query_s)
    return _slerp(R[k], R[k + 1], u)


def _bracket(t_s: np.ndarray, t_query_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval ``k`` (M,) of ``t_s`` holding each query (clipped to the span) and its
    fraction ``u = (t - t_k) / (t_k+1 - t_k)`` (M,)."""
    t = np.clip(np.asarray(t_query_s, dtype=float), t_s[0], t_s[-1])
    k = np.clip(np.searchsorted(t_s, t, side="right") - 1, 0, len(t_s) - 2)
    return k, (t - t_s[k]) / (t_s[k + 1] - t_s[k])


def _slerp(R0: np.ndarray, R1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``R0 Exp(u Log(R0^T R1))`` for (M, 3, 3) pairs and fractions ``u`` (M,)."""
    return R0 @ so3.exp(u[:, None] * so3.log(np.swapaxes(R0, 1, 2) @ R1))


class _Integration:
    """The body rotation ``Q(t)`` from ``t_0``, integrated from the rates (sample k held over
    ``[t_k, t_k+1)``: ``Q_k+1 = Q_k Exp(omega_k dt_k)``, ``Q_0 = I``) and slerped between
    samples (:func:`_interpolated`), at query times given a block at a time.

    The rates are integrated :data:`INTEGRATION_CHUNK` samples at a time (``Q`` of a block
    from the rotation at its first sample and the prefix products of its increments); only
    each block's first rotation is kept, and the blocks the last queries read. A block read
    again is integrated again from its first rotation: the same operations on the same
    numbers, so the rotations do not depend on the order or grouping of the queries. Each
    block's pages are dropped with ``drop_pages`` once read (docs/design.md §9).
    """

    def __init__(
        self, t_s: np.ndarray, omega_b_radps: np.ndarray, drop_pages: DropPages = keep_pages
    ) -> None:
        self.t_s, self.omega_b_radps, self.drop_pages = t_s, omega_b_radps, drop_pages
        self.starts = [np.eye(3)]
        self.recent: dict[int, np.ndarray] = {}

    def _block(self, i: int) -> np.ndarray:
        """``Q`` at samples ``a .. b`` of block ``i`` (``a = i INTEGRATION_CHUNK``, ``b`` the
        next block's first sample), (b - a + 1, 3, 3)."""
        a = i * INTEGRATION_CHUNK
        b = min(a + INTEGRATION_CHUNK, len(self.t_s) - 1)
        t_s, omega = self.t_s, self.omega_b_radps
        inc = so3.exp(omega[a:b] * np.diff(t_s[a : b + 1])[:, None])
        for array in (t_s, omega):
            self.drop_pages(array, a, b + 1)
        Q = np.empty((b - a + 1, 3, 3))
        Q[0] = self.starts[i]
        Q[1:] = self.starts[i] @ so3.cumulative_products(inc)
        if i + 1 == len(self.starts):
            self.starts.append(Q[-1].copy())
        return Q

    def at(self, queries: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """``Q`` at each array of query times of ``queries`` (M_i,) -> (M_i, 3, 3)."""
        brackets = [_bracket(self.t_s, t_query) for t_query in queries]
        out = [np.empty((len(k), 3, 3)) for k, _ in brackets]
        needed = np.unique(np.concatenate([k for k, _ in brackets]) // INTEGRATION_CHUNK)
        blocks = {}
        for i in needed.tolist():
            while len(self.starts) <= i:  # a block not queried, for its last rotation only
                self._block(len(self.starts) - 1)
            Q = self.recent[i] if i in self.recent else self._block(i)
            blocks[i] = Q
            a = i * INTEGRATION_CHUNK
            for (k, u), result in zip(brackets, out, strict=True):
                rows = np.flatnonzero(k // INTEGRATION_CHUNK == i)
                if len(rows):
                    result[rows] = _slerp_stack(Q[k[rows] - a], Q[k[rows] + 1 - a], u[rows])
        self.recent = blocks
        self.drop_pages(self.t_s)  # the searches for the brackets map pages all over it
        return tuple(out)


def _slerp_stack(R0: np.ndarray, R1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """:func:`_slerp` computed as a stack of at least two rows (one row is taken twice), so
    every row takes the same path of :mod:`diacube.so3` whatever its group's size."""
    if len(u) != 1:
        return _slerp(R0, R1, u)
    return _slerp(np.repeat(R0, 2, axis=0), np.repeat(R1, 2, axis=0), np.repeat(u, 2))[:1]


_PRIOR_TERMS = (
    # (term, sensor, sensor role, prior-sigma field, SI per user unit, user unit, label)
    ("scale_factor_x", "primary gyro x", "primary", "scale_factor_sigma_ppm", PPM, "ppm", "scale factor"),
    ("scale_factor_y", "primary gyro y", "primary", "scale_factor_sigma_ppm", PPM, "ppm", "scale factor"),
    ("scale_factor_z", "primary gyro z", "primary", "scale_factor_sigma_ppm", PPM, "ppm", "scale factor"),
    ("drift_x", "primary gyro x", "primary", "bias_sigma_dph", DPH, "deg/h", "drift"),
    ("drift_y", "primary gyro y", "primary", "bias_sigma_dph", DPH, "deg/h", "drift"),
    ("drift_z", "primary gyro z", "primary", "bias_sigma_dph", DPH, "deg/h", "drift"),
    ("secondary_scale_factor", "secondary gyro", "secondary", "scale_factor_sigma_ppm", PPM, "ppm", "scale factor"),
    ("secondary_drift", "secondary gyro", "secondary", "bias_sigma_dph", DPH, "deg/h", "drift"),
    ("focal_error", "camera", "camera", "focal_error_sigma_ppm", PPM, "ppm", "focal error"),
)  # fmt: skip


def _final_estimates(result: EstimationResult) -> dict[str, tuple[float, float]]:
    """Term -> (estimate, variance) at the last keyframe, SI."""
    kf = result.keyframes
    out = {}
    for i, axis in enumerate("xyz"):
        out[f"scale_factor_{axis}"] = (kf.s[-1, i], kf.P_s[-1, i, i])
        out[f"drift_{axis}"] = (kf.b_g_radps[-1, i], kf.P_bg[-1, i, i])
    out["secondary_scale_factor"] = (kf.s_h[-1], kf.var_s_h[-1])
    out["secondary_drift"] = (kf.b_h_radps[-1], kf.var_b_h[-1])
    out["focal_error"] = (kf.f_e[-1], kf.var_f_e[-1])
    return out


def prior_tests(
    result: EstimationResult, spec: SensorSpec, config: DiagnosticsConfig
) -> tuple[PriorTest, ...]:
    """Each constant error term of the last keyframe against its zero-mean prior."""
    estimates = _final_estimates(result)
    tests = []
    for term, sensor, role, sigma_field, unit, unit_name, _ in _PRIOR_TERMS:
        estimate, _ = estimates[term]
        prior_sigma = getattr(getattr(spec, role), sigma_field)
        z = (estimate / unit) / prior_sigma if prior_sigma > 0 else 0.0
        passed = bool(abs(z) <= config.prior_conflict_sigmas) if np.isfinite(z) else False
        tests.append(
            PriorTest(term, sensor, float(estimate / unit), prior_sigma, unit_name, z, passed)
        )
    return tuple(tests)


def _prior_finding(test: PriorTest, role: str, sigma_field: str, what: str) -> Finding:
    return Finding(
        kind="prior_conflict",
        severity="warning",
        sensor=test.sensor,
        figure=(
            f"{what} {test.estimate:.4g} {test.unit} is {abs(test.z):.1f} prior sigmas from its "
            f"prior (0 +- {test.prior_sigma:g} {test.unit})"
        ),
        cause="the data contradict the prior and the estimate is shrunk toward it; widen",
        key=f"[sensors.{role}] {sigma_field}",
    )


def _range_findings(result: EstimationResult, config: DiagnosticsConfig) -> list[Finding]:
    estimates = _final_estimates(result)
    bound = config.scale_factor_bound
    out = []
    for term, sensor, role, *_, label in _PRIOR_TERMS:
        if label != "scale factor":
            continue
        s, var = estimates[term]
        if not np.isfinite(s) or abs(s) > bound:
            sigma = np.sqrt(max(var, 0.0))
            out.append(
                Finding(
                    kind="range",
                    severity="error",
                    sensor=sensor,
                    figure=(
                        f"scale factor {100 * s:.3g} % (+- {100 * sigma:.2g} %) is outside the "
                        f"model's range (|s| <= {100 * bound:g} %)"
                    ),
                    cause="not an estimate: check the gyro's axis, units, sign and noise in",
                    key=f"[sensors.{role}]",
                )
            )
    return out


def _family_findings(report: FamilyReport) -> list[Finding]:
    overall = report.overall
    sensor, cause, key = {
        "delta": (
            "secondary gyro",
            "check its axis, units, scale, time alignment or noise figures in",
            "[sensors.secondary]",
        ),
        "epsilon": (
            "camera",
            "check R_bc, the camera time stamps or the frontend settings in",
            "[frontend]",
        ),
    }.get(report.family, (f"{report.family} factors", "check the noise figures in", "[sensors]"))
    against = {
        "delta": "disagrees with the primaries",
        "epsilon": "rotations disagree with the gyro attitude",
    }.get(report.family, "residuals exceed their noise")
    size = ""
    if report.relative_rms is not None:
        size = f" by {100 * report.relative_rms:.3g} % RMS,"
    elif report.rms_unit:
        size = f" by {report.rms:.3g} {report.rms_unit} RMS,"
    if not overall.passed and overall.rms_ratio < 1.0:
        figure = (
            f"residuals are {overall.rms_ratio:.3g}x their noise, far below it: the fit "
            "absorbs the measurement (degenerate estimates)"
        )
        return [Finding("residuals", "warning", sensor, figure, cause, key)]
    if not overall.passed:
        figure = f"{against}{size} {overall.rms_ratio:.3g}x its noise"
        return [Finding("residuals", "warning", sensor, figure, cause, key)]
    bad = [s for s in report.segments if not s.passed]
    if not bad:
        return []
    worst = max(bad, key=lambda s: s.rms_ratio)
    figure = (
        f"{against} in {len(bad)} of {len(report.segments)} time segments (worst t = "
        f"{worst.t_start_s:.1f} .. {worst.t_end_s:.1f} s, {worst.rms_ratio:.3g}x its noise)"
    )
    return [Finding("residuals", "warning", sensor, figure, cause, key)]


def diagnose(
    result: EstimationResult,
    log: Log,
    rotations: RelativeRotations | None = None,
    config: DiagnosticsConfig | None = None,
    drop_pages: DropPages = keep_pages,
) -> Diagnostics:
    """Run every test of the module docstring on ``result`` of ``log``.

    Args:
        result: the estimator's result; its ``measurements`` name the families it used
            ('delta', 'epsilon').
        log: the log it ran on (sensor record with the config's overrides applied).
        rotations: the camera relative rotations the estimator got (None without camera).
        config: thresholds (default :class:`DiagnosticsConfig`).
        drop_pages: drops the pages of file-backed full-rate arrays once read
            (:data:`diacube.streams.DropPages`; default: nothing to drop).

    Returns:
        The tests and the findings, one line each.
    """
    config = config or DiagnosticsConfig()
    families: list[FamilyReport] = []
    if "delta" in result.measurements:
        delta = delta_family(log, result, config, drop_pages)
        if delta is not None:
            families.append(delta)
    if "epsilon" in result.measurements and rotations is not None:
        eps = epsilon_family(log, result, rotations, config, drop_pages)
        if eps is not None:
            families.append(eps)

    priors = prior_tests(result, log.sensors, config)
    findings: list[Finding] = _range_findings(result, config)
    for report in families:
        findings += _family_findings(report)
    fields = {t[0]: (t[2], t[3], t[6]) for t in _PRIOR_TERMS}
    ranged = {f.sensor for f in findings if f.kind == "range"}
    for test in priors:
        if not test.passed and not (
            test.term.startswith(("scale", "secondary_scale")) and test.sensor in ranged
        ):
            findings.append(_prior_finding(test, *fields[test.term]))
    return Diagnostics(tuple(families), priors, tuple(findings), config)
