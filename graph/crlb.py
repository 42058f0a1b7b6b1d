"""Cramér-Rao bound of the smoothing problem of a simulated log, at its TRUE state.

The bound is the inverse Fisher information ``(J^T Sigma^-1 J)^-1`` of the full problem of
:mod:`diacube.graph.problem` (keyframe attitudes, drift random walk, s, s_h, b_h, f_e and
the priors; docs/design.md §3 and §6), with every Jacobian taken at the truth instead of
at an estimate: true keyframe attitudes, true drift (the truth's time-varying ``b_g_radps``
when the log has it, else the constant ``b_g``) and true constants. The measurement
models and noise figures are those the estimators are handed: gyro ARW of the data sheet,
the drift random-walk density of :func:`diacube.factors.random_walk.drift_rw_density` and
the camera covariances of the ``rotations`` (truth-fed or from the frontend). No robust
weights (``robust_loss = 'none'``): the bound of the Gaussian model.

Three bounds per log (marginals of the linear system, GTSAM multifrontal QR):

- ``end``: the last keyframe given every measurement (smoothers and filters alike);
- ``mid_smoothed``: the keyframe nearest mid-log given every measurement (smoothers);
- ``mid_filtered``: that keyframe given the measurements up to it (causal estimators):
  the problem of the log cut at that time;
- ``start_lagged``: the first keyframe given the measurements up to two fixed-lag windows
  after it (what the fixed-lag smoother's first estimate can know).

Attitude covariances are of the right perturbation (``R_true = R Exp(dtheta_b)``, the
convention of :class:`diacube.results.KeyframeStates`) and mapped to NED,
``P_n = R P_b R^T``. The attitude relative to the first keyframe (the maintenance figure,
:func:`diacube.metrics.relative_attitude_error`) has its own bound, from the joint marginal
of the first keyframe's and this keyframe's attitude
(:func:`diacube.metrics.relative_attitude_covariance`). Without accelerometers the direction of the Earth's spin axis
(:func:`diacube.metrics.earth_axis_n`) is observable only through the initial-attitude
prior: ``u^T P_n u`` stays at the prior variance.
"""

import dataclasses
from dataclasses import dataclass

import gtsam
import numpy as np

from diacube.errors import EstimationError
from diacube.estimator_base import prepare_inputs
from diacube.factors.gyro import correction_matrix
from diacube.graph.batch import linearize, marginal_covariances
from diacube.graph.config import SmootherConfig
from diacube.graph.keys import const_key, state_key
from diacube.graph.layout import ATT, DRIFT, STATE_DIM
from diacube.graph.problem import Problem
from diacube.graph.run import build_problem
from diacube.metrics import earth_axis_n, ned_covariance_rad2, relative_attitude_covariance
from diacube.relative_rotations import RelativeRotations
from diacube.streams import Log, PrimaryGyro, SecondaryGyro, Truth
from diacube.testing import truth_attitude_at
from diacube.units import DEG, DPH, PPM


@dataclass(frozen=True, eq=False)
class Bound:
    """Cramér-Rao bound (covariances, SI) of the states at one keyframe.

    Attributes:
        t_s: keyframe time.
        P_att_rad2: attitude, right perturbation in body axes (3, 3).
        P_att_n_rad2: attitude in NED (3, 3).
        P_s: primary scale factors (3, 3); P_bg: primary drifts (3, 3), (rad/s)^2.
        var_s_h, var_b_h, var_f_e: secondary scale factor and drift, focal error (the
            prior variance for a term the problem does not hold).
        var_att_earth_axis_rad2: attitude along the Earth's spin axis.
        P_rel_att_rad2: attitude relative to the first keyframe, body axes of this one
            (3, 3), both smoothed; zero at the first keyframe.
        P_att0_rad2: the first keyframe's attitude given every measurement (3, 3).
        A_rel: ``R_k^T R_0`` (true attitudes), which maps a first-keyframe error into
            this keyframe's axes (:func:`diacube.metrics.relative_attitude_covariance`).
    """

    t_s: float
    P_att_rad2: np.ndarray
    P_att_n_rad2: np.ndarray
    P_s: np.ndarray
    P_bg: np.ndarray
    var_s_h: float
    var_b_h: float
    var_f_e: float
    var_att_earth_axis_rad2: float
    P_rel_att_rad2: np.ndarray
    P_att0_rad2: np.ndarray
    A_rel: np.ndarray

    def relative_with_start(self, P_start_rad2: np.ndarray) -> np.ndarray:
        """Bound of the attitude relative to a first-keyframe estimate made from less data
        (a filter's, fixed-lag's), of covariance ``P_start``: the smoothing error is
        orthogonal to the difference of the two estimates, so the start's cross-covariance
        with this keyframe is the smoothed one and
        ``P_rel + A (P_start - P_00) A^T``."""
        A = self.A_rel
        cov = self.P_rel_att_rad2 + A @ (P_start_rad2 - self.P_att0_rad2) @ A.T
        return 0.5 * (cov + cov.T)


