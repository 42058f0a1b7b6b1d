"""Monte Carlo benchmark suite: cases x estimators x seeds, against truth and the Cramér-Rao bound.

A :class:`Case` is a scenario, a duration and where the camera measurements come from:
``truth-fed`` (:func:`diacube.testing.truth_fed_rotations`, no images rendered; the frames
of the scenario's camera outages are rejected and counted, ``cam_outage``) or
``frontend`` (rendered images through :func:`diacube.frontend.pipeline.run_frontend`). A
trial is one case and one seed: :func:`run_trial` simulates the log from the seed (sensor
errors, noise, camera images and the initial attitude handed to the estimators, drawn from
its stated 1 deg prior), runs every applicable estimator on it and returns one row per
estimator. Nothing but the case and the seed crosses to a worker.

Per row (docs/design.md §6; errors are estimate minus truth):

- attitude error ``e_n = Log(R_est R_true^T)`` (NED) at the keyframes: RMS over time per
  axis and of the angle, 95th percentile and final angle, final per axis and along the
  Earth's spin axis (observable only through the initial-attitude prior);
- the attitude relative to the first keyframe (the maintenance figure,
  :func:`diacube.metrics.relative_attitude_error`): RMS over time and final angle, and the
  bound of the final one (``sqrt(trace P_rel)``, :attr:`diacube.graph.crlb.Bound.P_rel_att_rad2`,
  for a filter's or fixed-lag's first estimate from the data it had,
  :func:`_relative_bound_deg`);
- final errors of s, b_g, s_h, b_h, f_e, and the estimator's own sigmas; the true b_g is
  the simulator's time-varying drift (constant + bias-instability wander + rate random
  walk, ``Truth.b_g_radps``) averaged over the data the estimate uses
  (:func:`true_drift_at_keyframes`; the constant when the truth has none);
- NEES of attitude (3 dof, right perturbation ``Log(R_est^T R_true)``), s (3), b_g (3) and
  f_e (1) at the last keyframe and at the keyframe nearest mid-log;
- the Cramér-Rao bound (:func:`diacube.graph.crlb.cramer_rao`) of the information the
  estimator uses (:data:`INFORMATION`): at the end, and at mid-log smoothed (smoothers) or
  filtered (causal estimators); for s_h, b_h, f_e held at their priors by the estimator
  (``EstimationResult.unobservable``), the prior sigma;
- runtime, realtime factor, camera counts; for speed cases the read and decode floor,
  the frontend's time and the process's peak memory.

:func:`aggregate` reduces the rows per case and estimator: RMS and 95th percentile, the
ratio of the RMS error to the RMS bound, average NEES with its two-sided 95 % chi-square
interval, and the mean error in standard errors.
"""

import contextlib
import dataclasses
import resource
import signal
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diacube import so3
from diacube.app.config import RunConfig
from diacube.app.pipeline import NEEDS_CAMERA, applicable_estimators, run_estimator
from diacube.app.registry import ESTIMATORS
from diacube.errors import ConfigError
from diacube.metrics import (
    attitude_error_n,
    average_nees_interval,
    earth_axis_n,
    mean_in_standard_errors,
    ned_covariance_rad2,
    nees,
    relative_attitude_error,
)
from diacube.testing import OUTAGE_REASON
from diacube.units import DEG, DPH, PPM

CAMERA_SOURCES = ("truth-fed", "frontend")
AXES = ("x", "y", "z")
NED = ("north", "east", "down")
MIB = 1024.0 * 1024.0
Z_FLAG = 3.0
"""Mean error beyond this many standard errors is flagged as a bias."""

INFORMATION: dict[str, tuple[bool, bool]] = {
    "primaries-only": (False, False),
    "diacube-only": (True, False),
    "camera-primaries": (False, True),
}
"""(secondary gyro, camera) each estimator uses; every other estimator uses both. The bound
of an estimator is that of the information it uses."""

CAUSAL_KINDS = frozenset({"filter", "reference"})
"""Registry kinds whose keyframe estimates are causal: their mid-log bound is the filtered one."""

TIME_LIMIT_BASE_S = 60.0
TIME_LIMIT_PER_LOG_S = 0.5
"""An estimator gets ``60 s + 0.5 x log length`` (2x realtime on long logs); beyond it the
row fails with 'timed out' (enforced in a worker's main thread: the local pool; Dask runs
tasks in threads, where no limit applies)."""

