"""Run summary: the stable JSON record of one estimation and its terminal tables.

:func:`summarize` turns an :class:`~diacube.results.EstimationResult` into the dict whose
keys are documented in ``docs/summary_json.md``. Values are
in user units (deg, deg/h, ppm); sensor errors follow the correction convention of
:mod:`diacube.sensors` (docs/design.md §2, patent eq. 2); the error of an estimate is
``estimate - truth``. Attitude errors are rotation vectors in NED,
``e_n = Log(R_nb_est R_nb_true^T)`` (north, east, down and the angle ``|e_n|``), and the
error of the attitude relative to the start, over the primary sample times
(:mod:`diacube.metrics`, docs/design.md §6). Heading/pitch/roll are not an attitude error.

Without accelerometers, rotation about the Earth's spin axis is observable only through the
initial attitude (docs/design.md §6): the summary names that direction and the estimator's
sigma along it (:func:`diacube.metrics.earth_axis_sigma_rad`).
"""

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from diacube.atomic import atomic_path
from diacube.diagnostics import DiagnosticsConfig, diagnose, json_float
from diacube.frames import rotation_interpolator
from diacube.logs.spill import evict, evict_fields
from diacube.metrics import (
    attitude_error_n,
    earth_axis_n,
    earth_axis_sigma_rad,
    relative_attitude_error,
)
from diacube.relative_rotations import RelativeRotations
from diacube.results import EstimationResult, KeyframeStates
from diacube.sensors import SensorErrors
from diacube.streams import Log
from diacube.units import DEG, DPH, PPM

URAD = 1e-6
"""1 urad in rad."""
MS = 1e-3
"""1 ms in s."""

AXES_NED = ("north", "east", "down")
"""Components of the attitude error vector ``e_n`` (NED)."""

UNOBSERVABLE_DIRECTION = "rotation about the Earth's spin axis"
UNOBSERVABLE_NOTE = (
    "Without accelerometers, rotation about the Earth's spin axis is observable only through "
    "the initial attitude"
)
"""What the sensors cannot see (docs/design.md §6), in words for the summary and tables."""

SAME_TIME_TOL_S = 1e-6
"""Truth stamps within this of the gyro stamps are taken as the same instants."""


def _vec(values: np.ndarray) -> list[float | None]:
    return [json_float(v) for v in np.asarray(values, dtype=float).ravel()]


PAIR_CHUNK = 8192
"""Samples compared per block by the attitude statistics (bounds their temporaries)."""