LAGGED_START_WINDOWS = 2.0
"""The fixed-lag smoother's first keyframe leaves its window between one and two windows
after its last use (:mod:`diacube.graph.fixed_lag`): its bound is taken given the data up
to two windows after the first keyframe."""


@dataclass(frozen=True, eq=False)
class CramerRao:
    """The bounds of one log (module docstring)."""

    end: Bound
    mid_smoothed: Bound
    mid_filtered: Bound
    start_lagged: Bound


def true_state(problem: Problem, log: Log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Attitudes (K, 3, 3), states ``[0, b_g]`` (K, 6) and constants per block (J, n_c) of
    the truth, in the problem's layout."""
    truth = log.truth
    if truth is None or truth.errors is None:
        raise EstimationError("the bound needs a simulated log with truth", log.source, "truth")
    t_kf = problem.intervals.t_kf_s
    R = truth_attitude_at(log, t_kf)
    X = np.zeros((problem.K, STATE_DIM))
    if truth.b_g_radps is not None:
        idx = np.clip(np.searchsorted(truth.t_s, t_kf, side="right") - 1, 0, len(truth.t_s) - 1)
        X[:, DRIFT] = truth.b_g_radps[idx]
    else:
        X[:, DRIFT] = truth.errors.drift_dph * DPH
    errors, lay = truth.errors, problem.layout
    c = np.zeros(lay.dim)
    c[lay.s] = errors.scale_factor_ppm * PPM
    if lay.misalignment:
        c[lay.m] = _misalignment_vector(errors.misalignment_urad * 1e-6)
    if lay.secondary:
        c[lay.s_h] = errors.secondary_scale_factor_ppm * PPM
        c[lay.b_h] = errors.secondary_drift_dph * DPH
    if lay.focal:
        c[lay.f_e] = errors.focal_error_ppm * PPM
    return R, X, np.tile(c, (problem.n_blocks, 1))


def _misalignment_vector(M: np.ndarray) -> np.ndarray:
    """``m`` (6,) of ``p = [s, m]`` with ``correction_matrix(p) = I + diag(s) + M``."""
    out = np.zeros(6)
    for j in range(6):
        p = np.zeros(9)
        p[3 + j] = 1.0
        r, c = np.argwhere(correction_matrix(p) - np.eye(3))[0]
        out[j] = M[r, c]
    return out


def _bounds_at(problem: Problem, log: Log, ks: list[int]) -> list[Bound]:
    """Bounds at keyframes ``ks`` of ``problem`` linearised at the truth."""
    R, X, C = true_state(problem, log)
    g, _ = linearize(problem, R, X, C)
    ordering = gtsam.Ordering.ColamdGaussianFactorGraph(g)
    tree = g.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    sx, sc = problem.scale_x, problem.scale_c
    P = marginal_covariances(tree, [state_key(k) for k in ks]) * np.outer(sx, sx)
    blocks = [int(problem.block[k]) for k in ks]
    P_c = marginal_covariances(tree, [const_key(j) for j in blocks]) * np.outer(sc, sc)
    lay, sig = problem.layout, problem.sigmas
    u = earth_axis_n(log.sensors.latitude_deg * DEG)
    out = []
    for k, P_k, Pc_k in zip(ks, P, P_c, strict=True):
        P_rel, P_00 = _relative_bound(tree, problem, R, k)
        P_att = P_k[ATT, ATT]
        P_n = ned_covariance_rad2(R[k], P_att)

        def var(idx, prior, Pc=Pc_k):
            return float(prior**2 if idx is None else Pc[idx, idx])

        out.append(
            Bound(
                t_s=float(problem.intervals.t_kf_s[k]),
                P_att_rad2=P_att,
                P_att_n_rad2=P_n,
                P_s=Pc_k[lay.s, lay.s],
                P_bg=P_k[DRIFT, DRIFT],
                var_s_h=var(lay.s_h, sig.secondary_scale_factor),
                var_b_h=var(lay.b_h, sig.secondary_drift_radps),
                var_f_e=var(lay.f_e, sig.focal_error),
                var_att_earth_axis_rad2=float(u @ P_n @ u),
                P_rel_att_rad2=P_rel,
                P_att0_rad2=P_00,
                A_rel=R[k].T @ R[0],
            )
        )
    return out


def _relative_bound(
    tree: gtsam.GaussianBayesTree, problem: Problem, R: np.ndarray, k: int
) -> np.ndarray:
    """Bounds (3, 3) of the attitude at keyframe ``k`` relative to keyframe 0 (module doc)
    and of keyframe 0's attitude."""
    if k == 0:
        P_00 = marginal_covariances(tree, [state_key(0)])[0] * np.outer(
            problem.scale_x, problem.scale_x
        )
        return np.zeros((3, 3)), P_00[ATT, ATT]
    joint = tree.jointMarginalCovariance([state_key(0), state_key(k)]).fullMatrix()
    sx = np.tile(problem.scale_x, 2)
    joint = joint * np.outer(sx, sx)
    att = np.r_[np.arange(STATE_DIM)[ATT], STATE_DIM + np.arange(STATE_DIM)[ATT]]
    P = joint[np.ix_(att, att)]
    return relative_attitude_covariance(R[0], R[k], P), P[:3, :3]


def _problem(log: Log, rotations: RelativeRotations | None, config: SmootherConfig) -> Problem:
    cfg = dataclasses.replace(config, robust_loss="none")
    inputs, _ = prepare_inputs(log, rotations, cfg.unknown_attitude_sigma_deg)
    return build_problem(inputs, cfg)[0]


def cut_log(
    log: Log, rotations: RelativeRotations | None, t_end_s: float
) -> tuple[Log, RelativeRotations | None]:
    """``log`` and ``rotations`` up to ``t_end_s`` (gyro samples and truth at or before it,
    camera measurements whose test image is at or before it)."""

    def upto(t):
        return np.asarray(t) <= t_end_s + 1e-9

    p = log.primary
    keep = upto(p.t_s)
    primary = PrimaryGyro(p.t_s[keep], p.omega_b_radps[keep])
    secondary = log.secondary
    if secondary is not None:
        k = upto(secondary.t_s)
        secondary = SecondaryGyro(secondary.t_s[k], secondary.omega_h_radps[k])
    truth = log.truth
    if truth is not None:
        k = upto(truth.t_s)
        b_g = None if truth.b_g_radps is None else truth.b_g_radps[k]
        truth = Truth(truth.t_s[k], truth.R_nb[k], truth.omega_b_radps[k], truth.errors, b_g)
    cut = dataclasses.replace(log, primary=primary, secondary=secondary, truth=truth, camera=None)
    if rotations is not None:
        rotations = rotations.subset(upto(rotations.t_test_s))
    return cut, rotations


def cramer_rao(
    log: Log,
    rotations: RelativeRotations | None,
    config: SmootherConfig | None = None,
) -> CramerRao:
    """The end, mid-log smoothed and mid-log filtered bounds of a simulated log.

    Args:
        log: simulated log with truth (drop ``secondary`` for an estimator without it).
        rotations: the camera measurements the estimators get (None: no camera).
        config: smoother options that shape the problem (keyframes, drift model, blocks);
            the robust loss is ignored.

    Raises:
        EstimationError: the log has no truth or no primaries.
    """
    config = SmootherConfig() if config is None else config
    problem = _problem(log, rotations, config)
    t_kf = problem.intervals.t_kf_s
    k_mid = int(np.argmin(np.abs(t_kf - 0.5 * (t_kf[0] + t_kf[-1]))))
    end, mid_smoothed = _bounds_at(problem, log, [problem.K - 1, k_mid])
    cut, cut_rotations = cut_log(log, rotations, float(t_kf[k_mid]))
    cut_problem = _problem(cut, cut_rotations, config)
    (mid_filtered,) = _bounds_at(cut_problem, cut, [cut_problem.K - 1])
    t_lag = min(float(t_kf[0]) + LAGGED_START_WINDOWS * config.fixed_lag_s, float(t_kf[-1]))
    lag_log, lag_rotations = cut_log(log, rotations, t_lag)
    lag_problem = _problem(lag_log, lag_rotations, config)
    (start_lagged,) = _bounds_at(lag_problem, lag_log, [0])
    return CramerRao(end, mid_smoothed, mid_filtered, start_lagged)


def attitude_sigmas_deg(bound: Bound) -> dict[str, float]:
    """1-sigma of the attitude bound per NED axis and along the Earth's spin axis, deg."""
    d = np.sqrt(np.diag(bound.P_att_n_rad2)) / DEG
    return {
        "north": float(d[0]),
        "east": float(d[1]),
        "down": float(d[2]),
        "earth_axis": float(np.sqrt(bound.var_att_earth_axis_rad2) / DEG),
    }