SPEED_COLUMNS = (
    "read_s",
    "decode_s",
    "frontend_s",
    "floor_s",
    "runtime_over_floor",
    "peak_rss_mib",
)
"""Timing columns that only the speed cases measure (averaged over the finite values)."""

TIMING_COLUMNS = (
    "runtime_s",
    "realtime_factor",
    "trial_wall_s",
    "trial_cpu_s",
    "crlb_s",
    *SPEED_COLUMNS,
)
"""Columns that measure the machine, not the estimate: they differ between reruns."""


@dataclass(frozen=True)
class Case:
    """One benchmark case.

    Attributes:
        scenario: simulator scenario name.
        duration_s: log length, s.
        camera: 'truth-fed' or 'frontend'.
        estimators: estimator names, or None for every applicable one.
        max_trials: at most this many seeds of the case (None: all the suite's trials).
        speed: also time reading and decoding the log (written to MCAP and read back), the
            floor every stage is compared with, and record the peak memory.
    """

    scenario: str
    duration_s: float
    camera: str = "truth-fed"
    estimators: tuple[str, ...] | None = None
    max_trials: int | None = None
    speed: bool = False

    def __post_init__(self) -> None:
        if self.camera not in CAMERA_SOURCES:
            raise ConfigError(
                f"unknown camera source {self.camera!r} (choose from {', '.join(CAMERA_SOURCES)})",
                field="camera",
            )

    @property
    def time_limit_s(self) -> float:
        """Wall-clock limit of one estimator on this case (:data:`TIME_LIMIT_BASE_S`)."""
        return TIME_LIMIT_BASE_S + TIME_LIMIT_PER_LOG_S * self.duration_s

    @property
    def name(self) -> str:
        minutes = self.duration_s / 60.0
        length = f"{minutes:g}min" if self.duration_s >= 600 else f"{self.duration_s:g}s"
        return f"{self.scenario}-{length}-{self.camera}" + ("-speed" if self.speed else "")


_HOUR_S = 3600.0
_TEN_MIN_S = 600.0
SCENARIOS = ("survey", "stare", "vehicle", "degraded")
SUITES: dict[str, tuple[Case, ...]] = {
    "quick": (
        Case("survey", 120.0, speed=True),
        Case("stare", 90.0),
        Case("vehicle", 90.0),
        Case("survey", 30.0, camera="frontend", speed=True),
    ),
    "full": (
        *(Case(s, _TEN_MIN_S, camera="frontend", speed=s == "survey") for s in SCENARIOS),
        *(Case(s, _HOUR_S, speed=s == "survey") for s in SCENARIOS),
        Case("survey", _HOUR_S, camera="frontend", max_trials=3, speed=True),
        *(Case("survey", m * 60.0, max_trials=1, speed=True) for m in (10, 20, 40)),
    ),
    "acceptance": (
        *(Case(s, _TEN_MIN_S, camera="frontend") for s in SCENARIOS),
        *(Case(s, _HOUR_S) for s in SCENARIOS),
        *(Case(s, _HOUR_S, camera="frontend", max_trials=3) for s in SCENARIOS),
    ),
}
"""``quick``: short logs, under 10 min on 2 cores with 3 trials. ``full``: every scenario at
10 min (rendered images through the frontend) and at 60 min (truth-fed camera), the 1-hour
case through the frontend (at most 3 seeds) with the per-stage times against the read and
decode floor, and the cost against the log length (survey truth-fed at 10, 20, 40 and 60
min, speed rows). ``acceptance``: the estimator acceptance runs (docs/benchmarks.md): every
scenario at 10 min through the frontend and at 60 min truth-fed (run with ``--trials 12``
or more), and at 60 min through the frontend (at most 3 seeds)."""


def get_suite(name: str) -> tuple[Case, ...]:
    """The cases of suite ``name``; ConfigError naming the choices otherwise."""
    if name not in SUITES:
        raise ConfigError(
            f"unknown suite {name!r} (choose from {', '.join(SUITES)})", field="--suite"
        )
    return SUITES[name]