def attitude_pair_chunks(
    result: EstimationResult, log: Log, chunk: int | None = None, last_only: bool = False
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Estimated and true attitude at the same instants, in time order, ``chunk`` samples
    (default :data:`PAIR_CHUNK`) at a time: ``(t_s, R_nb_est, R_nb_true)`` of shapes (M,), (M, 3, 3), (M, 3, 3);
    with ``last_only`` the last of these blocks only (the same numbers, without reading the
    others).

    Simulated logs sample truth at the primary sample times; otherwise (imported ground
    truth) the truth is interpolated (slerp) and only gyro times inside the truth span
    are compared. Nothing is yielded when the log has no truth attitude or no gyro time
    falls inside it. Truth pages parked on disk by the reader are dropped from memory once
    compared (:func:`diacube.logs.spill.evict`).
    """
    truth = log.truth
    t_s = np.asarray(result.t_gyro_s, dtype=float)
    chunk = PAIR_CHUNK if chunk is None else chunk
    if truth is None or len(truth.t_s) == 0 or len(t_s) == 0:
        return
    if _same_instants(truth.t_s, t_s, chunk):
        first = (len(t_s) - 1) // chunk * chunk if last_only else 0
        for a in range(first, len(t_s), chunk):
            b = a + chunk
            yield t_s[a:b], result.R_nb_gyro[a:b], truth.R_nb[a:b]
            evict(truth.R_nb, a, b)
            evict(result.R_nb_gyro, a, b)
        return
    if len(truth.t_s) < 2:
        return
    a = int(np.searchsorted(t_s, truth.t_s[0], side="left"))
    b = int(np.searchsorted(t_s, truth.t_s[-1], side="right"))
    if b <= a:
        return
    at = rotation_interpolator(truth.t_s, truth.R_nb)
    first = a + (b - 1 - a) // chunk * chunk if last_only else a
    for c in range(first, b, chunk):
        d = min(c + chunk, b)
        yield t_s[c:d], result.R_nb_gyro[c:d], at(t_s[c:d])
        evict(result.R_nb_gyro, c, d)


def _same_instants(t_truth_s: np.ndarray, t_s: np.ndarray, chunk: int) -> bool:
    """Truth stamped at the gyro's instants: as many stamps, each within
    :data:`SAME_TIME_TOL_S` (``np.allclose`` with ``rtol = 0``), compared ``chunk`` stamps at
    a time, the pages of file-backed stamps dropped once compared (docs/design.md §9)."""
    if len(t_truth_s) != len(t_s):
        return False
    for a in range(0, len(t_s), chunk):
        b = a + chunk
        same = np.allclose(t_truth_s[a:b], t_s[a:b], rtol=0, atol=SAME_TIME_TOL_S)
        for array in (t_truth_s, t_s):
            evict(array)  # and the cached pages a read maps beyond the block
        if not same:
            return False
    return True


class _Stats:
    """Running ``{rms, max, final}`` of ``n`` series given block by block: rms, max of the
    absolute value, final signed."""

    def __init__(self, n: int) -> None:
        self.count = 0
        self.sum_sq = np.zeros(n)
        self.max_abs = np.zeros(n)
        self.final = np.zeros(n)

    def add(self, values: np.ndarray) -> None:
        """Add a block of shape (M, n)."""
        self.count += len(values)
        self.sum_sq += np.sum(values**2, axis=0)
        self.max_abs = np.maximum(self.max_abs, np.max(np.abs(values), axis=0))
        self.final = values[-1]

    def get(self, i: int) -> dict:
        return {
            "rms": json_float(np.sqrt(self.sum_sq[i] / self.count)),
            "max": json_float(self.max_abs[i]),
            "final": json_float(self.final[i]),
        }


def attitude_summary(result: EstimationResult, log: Log) -> tuple[dict | None, dict | None]:
    """``(attitude_error_deg, relative_attitude_error_deg)`` of the summary, None without
    truth: per NED component and the angle ``{rms, max, final}``; relative: the angle.

    One pass over :func:`attitude_pair_chunks`: memory does not grow with the log."""
    absolute = _Stats(4)
    relative = _Stats(1)
    first = None
    for _, R_est, R_true in attitude_pair_chunks(result, log):
        if first is None:
            first = R_est[0], R_true[0]
        e_deg = attitude_error_n(R_est, R_true) / DEG
        absolute.add(np.column_stack([e_deg, np.linalg.norm(e_deg, axis=1)]))
        rel = relative_attitude_error(R_est, R_true, R_nb_est0=first[0], R_nb_true0=first[1])
        relative.add(np.linalg.norm(rel, axis=1)[:, None] / DEG)
    if first is None:
        return None, None
    out = {axis: absolute.get(i) for i, axis in enumerate(AXES_NED)}
    out["angle"] = absolute.get(3)
    return out, {"angle": relative.get(0)}


def unobservable_direction(result: EstimationResult, log: Log) -> dict:
    """The direction the sensors cannot see and the estimator's sigma along it.

    ``u = earth_axis_n(latitude)``; sigma ``sqrt(u^T R P R^T u)`` at the first and the final
    keyframe (the first one is the initial-attitude prior for a filter; an honest estimator
    keeps the final one at the prior plus the relative error it accumulates, docs/design.md
    §6); the final error along ``u`` when the log has truth attitude.
    """
    kf = result.keyframes
    lat = log.sensors.latitude_deg * DEG
    ends = [0, -1]  # R P R^T at these two only, not at every keyframe (docs/design.md §9)
    sigma = (
        earth_axis_sigma_rad(kf.R_nb[ends], kf.P_att_rad2[ends], lat) / DEG if len(kf.t_s) else None
    )
    error = None
    last = list(attitude_pair_chunks(result, log, last_only=True))
    if last:
        _, R_est, R_true = last[0]
        error = json_float(earth_axis_n(lat) @ attitude_error_n(R_est[-1], R_true[-1]) / DEG)
    return {
        "name": UNOBSERVABLE_DIRECTION,
        "axis_n": _vec(earth_axis_n(lat)),
        "sigma_deg": {
            "initial": None if sigma is None else json_float(sigma[0]),
            "final": None if sigma is None else json_float(sigma[-1]),
        },
        "error_final_deg": error,
        "note": UNOBSERVABLE_NOTE,
    }


def true_drift_radps(log: Log, t_s: float) -> np.ndarray | None:
    """True primary drift at ``t_s`` (rad/s, (3,)): the time-varying truth stream when the
    log has one (``Truth.b_g_radps``, linear interpolation between the two samples around
    ``t_s``, the only ones read: the pages of a long log's file-backed truth are dropped
    after, docs/design.md §9), else the constant drift of the ``diacube.truth`` record, else
    None."""
    truth = log.truth
    if truth is None:
        return None
    if truth.b_g_radps is not None and len(truth.t_s):
        i = int(np.searchsorted(truth.t_s, t_s, side="right"))
        lo, hi = max(i - 1, 0), min(i + 1, len(truth.t_s))
        t, b = truth.t_s[lo:hi], truth.b_g_radps[lo:hi]
        drift = np.array([np.interp(t_s, t, b[:, k]) for k in range(3)])
        for array in (truth.t_s, truth.b_g_radps):
            evict(array)
        return drift
    if truth.errors is not None:
        return truth.errors.drift_dph * DPH
    return None


def _term(estimate, variance, truth, unit: float) -> dict:
    """``{estimate, sigma, truth}`` in user units: values divided by ``unit``; the truth is
    None when it is not given (None, or NaN throughout: unknown, never 0)."""
    estimate = np.asarray(estimate, dtype=float) / unit
    sigma = np.sqrt(np.maximum(np.asarray(variance, dtype=float), 0.0)) / unit
    scalar = estimate.ndim == 0
    pack = json_float if scalar else _vec
    return {
        "estimate": pack(estimate),
        "sigma": pack(sigma),
        "truth": None
        if truth is None or not np.isfinite(truth).any()
        else pack(np.asarray(truth, dtype=float) / unit),
    }


def _misalignment_term(kf: KeyframeStates, errors: SensorErrors | None) -> dict:
    """``{estimate, sigma, truth}`` of the 3x3 misalignment ``M``, urad, row-major nested
    lists; estimate and sigma None when the estimator does not estimate it."""
    M, S = kf.misalignment_matrix_rad(), kf.misalignment_sigma_rad()

    def rows(A, unit=1.0):
        return None if A is None else [_vec(row) for row in np.asarray(A) / unit]

    return {
        "estimate": rows(M, URAD),
        "sigma": rows(S, URAD),
        "truth": None if errors is None else rows(errors.misalignment_urad),
    }


def _optional_term(value_s, var_s2, truth_ms: float | None) -> dict:
    """``{estimate, sigma, truth}`` in ms of a time offset at the last keyframe; estimate and
    sigma None when not estimated."""
    if value_s is None:
        return {"estimate": None, "sigma": None, "truth": _opt_num(truth_ms)}
    term = _term(value_s[-1], var_s2[-1], None if truth_ms is None else truth_ms * MS, MS)
    return term


def _opt_num(value: float | None) -> float | None:
    return None if value is None else json_float(value)


def summarize(
    result: EstimationResult,
    log: Log,
    log_path: str,
    *,
    rotations: RelativeRotations | None = None,
    diagnostics: DiagnosticsConfig | None = None,
) -> dict:
    """The summary record of one estimation run (keys: docs/summary_json.md).

    Sensor-error terms are the final keyframe's estimates with 1-sigma from the diagonal
    of its marginal covariance; truth from the log's ``diacube.truth`` record (None
    without it). ``realtime_factor = duration_s / runtime_s`` (how many times faster than
    real time; None when the runtime is zero).

    ``diagnostics`` holds the tests of :func:`diacube.diagnostics.diagnose` (residual
    families, prior conflicts, range) and their findings, one line each.

    Args:
        result: the estimator's result.
        log: the log it ran on.
        log_path: the log's path as given by the user.
        rotations: the camera measurements the estimator got (for the epsilon residuals).
        diagnostics: the diagnostics thresholds (default
            :class:`~diacube.diagnostics.DiagnosticsConfig`).

    Returns:
        A JSON-serialisable dict.
    """
    from diacube.graph.batch import release_freed_memory

    kf = result.keyframes
    errors = log.truth.errors if log.truth is not None else None
    duration_s = float(log.duration_s)
    runtime_s = float(result.runtime_s)

    attitude, relative = attitude_summary(result, log)

    last = -1
    report = diagnose(result, log, rotations, diagnostics, drop_pages=evict).to_dict()
    drop_full_rate_pages(result, log)
    release_freed_memory()  # the diagnostics' blocks, freed among live objects
    skips = [f"{where}: skipped {n} samples" for where, n in log.skipped.items() if n]
    warnings = list(dict.fromkeys([*log.warnings, *result.warnings, *skips]))
    summary = {
        "estimator": result.estimator,
        "log": str(log_path),
        "duration_s": json_float(duration_s),
        "runtime_s": json_float(runtime_s),
        "realtime_factor": json_float(duration_s / runtime_s) if runtime_s > 0 else None,
        "attitude_error_deg": attitude,
        "relative_attitude_error_deg": relative,
        "unobservable_direction": unobservable_direction(result, log),
        "scale_factor_ppm": _term(
            kf.s[last],
            np.diag(kf.P_s[last]),
            None if errors is None else errors.scale_factor_ppm * PPM,
            PPM,
        ),
        "drift_dph": _term(
            kf.b_g_radps[last], np.diag(kf.P_bg[last]), true_drift_radps(log, kf.t_s[last]), DPH
        ),
        "secondary": {
            "scale_factor_ppm": _term(
                kf.s_h[last],
                kf.var_s_h[last],
                None if errors is None else errors.secondary_scale_factor_ppm * PPM,
                PPM,
            ),
            "drift_dph": _term(
                kf.b_h_radps[last],
                kf.var_b_h[last],
                None if errors is None else errors.secondary_drift_dph * DPH,
                DPH,
            ),
        },
        "focal_error_ppm": _term(
            kf.f_e[last],
            kf.var_f_e[last],
            None if errors is None else errors.focal_error_ppm * PPM,
            PPM,
        ),
        "misalignment_urad": _misalignment_term(kf, errors),
        "camera_time_offset_ms": _optional_term(
            kf.tau_c_s, kf.var_tau_c, None if errors is None else errors.camera_time_offset_ms
        ),
        "secondary_time_offset_ms": _optional_term(
            kf.tau_h_s, kf.var_tau_h, None if errors is None else errors.secondary_time_offset_ms
        ),
        "camera": {
            "measurements": int(result.camera.measurements),
            "accepted": int(result.camera.accepted),
            "rejected": int(result.camera.rejected),
            "rejected_by_reason": {k: int(v) for k, v in result.camera.rejected_by_reason.items()},
        },
        "unobservable": list(result.unobservable),
        "warnings": warnings,
        "diagnostics": report,
    }
    evict_fields(kf)  # a long log's keyframe states are views of file-backed arrays
    if log.truth is not None:
        evict_fields(log.truth)
    return summary


def drop_full_rate_pages(result: EstimationResult, log: Log) -> None:
    """Drop the resident pages of the full-rate arrays (the result's outputs, the log's gyro
    streams) that a long log keeps in unlinked files (:func:`diacube.logs.spill.evict`;
    nothing for arrays in memory): what one pass over them touched does not stay in memory
    during the next (docs/design.md §9)."""
    arrays = [
        result.t_gyro_s,
        result.omega_corrected_b_radps,
        result.omega_fused_b_radps,
        result.R_nb_gyro,
    ]
    for stream in (log.primary, log.secondary):
        if stream is not None:
            arrays += [stream.t_s, getattr(stream, "omega_b_radps", None)]
            arrays.append(getattr(stream, "omega_h_radps", None))
    for array in arrays:
        if array is not None:
            evict(array)


def term_error(term: dict) -> list[float | None] | float | None:
    """``estimate - truth`` of a summary term (same units), None where truth is missing."""
    est, truth = term["estimate"], term["truth"]
    if truth is None:
        return None
    if isinstance(est, list):
        return [None if e is None or t is None else e - t for e, t in zip(est, truth, strict=True)]
    return None if est is None or truth is None else est - truth


def write_summary_json(path: str | Path, summary: dict | Sequence[dict]) -> None:
    """Write a summary (or a list of them) as JSON, atomically (no partial file on failure)."""
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None:
        return "-"
    if value == 0 or 1e-3 <= abs(value) < 1e5:
        return f"{value:.{digits}g}" if abs(value) < 10**digits else f"{value:.0f}"
    return f"{value:.{digits - 1}e}"


def _fmt3(values: list[float | None] | None) -> str:
    return "-" if values is None else "/".join(_fmt(v) for v in values)


def summary_table(summary: dict):
    """A rich Table of one summary: each error term with estimate, sigma, truth, error; a
    scale factor outside the model's range (a diagnostics range finding) is marked so, as it
    is not an estimate."""
    from rich.table import Table

    ranged = {f["sensor"] for f in summary["diagnostics"]["findings"] if f["kind"] == "range"}
    out_of_range = {f"scale factor {s.split()[-1]}" for s in ranged if s.startswith("primary")}
    if "secondary gyro" in ranged:
        out_of_range.add("secondary scale factor")

    def estimate_cell(row: str, value) -> str:
        return f"{_fmt(value)} (out of range)" if row in out_of_range else _fmt(value)

    table = Table(
        title=f"{summary['estimator']} on {Path(summary['log']).name}",
        caption=_caption(summary),
        title_justify="left",
        caption_justify="left",
    )
    for name, justify in (
        ("term", "left"),
        ("estimate", "right"),
        ("1 sigma", "right"),
        ("truth", "right"),
        ("error", "right"),
    ):
        table.add_column(name, justify=justify)
    rows = [
        ("scale factor", summary["scale_factor_ppm"], "ppm", ("x", "y", "z")),
        ("drift", summary["drift_dph"], "deg/h", ("x", "y", "z")),
        ("secondary scale factor", summary["secondary"]["scale_factor_ppm"], "ppm", None),
        ("secondary drift", summary["secondary"]["drift_dph"], "deg/h", None),
        ("focal error", summary["focal_error_ppm"], "ppm", None),
        ("camera time offset", summary["camera_time_offset_ms"], "ms", None),
        ("secondary time offset", summary["secondary_time_offset_ms"], "ms", None),
    ]
    if summary["misalignment_urad"]["estimate"] is not None:
        rows.append(("misalignment", _flat_misalignment(summary), "urad", M_LABELS))
    for label, term, unit, axes in rows:
        err = term_error(term)
        if axes is None:
            table.add_row(
                f"{label} ({unit})",
                estimate_cell(label, term["estimate"]),
                _fmt(term["sigma"]),
                _fmt(term["truth"]),
                _fmt(err),
            )
            continue
        for i, axis in enumerate(axes):
            table.add_row(
                f"{label} {axis} ({unit})",
                estimate_cell(f"{label} {axis}", term["estimate"][i]),
                _fmt(term["sigma"][i]),
                "-" if term["truth"] is None else _fmt(term["truth"][i]),
                "-" if err is None else _fmt(err[i]),
            )
    table.add_section()
    att = summary["attitude_error_deg"]
    if att is not None:
        for axis in (*AXES_NED, "angle"):
            table.add_row(
                f"attitude error {axis} (deg) rms / max / final", "", "", "", _stats_cell(att[axis])
            )
        rel = summary["relative_attitude_error_deg"]["angle"]
        table.add_row("attitude error since start, angle (deg)", "", "", "", _stats_cell(rel))
    u = summary["unobservable_direction"]
    table.add_row(
        "about the Earth's spin axis (deg): sigma initial / final",
        "",
        f"{_fmt(u['sigma_deg']['initial'])} / {_fmt(u['sigma_deg']['final'])}",
        "",
        _fmt(u["error_final_deg"]),
    )
    return table


def _stats_cell(stats: dict) -> str:
    return f"{_fmt(stats['rms'])} / {_fmt(stats['max'])} / {_fmt(stats['final'])}"


M_LABELS = ("xy", "xz", "yx", "yz", "zx", "zy")
"""Off-diagonal entries of M in table rows."""


def _flat_misalignment(summary: dict) -> dict:
    """The misalignment term with its six off-diagonal entries as flat lists."""
    term = summary["misalignment_urad"]
    pick = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    return {
        k: None if term[k] is None else [term[k][r][c] for r, c in pick]
        for k in ("estimate", "sigma", "truth")
    }


def _caption(summary: dict) -> str:
    cam = summary["camera"]
    rtf = summary["realtime_factor"]
    parts = [
        f"duration {_fmt(summary['duration_s'], 4)} s",
        f"runtime {_fmt(summary['runtime_s'])} s",
        f"{_fmt(rtf)}x real time" if rtf is not None else "",
        f"camera {cam['accepted']}/{cam['measurements']} accepted",
    ]
    return ", ".join(p for p in parts if p) + f"\n{_unobservable_sentence(summary)}"


def _unobservable_sentence(summary: dict) -> str:
    """The sentence on what the sensors cannot see, with the estimator's final sigma."""
    u = summary["unobservable_direction"]
    sigma = _fmt(u["sigma_deg"]["final"])
    return f"{UNOBSERVABLE_NOTE} (sigma {sigma} deg at the end)."


