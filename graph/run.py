"""Entry points of the factor-graph estimators (registry: :mod:`diacube.app.registry`).

``run_isam2``, ``run_fixed_lag``, ``run_batch``: ``(log, rotations, config) ->
EstimationResult`` with a :class:`~diacube.graph.config.SmootherConfig` (the sensor overrides
are already in ``log.sensors``). Input checks, initial attitude, camera selection, timing,
warnings and the unobservable terms are the shared ones of :mod:`diacube.estimator_base`;
here each smoother builds its :class:`~diacube.graph.problem.Problem` and solves it. A camera
measurement whose times have no keyframe is counted as ``no_keyframe``; for the fixed-lag
smoother one whose reference left the window as ``reference_outside_window``.
"""

from abc import abstractmethod

import numpy as np

from diacube.estimator_base import (
    NO_KEYFRAME,
    REFERENCE_OUTSIDE_WINDOW,
    Estimator,
    Inputs,
    Solved,
)
from diacube.factors.keyframes import build_intervals, keyframe_index
from diacube.factors.priors import prior_sigmas
from diacube.frames import earth_rate_n
from diacube.graph.config import SmootherConfig
from diacube.graph.layout import ConstLayout
from diacube.graph.outputs import full_rate, keyframe_states
from diacube.graph.problem import CameraMeasurements, Problem
from diacube.logs import spill
from diacube.relative_rotations import RelativeRotations
from diacube.results import EstimationResult
from diacube.streams import Log
from diacube.units import DEG, DPRH


def build_problem(inputs: Inputs, cfg: SmootherConfig) -> tuple[Problem, int, list[str]]:
    """The smoothing problem of checked inputs, the camera measurements without a keyframe,
    and the warnings about secondary coverage."""
    spec = inputs.sensors
    selected = inputs.camera.rotations
    t_cam = (
        np.concatenate([selected.t_ref_s, selected.t_test_s])
        if selected is not None
        else np.zeros(0)
    )
    secondary = inputs.secondary
    intervals = build_intervals(
        inputs.primary,
        secondary,
        t_cam,
        cfg.keyframe_interval_s,
        store=spill.Appender,
        drop_pages=spill.evict,
    )
    cam = CameraMeasurements(
        np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3))
    )
    no_keyframe = 0
    if selected is not None:
        i = keyframe_index(intervals.t_kf_s, selected.t_ref_s)
        j = keyframe_index(intervals.t_kf_s, selected.t_test_s)
        ok = (i >= 0) & (j >= 0) & (j > i)
        no_keyframe = int(np.sum(~ok))
        order = np.argsort(j[ok], kind="stable")
        sel = np.flatnonzero(ok)[order]
        cam = CameraMeasurements(
            i[ok][order], j[ok][order], selected.theta_meas_c[sel], selected.cov_c_rad2[sel]
        )
    warnings = []
    if secondary is not None and not intervals.has_h.all():
        n = int(np.sum(~intervals.has_h))
        warnings.append(
            f"secondary gyro missing over {n} keyframe intervals: no delta factor there"
        )
    layout = ConstLayout(
        misalignment=cfg.estimate_misalignment,
        secondary=secondary is not None and cfg.estimate_secondary_errors,
        focal=len(cam.i) > 0,
        time_offset=len(cam.i) > 0 and cfg.estimate_camera_time_offset,
        secondary_time_offset=secondary is not None and cfg.estimate_secondary_time_offset,
    )
    problem = Problem(
        intervals=intervals,
        camera=cam,
        layout=layout,
        config=cfg,
        sigmas=prior_sigmas(spec, cfg.misalignment_prior_urad),
        arw_primary=spec.primary.arw_dprh * DPRH,
        arw_secondary=spec.secondary.arw_dprh * DPRH,
        use_delta=secondary is not None,
        drift_q=cfg.noise.drift_density(spec.primary),
        axis_b=spec.secondary_axis_b,
        R_bc=spec.R_bc,
        omega_ie_n=earth_rate_n(spec.latitude_deg * DEG),
        R_prior=inputs.R_nb0,
        gyro_t_s=inputs.primary.t_s,
        gyro_omega_b=inputs.primary.omega_b_radps,
        secondary_t_s=None if secondary is None else secondary.t_s,
        secondary_omega_h=None if secondary is None else secondary.omega_h_radps,
    )
    return problem, no_keyframe, warnings


