"""Entry points of the factor-graph estimators (registry: :mod:`diacube.app.registry`).

``run_isam2``, ``run_fixed_lag``, ``run_batch``: ``(log, rotations, config) ->
EstimationResult`` with a :class:`~diacube.graph.config.SmootherConfig` (sensor overrides are
applied to ``log.sensors`` by the caller). Inputs are checked here: no primaries is an
:class:`~diacube.errors.EstimationError`; no camera measurements or no secondary gyro run
with a warning and name the unobservable terms. Rejected camera measurements (``accepted``
False) are counted by reason and not used; accepted ones whose times fall outside the
primary span (or, for the fixed-lag smoother, whose reference left the window) are
counted as rejected with that reason.

Initial attitude: ``log.sensors.initial_q_nb_wxyz`` with ``initial_attitude_sigma_deg``.
When the log gives none, the first keyframe is anchored at identity with
``unknown_attitude_sigma_deg`` and a warning: levelling/gyrocompassing is out of scope, so the
absolute attitude, and the Earth-rate compensation that depends on it, are then unreliable.
"""

import dataclasses
import time
from collections import Counter

import numpy as np

from diacube.errors import EstimationError
from diacube.factors.keyframes import build_intervals, keyframe_index
from diacube.factors.priors import prior_sigmas
from diacube.factors.random_walk import drift_rw_density
from diacube.frames import earth_rate_n, matrix_from_quat_wxyz
from diacube.graph.config import SmootherConfig
from diacube.graph.layout import ConstLayout
from diacube.graph.outputs import full_rate, keyframe_states
from diacube.graph.problem import CameraMeasurements, Problem
from diacube.relative_rotations import RelativeRotations
from diacube.results import CameraStats, EstimationResult, unobservable_terms
from diacube.streams import Log
from diacube.units import DEG, DPRH


def _prepare(log: Log, rotations: RelativeRotations | None, config: SmootherConfig):
    """Problem, camera stats, warnings and unobservable names for one log."""
    cfg = config
    if log.primary is None or len(log.primary.t_s) < 2:
        raise EstimationError("log has no primary gyro samples", log.source or None, "primary")
    if np.any(np.diff(log.primary.t_s) <= 0.0):
        raise EstimationError("primary time stamps not increasing", log.source or None, "primary")
    spec = log.sensors
    warnings: list[str] = []
    unobservable: list[str] = []
    t0, t1 = log.primary.t_s[0], log.primary.t_s[-1]

    reasons: Counter[str] = Counter()
    n_meas = 0 if rotations is None else len(rotations)
    cam = CameraMeasurements(
        np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3))
    )
    if rotations is not None and n_meas:
        acc = np.asarray(rotations.accepted, dtype=bool)
        for r, a in zip(rotations.reason, acc, strict=True):
            if not a:
                reasons[r or "rejected"] += 1
        inside = (rotations.t_ref_s >= t0) & (rotations.t_test_s <= t1)
        inside &= rotations.t_ref_s < rotations.t_test_s
        reasons["outside_primary_span"] += int(np.sum(acc & ~inside))
        use = acc & inside
    else:
        use = np.zeros(0, dtype=bool)
    t_cam = (
        np.concatenate([rotations.t_ref_s[use], rotations.t_test_s[use]])
        if use.any()
        else np.zeros(0)
    )
    secondary = (
        log.secondary if (log.secondary is not None and len(log.secondary.t_s) > 1) else None
    )
    intervals = build_intervals(log.primary, secondary, t_cam, cfg.keyframe_interval_s)
    if use.any():
        i = keyframe_index(intervals.t_kf_s, rotations.t_ref_s[use])
        j = keyframe_index(intervals.t_kf_s, rotations.t_test_s[use])
        idx = np.flatnonzero(use)
        ok = (i >= 0) & (j >= 0) & (j > i)
        reasons["no_keyframe"] += int(np.sum(~ok))
        order = np.argsort(j[ok], kind="stable")
        sel = idx[ok][order]
        cam = CameraMeasurements(
            i[ok][order], j[ok][order], rotations.theta_meas_c[sel], rotations.cov_c_rad2[sel]
        )
    reasons = Counter({k: v for k, v in reasons.items() if v})
    has_camera = len(cam.i) > 0
    if not has_camera:
        warnings.append(
            "no camera measurements: secondary-only estimation, drifts observed only along "
            "the secondary axis, focal error not estimated"
            if secondary is not None
            else "no camera measurements and no secondary gyro: primaries only, errors unobservable"
        )
    if secondary is None and has_camera:
        warnings.append("no secondary gyro: camera-only correction, secondary errors not estimated")
    elif not intervals.has_h.all():
        n = int(np.sum(~intervals.has_h))
        warnings.append(
            f"secondary gyro missing over {n} keyframe intervals: no delta factor there"
        )
    unobservable += unobservable_terms(secondary is not None, has_camera)
    for topic, count in log.skipped.items():
        warnings.append(f"reader skipped {count} samples ({topic})")

    layout = ConstLayout(
        misalignment=cfg.estimate_misalignment,
        secondary=secondary is not None and cfg.estimate_secondary_errors,
        focal=has_camera,
    )
    sig = prior_sigmas(spec, cfg.misalignment_prior_urad)
    if spec.initial_q_nb_wxyz is not None:
        R_prior = matrix_from_quat_wxyz(spec.initial_q_nb_wxyz)
    else:
        R_prior = np.eye(3)
        sig = dataclasses.replace(sig, attitude_rad=cfg.unknown_attitude_sigma_deg * DEG)
        warnings.append(
            "initial attitude unknown (diacube.sensors.initial_q_nb_wxyz): anchored at identity "
            f"with {cfg.unknown_attitude_sigma_deg:g} deg sigma; absolute attitude and Earth-rate "
            "compensation unreliable"
        )
    problem = Problem(
        intervals=intervals,
        camera=cam,
        layout=layout,
        config=cfg,
        sigmas=sig,
        arw_primary=spec.primary.arw_dprh * DPRH,
        arw_secondary=spec.secondary.arw_dprh * DPRH,
        use_delta=secondary is not None,
        drift_q=drift_rw_density(spec.primary, cfg.drift_rw_dph_per_rth),
        axis_b=spec.secondary_axis_b,
        R_bc=spec.R_bc,
        omega_ie_n=earth_rate_n(spec.latitude_deg * DEG),
        R_prior=R_prior,
    )
    stats = CameraStats(
        measurements=n_meas,
        accepted=len(cam.i),
        rejected=n_meas - len(cam.i),
        rejected_by_reason=dict(reasons),
    )
    return problem, stats, warnings, tuple(dict.fromkeys(unobservable))