COMPARISON_COLUMNS = (
    "estimator",
    "att angle rms / max (deg)",
    "att since start rms (deg)",
    "earth-axis sigma (deg)",
    "scale-factor err x/y/z (ppm)",
    "drift err x/y/z (deg/h)",
    "runtime (s)",
    "x real time",
)
"""Columns of :func:`comparison_rows` (errors vs truth; estimates +- sigma without truth)."""


def comparison_rows(summaries: Sequence[dict]) -> list[tuple[str, ...]]:
    """One row of formatted cells per summary, in :data:`COMPARISON_COLUMNS` order.

    With truth the sensor cells are ``estimate - truth``; without truth they are the
    estimates, and the attitude cells are '-'.
    """
    rows = []
    for s in summaries:
        att = s["attitude_error_deg"]
        if att is None:
            angle = since_start = "-"
        else:
            angle = f"{_fmt(att['angle']['rms'])} / {_fmt(att['angle']['max'])}"
            since_start = _fmt(s["relative_attitude_error_deg"]["angle"]["rms"])
        earth_sigma = _fmt(s["unobservable_direction"]["sigma_deg"]["final"])
        sf, drift = s["scale_factor_ppm"], s["drift_dph"]
        sf_err, drift_err = term_error(sf), term_error(drift)
        rows.append(
            (
                s["estimator"],
                angle,
                since_start,
                earth_sigma,
                _fmt3(sf["estimate"] if sf_err is None else sf_err),
                _fmt3(drift["estimate"] if drift_err is None else drift_err),
                _fmt(s["runtime_s"]),
                _fmt(s["realtime_factor"]),
            )
        )
    return rows


def comparison_table(summaries: Sequence[dict], title: str = ""):
    """A rich Table comparing several summaries of the same log (:func:`comparison_rows`)."""
    from rich.table import Table

    has_truth = any(s["scale_factor_ppm"]["truth"] is not None for s in summaries)
    table = Table(
        title=title or None,
        title_justify="left",
        caption=("" if has_truth else "no truth in the log: sensor cells are estimates\n")
        + f"{UNOBSERVABLE_NOTE}: earth-axis sigma is each "
        "estimator's final sigma about that axis.",
        caption_justify="left",
    )
    for i, name in enumerate(COMPARISON_COLUMNS):
        if not has_truth and i in (4, 5):
            name = name.replace(" err ", " est ")
        table.add_column(name, justify="left" if i == 0 else "right")
    for row in comparison_rows(summaries):
        table.add_row(*row)
    return table
