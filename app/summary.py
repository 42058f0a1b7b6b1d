"""Run summary: the stable JSON record of one estimation and its terminal tables.

:func:`summarize` turns an :class:`~diacube.results.EstimationResult` into the dict whose
keys are documented in ``docs/summary_json.md``. Values are
in user units (deg, deg/h, ppm); sensor errors follow the correction convention of
:mod:`diacube.sensors` (docs/design.md §2, patent eq. 2); the error of an estimate is
``estimate - truth``. Attitude errors are ``ypr(R_nb_est) - ypr(R_nb_true)`` over the
primary sample times (:func:`diacube.frames.attitude_error_ypr`).
"""

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from diacube.atomic import atomic_path
from diacube.frames import attitude_error_ypr, rotation_interpolator
from diacube.results import EstimationResult, KeyframeStates
from diacube.sensors import SensorErrors
from diacube.streams import Log
from diacube.units import DEG, DPH, PPM

URAD = 1e-6
"""1 urad in rad."""
MS = 1e-3
"""1 ms in s."""

AXES_YPR = ("heading", "pitch", "roll")
"""Attitude error axes, in the order of :func:`diacube.frames.ypr_from_matrix`."""

SAME_TIME_TOL_S = 1e-6
"""Truth stamps within this of the gyro stamps are taken as the same instants."""


def attitude_error_rad(result: EstimationResult, log: Log) -> tuple[np.ndarray, np.ndarray] | None:
    """Heading/pitch/roll error of ``result.R_nb_gyro`` against the log's truth attitude.

    ``err(t) = ypr(R_nb_est(t)) - ypr(R_nb_true(t))`` wrapped to (-pi, pi], at the primary
    sample times. Simulated logs sample truth at those times; otherwise (imported ground
    truth) the truth is interpolated (slerp) and only gyro times inside the truth span
    are compared.

    Args:
        result: an estimation result (``t_gyro_s`` (N,), ``R_nb_gyro`` (N, 3, 3)).
        log: the log it was estimated from.

    Returns:
        ``(t_s, err_rad)`` with shapes (M,), (M, 3), or None when the log has no truth
        attitude or no gyro time falls inside it.
    """
    truth = log.truth
    t_s = np.asarray(result.t_gyro_s, dtype=float)
    if truth is None or len(truth.t_s) == 0 or len(t_s) == 0:
        return None
    R_est = np.asarray(result.R_nb_gyro, dtype=float)
    if len(truth.t_s) == len(t_s) and np.allclose(truth.t_s, t_s, rtol=0, atol=SAME_TIME_TOL_S):
        R_true = truth.R_nb
    else:
        inside = (t_s >= truth.t_s[0]) & (t_s <= truth.t_s[-1])
        if len(truth.t_s) < 2 or not inside.any():
            return None
        t_s, R_est = t_s[inside], R_est[inside]
        R_true = rotation_interpolator(truth.t_s, truth.R_nb)(t_s)
    return t_s, attitude_error_ypr(R_est, R_true)


def true_drift_radps(log: Log, t_s: float) -> np.ndarray | None:
    """True primary drift at ``t_s`` (rad/s, (3,)): the time-varying truth stream when the
    log has one (``Truth.b_g_radps``, linear interpolation), else the constant drift of
    the ``diacube.truth`` record, else None."""
    truth = log.truth
    if truth is None:
        return None
    if truth.b_g_radps is not None and len(truth.t_s):
        return np.array([np.interp(t_s, truth.t_s, truth.b_g_radps[:, i]) for i in range(3)])
    if truth.errors is not None:
        return truth.errors.drift_dph * DPH
    return None


def _num(value: float) -> float | None:
    """A JSON-safe float: None for NaN or infinity."""
    value = float(value)
    return value if math.isfinite(value) else None


def _vec(values: np.ndarray) -> list[float | None]:
    return [_num(v) for v in np.asarray(values, dtype=float).ravel()]