class Smoother(Estimator):
    """A factor-graph smoother: build the problem, solve it (:meth:`solve_problem`), read it."""

    @abstractmethod
    def solve_problem(self, problem: Problem):
        """The :class:`~diacube.graph.solution.Solution` of ``problem``."""

    def solve(self, inputs: Inputs, config: SmootherConfig) -> Solved:
        problem, no_keyframe, warnings = build_problem(inputs, config)
        sol = self.solve_problem(problem)
        n_down = int(np.sum(sol.camera_weights < 0.5))
        if n_down:
            warnings.append(
                f"{n_down} camera measurements down-weighted below 0.5 by the robust loss"
            )
        states = keyframe_states(problem, sol.R_nb, sol.X, sol.P, sol.c, sol.P_c)
        _, omega_c, omega_f, R_gyro = full_rate(problem, inputs.log, states, sol.c)
        causal = None
        if sol.causal is not None:
            c = sol.causal
            causal = keyframe_states(problem, c.R_nb, c.X, c.P, c.c, c.P_c)
        sol.drop_pages()  # the states are views of its arrays, read again by the writer
        rejected = {NO_KEYFRAME: no_keyframe, REFERENCE_OUTSIDE_WINDOW: sol.rejected_outside_window}
        return Solved(
            keyframes=states,
            causal=causal,
            omega_corrected_b_radps=omega_c,
            omega_fused_b_radps=omega_f,
            R_nb_gyro=R_gyro,
            camera_used=len(problem.camera.i) - sol.rejected_outside_window,
            delta_used=bool(problem.use_delta and problem.intervals.has_h.any()),
            camera_rejected=rejected,
            warnings=tuple(warnings),
            estimated=_estimated(problem),
        )


def _estimated(problem: Problem) -> tuple[str, ...]:
    """The error terms the problem's constants hold (its layout)."""
    lay = problem.layout
    return (
        "s",
        "b_g",
        *(("s_h", "b_h") if lay.secondary else ()),
        *(("f_e",) if lay.focal else ()),
    )


class BatchSmoother(Smoother):
    """Fixed-interval batch smoothing of the whole log (:mod:`diacube.graph.batch`), segment
    by segment when it is longer than ``smoother.batch_segment_s`` allows
    (:mod:`diacube.graph.segments`)."""

    name = "batch"

    def solve_problem(self, problem: Problem):
        from diacube.graph.batch import solve_batch
        from diacube.graph.segments import segment_problem, solve_segmented

        segs = segment_problem(problem, problem.config.batch_segment_s)
        if segs.n == 1:
            return solve_batch(problem)
        return solve_segmented(problem, segs)


class Isam2Smoother(Smoother):
    """Incremental iSAM2 smoothing (:mod:`diacube.graph.isam`)."""

    name = "isam2"

    def solve_problem(self, problem: Problem):
        from diacube.graph.isam import solve_isam2

        return solve_isam2(problem)


class FixedLagSmoother(Smoother):
    """Fixed-lag smoothing with a window of ``smoother.fixed_lag_s`` (:mod:`diacube.graph.fixed_lag`)."""

    name = "fixed-lag"

    def solve_problem(self, problem: Problem):
        from diacube.graph.fixed_lag import solve_fixed_lag

        return solve_fixed_lag(problem)


def run_batch(
    log: Log, rotations: RelativeRotations | None, config: SmootherConfig
) -> EstimationResult:
    """Fixed-interval batch smoothing of the whole log (:mod:`diacube.graph.batch`)."""
    return BatchSmoother().run(log, rotations, config)


def run_isam2(
    log: Log, rotations: RelativeRotations | None, config: SmootherConfig
) -> EstimationResult:
    """Incremental iSAM2 smoothing: causal estimate at every keyframe and the final smoothed one."""
    return Isam2Smoother().run(log, rotations, config)


def run_fixed_lag(
    log: Log, rotations: RelativeRotations | None, config: SmootherConfig
) -> EstimationResult:
    """Fixed-lag smoothing with a bounded window of ``smoother.fixed_lag_s`` seconds."""
    return FixedLagSmoother().run(log, rotations, config)