def select_cases(cases: Sequence[Case], patterns: str | None) -> tuple[Case, ...]:
    """The cases whose name contains one of the comma-separated ``patterns`` (all when
    None); ConfigError naming the case names when a pattern matches none."""
    if patterns is None:
        return tuple(cases)
    wanted = [p.strip() for p in patterns.split(",") if p.strip()]
    for p in wanted:
        if not any(p in case.name for case in cases):
            names = ", ".join(case.name for case in cases)
            raise ConfigError(f"{p!r} matches no case (cases: {names})", field="--cases")
    return tuple(case for case in cases if any(p in case.name for p in wanted))


def trials_of(cases: Sequence[Case], n_trials: int) -> list[tuple[Case, int]]:
    """Every (case, seed) of a suite run: seeds ``0 .. min(n_trials, max_trials) - 1``."""
    if n_trials < 1:
        raise ConfigError(f"must be >= 1, got {n_trials}", field="--trials")
    out = []
    for case in cases:
        n = n_trials if case.max_trials is None else min(n_trials, case.max_trials)
        out += [(case, seed) for seed in range(n)]
    return out


def estimator_names(case: Case, log=None) -> list[str]:
    """The case's estimators: those it lists, else every one that applies to ``log``
    (:func:`diacube.app.pipeline.applicable_estimators`; a truth-fed camera counts as a
    camera). Without a log: the listed ones or every registered one."""
    if case.estimators is not None:
        return list(case.estimators)
    if log is None:
        return list(ESTIMATORS)
    names = set(applicable_estimators(log))
    if case.camera == "truth-fed":
        names |= NEEDS_CAMERA
    return [n for n in ESTIMATORS if n in names]


def run_trial(case: Case, seed: int, config: RunConfig | None = None) -> list[dict]:
    """Simulate the case's log from ``seed``, run its estimators, return one row each.

    A failing estimator gives a row with ``status`` 'failed' and its error; a failure
    before the estimators (simulation, frontend, bound) gives such a row for every one.
    """
    from diacube.progress import set_quiet

    set_quiet(True)
    config = RunConfig() if config is None else config
    base = {"case": case.name, "scenario": case.scenario, "duration_s": case.duration_s}
    base |= {"camera": case.camera, "seed": seed}
    t_start, cpu_start = time.perf_counter(), time.process_time()
    names = estimator_names(case)
    try:
        log, rotations, speed = _inputs(case, seed, config)
        names = estimator_names(case, log)
        t_bound = time.perf_counter()
        bounds = _bounds(log, rotations, names, config)
        crlb_s = time.perf_counter() - t_bound
    except Exception as exc:  # noqa: BLE001 - recorded in its rows, never dropped
        return [base | {"estimator": n, "status": "failed", "error": _one_line(exc)} for n in names]
    rows = []
    for name in names:
        row = base | {"estimator": name}
        try:
            with time_limit(case.time_limit_s):
                result = run_estimator(name, log, rotations, config)
            row |= {"status": "ok", "error": ""}
            row |= trial_metrics(result, log, bounds[INFORMATION.get(name, (True, True))], name)
            if case.speed:
                row["runtime_over_floor"] = row["runtime_s"] / speed["floor_s"]
        except Exception as exc:  # noqa: BLE001 - recorded in its rows, never dropped
            row |= {"status": "failed", "error": _one_line(exc)}
        rows.append(row)
    wall, cpu = time.perf_counter() - t_start, time.process_time() - cpu_start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0 / MIB
    for row in rows:
        row |= {"trial_wall_s": wall, "trial_cpu_s": cpu, "crlb_s": crlb_s}
        row |= speed
        if case.speed:
            row["peak_rss_mib"] = peak
    return rows