def _term(estimate, variance, truth, unit: float) -> dict:
    """``{estimate, sigma, truth}`` in user units: values divided by ``unit``."""
    estimate = np.asarray(estimate, dtype=float) / unit
    sigma = np.sqrt(np.maximum(np.asarray(variance, dtype=float), 0.0)) / unit
    scalar = estimate.ndim == 0
    pack = _num if scalar else _vec
    return {
        "estimate": pack(estimate),
        "sigma": pack(sigma),
        "truth": None if truth is None else pack(np.asarray(truth, dtype=float) / unit),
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
    return None if value is None else _num(value)


def summarize(result: EstimationResult, log: Log, log_path: str) -> dict:
    """The summary record of one estimation run (keys: docs/summary_json.md).

    Sensor-error terms are the final keyframe's estimates with 1-sigma from the diagonal
    of its marginal covariance; truth from the log's ``diacube.truth`` record (None
    without it). ``realtime_factor = duration_s / runtime_s`` (how many times faster than
    real time; None when the runtime is zero).

    Args:
        result: the estimator's result.
        log: the log it ran on.
        log_path: the log's path as given by the user.

    Returns:
        A JSON-serialisable dict.
    """
    kf = result.keyframes
    errors = log.truth.errors if log.truth is not None else None
    duration_s = float(log.duration_s)
    runtime_s = float(result.runtime_s)

    attitude = None
    att = attitude_error_rad(result, log)
    if att is not None:
        err_deg = att[1] / DEG
        attitude = {
            axis: {
                "rms": _num(np.sqrt(np.mean(err_deg[:, i] ** 2))),
                "max": _num(np.max(np.abs(err_deg[:, i]))),
                "final": _num(err_deg[-1, i]),
            }
            for i, axis in enumerate(AXES_YPR)
        }

    last = -1
    skips = [f"{where}: skipped {n} samples" for where, n in log.skipped.items() if n]
    warnings = list(dict.fromkeys([*log.warnings, *result.warnings, *skips]))
    return {
        "estimator": result.estimator,
        "log": str(log_path),
        "duration_s": _num(duration_s),
        "runtime_s": _num(runtime_s),
        "realtime_factor": _num(duration_s / runtime_s) if runtime_s > 0 else None,
        "attitude_error_deg": attitude,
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
    }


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
    """A rich Table of one summary: each error term with estimate, sigma, truth, error."""
    from rich.table import Table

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
                _fmt(term["estimate"]),
                _fmt(term["sigma"]),
                _fmt(term["truth"]),
                _fmt(err),
            )
            continue
        for i, axis in enumerate(axes):
            table.add_row(
                f"{label} {axis} ({unit})",
                _fmt(term["estimate"][i]),
                _fmt(term["sigma"][i]),
                "-" if term["truth"] is None else _fmt(term["truth"][i]),
                "-" if err is None else _fmt(err[i]),
            )
    att = summary["attitude_error_deg"]
    if att is not None:
        table.add_section()
        for axis in AXES_YPR:
            e = att[axis]
            table.add_row(
                f"{axis} error (deg) rms / max / final",
                "",
                "",
                "",
                f"{_fmt(e['rms'])} / {_fmt(e['max'])} / {_fmt(e['final'])}",
            )
    return table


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
    return ", ".join(p for p in parts if p)


COMPARISON_COLUMNS = (
    "estimator",
    "att rms h/p/r (deg)",
    "att max h/p/r (deg)",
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
            rms = peak = "-"
        else:
            rms = _fmt3([att[a]["rms"] for a in AXES_YPR])
            peak = _fmt3([att[a]["max"] for a in AXES_YPR])
        sf, drift = s["scale_factor_ppm"], s["drift_dph"]
        sf_err, drift_err = term_error(sf), term_error(drift)
        rows.append(
            (
                s["estimator"],
                rms,
                peak,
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
        caption=None if has_truth else "no truth in the log: sensor cells are estimates",
        caption_justify="left",
    )
    for i, name in enumerate(COMPARISON_COLUMNS):
        if not has_truth and i in (3, 4):
            name = name.replace(" err ", " est ")
        table.add_column(name, justify="left" if i == 0 else "right")
    for row in comparison_rows(summaries):
        table.add_row(*row)
    return table