def _result(name, problem, log, stats, warnings, unobservable, sol, t_start, causal=None):
    states = keyframe_states(problem, sol.R_nb, sol.X, sol.P, sol.c, sol.P_c)
    t_s, omega_c, omega_f, R_gyro = full_rate(problem, log, states, sol.c)
    return EstimationResult(
        estimator=name,
        keyframes=states,
        t_gyro_s=t_s,
        omega_corrected_b_radps=omega_c,
        omega_fused_b_radps=omega_f,
        R_nb_gyro=R_gyro,
        causal=causal,
        camera=stats,
        unobservable=unobservable,
        warnings=tuple(warnings),
        runtime_s=time.perf_counter() - t_start,
    )


def run_batch(
    log: Log, rotations: RelativeRotations | None, config: SmootherConfig
) -> EstimationResult:
    """Fixed-interval batch smoothing of the whole log (:mod:`diacube.graph.batch`)."""
    from diacube.graph.batch import solve_batch

    t_start = time.perf_counter()
    problem, stats, warnings, unobs = _prepare(log, rotations, config)
    sol = solve_batch(problem)
    _count_downweighted(sol.camera_weights, warnings)
    return _result("batch", problem, log, stats, warnings, unobs, sol, t_start)


def run_isam2(
    log: Log, rotations: RelativeRotations | None, config: SmootherConfig
) -> EstimationResult:
    """Incremental iSAM2 smoothing: causal estimate at every keyframe and the final smoothed one."""
    from diacube.graph.isam import solve_isam2

    t_start = time.perf_counter()
    problem, stats, warnings, unobs = _prepare(log, rotations, config)
    sol = solve_isam2(problem)
    _count_downweighted(sol.camera_weights, warnings)
    return _result(
        "isam2", problem, log, stats, warnings, unobs, sol, t_start, _causal(problem, sol)
    )


def run_fixed_lag(
    log: Log, rotations: RelativeRotations | None, config: SmootherConfig
) -> EstimationResult:
    """Fixed-lag smoothing with a bounded window of ``smoother.fixed_lag_s`` seconds."""
    from diacube.graph.fixed_lag import solve_fixed_lag

    t_start = time.perf_counter()
    problem, stats, warnings, unobs = _prepare(log, rotations, config)
    sol = solve_fixed_lag(problem)
    if sol.rejected_outside_window:
        reasons = dict(stats.rejected_by_reason)
        reasons["reference_outside_window"] = sol.rejected_outside_window
        stats = CameraStats(
            stats.measurements,
            stats.accepted - sol.rejected_outside_window,
            stats.rejected + sol.rejected_outside_window,
            reasons,
        )
    _count_downweighted(sol.camera_weights, warnings)
    causal = _causal(problem, sol)
    return _result("fixed-lag", problem, log, stats, warnings, unobs, sol, t_start, causal)


def _causal(problem, sol):
    c = sol.causal
    return keyframe_states(problem, c.R_nb, c.X, c.P, c.c, c.P_c)


def _count_downweighted(weights: np.ndarray, warnings: list[str]) -> None:
    n = int(np.sum(weights < 0.5))
    if n:
        warnings.append(f"{n} camera measurements down-weighted below 0.5 by the robust loss")