class EstimatorTimeout(Exception):
    """An estimator ran past its case's time limit."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise :class:`EstimatorTimeout` in the block after ``seconds`` of wall time (SIGALRM;
    a no-op outside the main thread, where signals cannot be delivered)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum, frame):
        raise EstimatorTimeout(f"timed out after {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    where = traceback.extract_tb(exc.__traceback__)
    return f"{text} (at {Path(where[-1].filename).name}:{where[-1].lineno})" if where else text


def trial_log(case: Case, seed: int):
    """The trial's simulated log; with images, rendered from a scene of its own
    (``procedural_panorama(seed)``), so that the frontend's scene-dependent errors are drawn
    anew per trial like the noise, instead of one scene's systematic error reading as a bias
    over the trials (docs/benchmarks.md)."""
    from diacube.sim.panorama import procedural_panorama
    from diacube.sim.simulate import simulate_log

    images = case.camera == "frontend"
    panorama = procedural_panorama(seed) if images else None
    return simulate_log(
        case.scenario, case.duration_s, seed, images=images, panorama=panorama, progress=False
    )


def _inputs(case: Case, seed: int, config: RunConfig):
    """The trial's log, camera measurements and (speed cases) the stage times."""
    from diacube.sim.scenarios import get_scenario
    from diacube.testing import truth_fed_rotations

    images = case.camera == "frontend"
    log = trial_log(case, seed)
    speed: dict = {}
    if case.speed:
        log, speed = _read_back(log)
    if not images:
        outages = get_scenario(case.scenario).outage_windows_s(case.duration_s)
        return log, truth_fed_rotations(log, seed, outages_s=outages), speed
    from diacube.frontend.pipeline import FrontendTiming, for_estimators, run_frontend

    timing = FrontendTiming()
    measured = run_frontend(log.camera, config.frontend, progress=False, timing=timing)
    if case.speed:
        speed["decode_s"] = timing.decode_s
        speed["frontend_s"] = timing.process_s
        speed["floor_s"] = speed["read_s"] + timing.decode_s
    handed = for_estimators(measured, config.frontend)
    return log, handed, speed | _frontend_honesty(log, measured, handed)


def _frontend_honesty(log, measured, handed) -> dict[str, float]:
    """The frontend's rows against the truth (:func:`diacube.app.frontend_evaluation.honesty`)."""
    from diacube.app import frontend_evaluation as evaluation

    expected = evaluation.expected_from_truth(measured, log)
    return evaluation.honesty(measured, handed, evaluation.rotation_errors(measured, expected))


def _read_back(log):
    """Write ``log`` to MCAP and read it back, timing the read (the floor without images)."""
    from diacube.logs.reader import read_log
    from diacube.logs.writer import write_log

    with tempfile.TemporaryDirectory(prefix="diacube-bench-") as tmp:
        path = Path(tmp) / "trial.mcap"
        write_log(path, log)
        t0 = time.perf_counter()
        back = read_log(path)
        read_s = time.perf_counter() - t0
    return back, {"read_s": read_s, "floor_s": read_s}


def _bounds(log, rotations, names, config: RunConfig) -> dict:
    """Cramér-Rao bounds of each information set the estimators use."""
    from diacube.graph.crlb import cramer_rao

    out = {}
    for name in names:
        info = INFORMATION.get(name, (True, True))
        if info in out:
            continue
        secondary, camera = info
        cut = log if secondary else dataclasses.replace(log, secondary=None)
        out[info] = cramer_rao(cut, rotations if camera else None, config.smoother)
    return out


def _nearest(t_s: np.ndarray, t: float) -> int:
    return int(np.argmin(np.abs(np.asarray(t_s) - t)))


def true_drift_at_keyframes(truth, t_kf_s: np.ndarray, causal: bool) -> np.ndarray:
    """The true primary drift each keyframe's estimate is compared with (K, 3), rad/s.

    The mean of the simulator's time-varying drift (``Truth.b_g_radps``: constant +
    bias-instability wander + rate random walk) over the data the estimate is conditioned
    on: from the first keyframe to keyframe k for a causal estimator, to the last keyframe
    for a smoother. The estimators' drift does not follow the flicker wander (it is constant
    on the default data sheet, docs/estimator_consistency.md §8 and §22): against the bias
    at the keyframe the batch drift ANEES reads 12.4-12.9 on 600-s logs, against this mean
    3.5-4.0. The constant drift when the truth has no time-varying drift.
    """
    t_kf_s = np.asarray(t_kf_s, dtype=float)
    if truth.b_g_radps is None:
        return np.tile(truth.errors.drift_dph * DPH, (len(t_kf_s), 1))
    start = int(np.searchsorted(truth.t_s, t_kf_s[0] - 1e-9))
    stop = np.maximum(np.searchsorted(truth.t_s, t_kf_s + 1e-9, side="right"), start + 1)
    cum = np.cumsum(truth.b_g_radps[start:], axis=0)
    upto = cum[np.minimum(stop, len(truth.t_s)) - start - 1] / (stop - start)[:, None]
    return upto if causal else np.tile(upto[-1], (len(t_kf_s), 1))


def trial_metrics(result, log, bounds, name: str) -> dict:
    """Errors, NEES and bounds of one estimator's result on one simulated log (module doc)."""
    from diacube.graph.crlb import attitude_sigmas_deg
    from diacube.testing import truth_attitude_at

    k, truth = result.keyframes, log.truth
    errors = truth.errors
    R_true = truth_attitude_at(log, k.t_s)
    e_n = attitude_error_n(k.R_nb, R_true) / DEG
    angle = np.linalg.norm(e_n, axis=1)
    rel_angle = np.linalg.norm(relative_attitude_error(k.R_nb, R_true), axis=1) / DEG
    u = earth_axis_n(log.sensors.latitude_deg * DEG)
    row: dict = {
        "runtime_s": result.runtime_s,
        "realtime_factor": log.duration_s / result.runtime_s,
        "cam_measurements": result.camera.measurements,
        "cam_accepted": result.camera.accepted,
        "cam_rejected": result.camera.rejected,
        "cam_outage": result.camera.rejected_by_reason.get(OUTAGE_REASON, 0),
        "att_rms_angle_deg": float(np.sqrt(np.mean(angle**2))),
        "att_p95_angle_deg": float(np.percentile(angle, 95)),
        "att_final_angle_deg": float(angle[-1]),
        "att_final_earth_axis_deg": float(e_n[-1] @ u),
        "held": " ".join(sorted(result.unobservable)),
        "att_rel_rms_angle_deg": float(np.sqrt(np.mean(rel_angle**2))),
        "att_rel_final_angle_deg": float(rel_angle[-1]),
        "crlb_att_rel_end_deg": _relative_bound_deg(bounds, log.sensors, name),
    }
    P_n_end = ned_covariance_rad2(R_true[-1], k.P_att_rad2[-1])
    for i, axis in enumerate(NED):
        row[f"att_rms_{axis}_deg"] = float(np.sqrt(np.mean(e_n[:, i] ** 2)))
        row[f"att_final_{axis}_deg"] = float(e_n[-1, i])
        row[f"att_sigma_{axis}_deg"] = float(np.sqrt(P_n_end[i, i]) / DEG)
    causal = ESTIMATORS[name].kind in CAUSAL_KINDS
    b_true = true_drift_at_keyframes(truth, k.t_s, causal)
    s_err = (k.s[-1] - errors.scale_factor_ppm * PPM) / PPM
    bg_err = (k.b_g_radps[-1] - b_true[-1]) / DPH
    for i, axis in enumerate(AXES):
        row[f"s_err_{axis}_ppm"] = float(s_err[i])
        row[f"s_sigma_{axis}_ppm"] = float(np.sqrt(k.P_s[-1, i, i]) / PPM)
        row[f"bg_err_{axis}_dph"] = float(bg_err[i])
        row[f"bg_sigma_{axis}_dph"] = float(np.sqrt(k.P_bg[-1, i, i]) / DPH)
    scalars = (
        ("s_h", k.s_h, k.var_s_h, errors.secondary_scale_factor_ppm * PPM, PPM, "ppm"),
        ("b_h", k.b_h_radps, k.var_b_h, errors.secondary_drift_dph * DPH, DPH, "dph"),
        ("f_e", k.f_e, k.var_f_e, errors.focal_error_ppm * PPM, PPM, "ppm"),
    )
    for term, est, var, true, unit, label in scalars:
        row[f"{term}_err_{label}"] = float((est[-1] - true) / unit)
        row[f"{term}_sigma_{label}"] = float(np.sqrt(var[-1]) / unit)
    for term, (est, var, true_s) in _latencies(k, errors).items():
        estimated = est is not None
        row[f"{term}_err_ms"] = float((est[-1] - true_s) * 1e3) if estimated else np.nan
        row[f"{term}_sigma_ms"] = float(np.sqrt(var[-1]) * 1e3) if estimated else np.nan

    mid_bound = bounds.mid_filtered if causal else bounds.mid_smoothed
    for where, bound in (("end", bounds.end), ("mid", mid_bound)):
        j = len(k.t_s) - 1 if where == "end" else _nearest(k.t_s, bound.t_s)
        row |= _nees_at(k, j, log, R_true[j], b_true[j], where)
        sig = attitude_sigmas_deg(bound)
        for axis, value in sig.items():
            row[f"crlb_att_{axis}_{where}_deg"] = value
        if where == "end":
            for i, axis in enumerate(AXES):
                row[f"crlb_s_{axis}_ppm"] = float(np.sqrt(bound.P_s[i, i]) / PPM)
                row[f"crlb_bg_{axis}_dph"] = float(np.sqrt(bound.P_bg[i, i]) / DPH)
            priors = _held_priors(log.sensors, result.unobservable)
            row["crlb_s_h_ppm"] = priors.get("s_h", float(np.sqrt(bound.var_s_h) / PPM))
            row["crlb_b_h_dph"] = priors.get("b_h", float(np.sqrt(bound.var_b_h) / DPH))
            row["crlb_f_e_ppm"] = priors.get("f_e", float(np.sqrt(bound.var_f_e) / PPM))
        else:
            e_mid = attitude_error_n(k.R_nb[j], R_true[j]) / DEG
            row["t_mid_s"] = float(k.t_s[j])
            for i, axis in enumerate(NED):
                row[f"att_mid_{axis}_deg"] = float(e_mid[i])
    return row


def _relative_bound_deg(bounds, sensors, name: str) -> float:
    """``sqrt(trace)`` of the bound of the final attitude relative to the first keyframe, deg,
    for the estimator's own first estimate: smoothed (batch, iSAM2), given two windows of
    data (fixed-lag: ``start_lagged``) or given only the initial-attitude prior (filters and
    references: it is their first estimate). The later correction of the absolute attitude
    then counts in the relative error (:meth:`diacube.graph.crlb.Bound.relative_with_start`)."""
    end = bounds.end
    if name == "fixed-lag":
        P_rel = end.relative_with_start(bounds.start_lagged.P_att_rad2)
    elif ESTIMATORS[name].kind in CAUSAL_KINDS:
        P_rel = end.relative_with_start((sensors.initial_attitude_sigma_deg * DEG) ** 2 * np.eye(3))
    else:
        P_rel = end.P_rel_att_rad2
    return float(np.sqrt(np.trace(P_rel)) / DEG)


def _latencies(k, errors) -> dict[str, tuple]:
    """``(estimate (K,) s or None, variance (K,), truth s)`` of tau_c and tau_h."""
    return {
        "tau_c": (k.tau_c_s, k.var_tau_c, errors.camera_time_offset_ms * 1e-3),
        "tau_h": (k.tau_h_s, k.var_tau_h, errors.secondary_time_offset_ms * 1e-3),
    }


def _held_priors(sensors, unobservable: tuple[str, ...]) -> dict[str, float]:
    """Prior sigmas (ppm, deg/h) of the secondary and focal terms an estimator holds at
    their priors (``EstimationResult.unobservable``): the bound of an estimator that does
    not estimate a term is its prior, not the bound of an estimator that does."""
    priors = {
        "s_h": sensors.secondary.scale_factor_sigma_ppm,
        "b_h": sensors.secondary.bias_sigma_dph,
        "f_e": sensors.camera.focal_error_sigma_ppm,
    }
    return {term: float(sigma) for term, sigma in priors.items() if term in unobservable}


def _nees_at(k, j: int, log, R_true_j: np.ndarray, b_true_j: np.ndarray, where: str) -> dict:
    """NEES of attitude (right perturbation), s, b_g (against ``b_true_j``) and f_e at
    keyframe ``j``."""
    errors = log.truth.errors
    dtheta = so3.log(k.R_nb[j].T @ R_true_j)
    out = {
        f"nees_att_{where}": float(nees(dtheta, k.P_att_rad2[j])),
        f"nees_s_{where}": float(nees(k.s[j] - errors.scale_factor_ppm * PPM, k.P_s[j])),
        f"nees_bg_{where}": float(nees(k.b_g_radps[j] - b_true_j, k.P_bg[j])),
        f"nees_fe_{where}": float((k.f_e[j] - errors.focal_error_ppm * PPM) ** 2 / k.var_f_e[j]),
    }
    for term, (est, var, true_s) in _latencies(k, errors).items():
        value = np.nan if est is None else (est[j] - true_s) ** 2 / var[j]
        out[f"nees_{term}_{where}"] = float(value)
    return out


NEES_TERMS = {"att": 3, "s": 3, "bg": 3, "fe": 1, "tau_c": 1, "tau_h": 1}
"""NEES terms and their degrees of freedom (the latencies NaN where not estimated)."""


AGREEMENT_TERMS = (
    *(f"att_final_{a}_deg:att_sigma_{a}_deg" for a in NED),
    *(f"s_err_{a}_ppm:s_sigma_{a}_ppm" for a in AXES),
    *(f"bg_err_{a}_dph:bg_sigma_{a}_dph" for a in AXES),
    "f_e_err_ppm:f_e_sigma_ppm",
    "tau_c_err_ms:tau_c_sigma_ms",
)
"""``error:sigma`` columns of the final estimates compared with batch's (same truth, so the
difference of errors is the difference of estimates)."""


def aggregate(rows: Sequence[dict]) -> list[dict]:
    """Per (case, estimator), in first-seen order: the module docstring's figures."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["case"], row["estimator"]), []).append(row)
    batch = {
        (r["case"], r["seed"]): r for r in rows if r["estimator"] == "batch" and r["status"] == "ok"
    }
    out = []
    for (case, est), g in groups.items():
        agg = _aggregate_group(case, est, g)
        if est != "batch" and agg.get("trials", 0) > agg.get("failed", 0):
            agg["agree_batch_max_sigma"] = _agreement(g, batch)
        out.append(agg)
    return out


def _agreement(rows: Sequence[dict], batch: dict) -> float:
    """Largest ``|x - x_batch| / sigma_batch`` of the final estimates over the trials and
    :data:`AGREEMENT_TERMS` but those either holds at its prior (``held``); NaN without a
    batch row of the same seed."""
    worst = np.nan
    for r in rows:
        b = batch.get((r["case"], r["seed"]))
        if r["status"] != "ok" or b is None:
            continue
        held = set(str(r.get("held", "")).split()) | set(str(b.get("held", "")).split())
        for term in AGREEMENT_TERMS:
            err, sigma = term.split(":")
            if err.split("_err")[0] in held:
                continue
            z = abs(float(r[err]) - float(b[err])) / float(b[sigma])
            if np.isfinite(z):
                worst = z if not np.isfinite(worst) else max(worst, z)
    return float(worst)


def _col(rows: Sequence[dict], key: str) -> np.ndarray:
    return np.array([r.get(key, np.nan) for r in rows], dtype=float)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _aggregate_group(case: str, estimator: str, rows: list[dict]) -> dict:
    ok = [r for r in rows if r["status"] == "ok"]
    out: dict = {"case": case, "estimator": estimator, "trials": len(rows)}
    out["failed"] = len(rows) - len(ok)
    out["errors"] = sorted({r["error"] for r in rows if r["status"] != "ok"})
    n = len(ok)
    if n == 0:
        return out
    out["att_rms_angle_deg"] = _rms(_col(ok, "att_rms_angle_deg"))
    out["att_p95_angle_deg"] = float(np.percentile(_col(ok, "att_p95_angle_deg"), 95))
    out["att_final_angle_rms_deg"] = _rms(_col(ok, "att_final_angle_deg"))
    out["att_final_angle_p95_deg"] = float(np.percentile(_col(ok, "att_final_angle_deg"), 95))
    for axis in NED:
        out[f"att_rms_{axis}_deg"] = _rms(_col(ok, f"att_rms_{axis}_deg"))
        out[f"att_p95_{axis}_deg"] = float(
            np.percentile(np.abs(_col(ok, f"att_final_{axis}_deg")), 95)
        )
    ratios = {}
    for axis in (*NED, "earth_axis"):
        err_key = "att_final_earth_axis_deg" if axis == "earth_axis" else f"att_final_{axis}_deg"
        ratios[f"att_{axis}"] = _rms(_col(ok, err_key)) / _rms(_col(ok, f"crlb_att_{axis}_end_deg"))
    for axis in AXES:
        ratios[f"s_{axis}"] = _rms(_col(ok, f"s_err_{axis}_ppm")) / _rms(
            _col(ok, f"crlb_s_{axis}_ppm")
        )
        ratios[f"bg_{axis}"] = _rms(_col(ok, f"bg_err_{axis}_dph")) / _rms(
            _col(ok, f"crlb_bg_{axis}_dph")
        )
    for term, label in (("s_h", "ppm"), ("b_h", "dph"), ("f_e", "ppm")):
        ratios[term] = _rms(_col(ok, f"{term}_err_{label}")) / _rms(
            _col(ok, f"crlb_{term}_{label}")
        )
    out |= {f"ratio_{k}": v for k, v in ratios.items()}
    out["att_rel_final_angle_rms_deg"] = _rms(_col(ok, "att_rel_final_angle_deg"))
    out["ratio_att_rel"] = out["att_rel_final_angle_rms_deg"] / _rms(
        _col(ok, "crlb_att_rel_end_deg")
    )
    out["ratio_att_worst_ned"] = max(ratios[f"att_{a}"] for a in NED)
    out["ratio_s_worst"] = max(ratios[f"s_{a}"] for a in AXES)
    out["ratio_bg_worst"] = max(ratios[f"bg_{a}"] for a in AXES)
    for term, dof in NEES_TERMS.items():
        lo, hi = average_nees_interval(n, dof)
        for where in ("end", "mid"):
            values = _col(ok, f"nees_{term}_{where}")
            anees = float(np.mean(values)) if np.isfinite(values).all() else np.nan
            out[f"anees_{term}_{where}"] = anees
            out[f"anees_{term}_{where}_outside"] = (
                bool(np.isfinite(anees)) and not lo <= anees <= hi
            )
        out[f"anees_{term}_interval"] = (lo, hi)
    bias_cols = [f"att_final_{a}_deg" for a in NED]
    bias_cols += [f"s_err_{a}_ppm" for a in AXES] + [f"bg_err_{a}_dph" for a in AXES]
    bias_cols += ["f_e_err_ppm", "tau_c_err_ms", "tau_h_err_ms"]
    z = mean_in_standard_errors(np.column_stack([_col(ok, c) for c in bias_cols]))
    out["bias_z"] = dict(zip(bias_cols, (float(v) for v in z), strict=True))
    out["bias_worst_z"] = float(np.max(np.abs(z))) if n > 1 else float("nan")
    out["bias_flag"] = bool(n > 1 and out["bias_worst_z"] > Z_FLAG)
    out["runtime_s"] = float(np.mean(_col(ok, "runtime_s")))
    out["realtime_factor"] = float(np.mean(_col(ok, "realtime_factor")))
    out["cam_accepted"] = float(np.mean(_col(ok, "cam_accepted")))
    out["cam_measurements"] = float(np.mean(_col(ok, "cam_measurements")))
    out["cam_outage"] = float(np.mean(_col(ok, "cam_outage")))
    if "fe_frames" in ok[0]:
        frames = float(np.sum(_col(ok, "fe_frames")))
        out["fe_frames"] = frames
        out["fe_accepted"] = float(np.sum(_col(ok, "fe_accepted")))
        out["fe_two_view_fraction"] = float(np.sum(_col(ok, "fe_two_view_tested"))) / frames
        out["fe_two_view_accepted"] = float(np.sum(_col(ok, "fe_two_view_accepted")))
        out["fe_beyond_tail"] = float(np.sum(_col(ok, "fe_beyond_tail")))
        out["fe_nees_max"] = float(np.max(_col(ok, "fe_nees_max")))
        accepted = _col(ok, "fe_accepted")
        out["fe_nees_mean"] = float(np.nansum(_col(ok, "fe_nees_mean") * accepted) / accepted.sum())
    out["crlb_att_earth_axis_deg"] = _rms(_col(ok, "crlb_att_earth_axis_end_deg"))
    out["crlb_att_north_deg"] = _rms(_col(ok, "crlb_att_north_end_deg"))
    out["crlb_att_east_deg"] = _rms(_col(ok, "crlb_att_east_end_deg"))
    out["crlb_att_down_deg"] = _rms(_col(ok, "crlb_att_down_end_deg"))
    for key in SPEED_COLUMNS:
        vals = _col(ok, key)
        if np.isfinite(vals).any():
            out[key] = float(np.nanmean(vals))
    return out
