"""Comparison report: PNG plots (matplotlib, Agg) and a ``report.md`` that embeds them.

Plots (each estimator keeps one colour in every figure, :mod:`diacube.app.palette`;
legends sit beside or below the panels, never on the data):

- ``attitude_error.png``: NED attitude error ``Log(R_est R_true^T)`` per component vs time,
  log scale, with 3 sigma of the keyframe covariance dashed (docs/design.md §6);
- ``relative_attitude_error.png``: the angle of the error relative to the start;
- ``attitude_nees.png``: attitude NEES at the keyframes with its chi-square interval;
- ``sensor_errors.png``: scale-factor, drift, secondary and focal-error estimates vs
  truth with +-3 sigma lines (an estimator whose 3 sigma is off scale is named in the title);
- ``calibration.png`` (when estimated): camera / secondary time offsets and misalignment;
- ``camera_confidence.png``: the frontend's confidence index over time, accepted (green) and
  rejected (never green) measurements, and the confidence components.
"""

import textwrap
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from diacube.app.palette import estimator_color
from diacube.app.summary import (
    COMPARISON_COLUMNS,
    SAME_TIME_TOL_S,
    UNOBSERVABLE_NOTE,
    comparison_rows,
)
from diacube.frames import rotation_interpolator
from diacube.metrics import (
    attitude_error_n,
    average_nees_interval,
    ned_covariance_rad2,
    nees,
    relative_attitude_error,
)
from diacube.relative_rotations import RelativeRotations
from diacube.results import MISALIGNMENT_INDEX, EstimationResult
from diacube.streams import Log
from diacube.units import DEG, DPH, PPM

BAND_SIGMA = 3.0
"""Half-width of the uncertainty bands, in sigma."""

MAX_PLOT_POINTS = 2000
"""Gyro-rate curves are decimated to at most this many points per line."""

SETTLE_FRACTION = 0.1
"""Sensor panels scale their y axis on the estimates after this fraction of the log (the
first seconds of a filter are transients)."""

FLOOR_DEG = 1e-6
"""Attitude errors and sigmas below this are drawn at it (log axes)."""
NEES_FLOOR = 1e-4
"""NEES values below this are drawn at it (log axis)."""
AXES_NED = ("north", "east", "down")
"""Components of the NED attitude error."""
LEGEND_RIGHT = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8, "frameon": False}
"""Legends beside the panel, off the data."""
REJECTED_COLORS = ("#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#000000", "#7f7f7f")
"""Markers of rejected camera measurements: reds, oranges, purples, greys, never green
(accepted ones are green)."""

ATTITUDE_PNG = "attitude_error.png"
RELATIVE_PNG = "relative_attitude_error.png"
NEES_PNG = "attitude_nees.png"
SENSORS_PNG = "sensor_errors.png"
CALIBRATION_PNG = "calibration.png"
CAMERA_PNG = "camera_confidence.png"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure(
    nrows: int,
    ncols: int,
    *,
    width_in: float,
    row_in: float,
    top_in: float,
    bottom_in: float,
    left_in: float = 0.9,
    right_in: float = 0.3,
    hspace: float = 0.35,
    wspace: float = 0.22,
):
    """A figure of ``nrows x ncols`` axes (sharex, squeezed never) with margins in inches.

    A fixed layout: matplotlib's constrained layout took seconds per figure of 27 panels.
    """
    plt = _pyplot()
    height_in = top_in + bottom_in + nrows * row_in
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(width_in, height_in), sharex=True, squeeze=False
    )
    fig.subplots_adjust(
        left=left_in / width_in,
        right=1.0 - right_in / width_in,
        top=1.0 - top_in / height_in,
        bottom=bottom_in / height_in,
        hspace=hspace,
        wspace=wspace,
    )
    return fig, axes


def _decimate(n: int) -> slice:
    return slice(None, None, max(1, int(np.ceil(n / MAX_PLOT_POINTS))))


def _t0(log: Log, results: Sequence[EstimationResult]) -> float:
    for stream in (log.primary, log.truth):
        if stream is not None and len(stream.t_s):
            return float(stream.t_s[0])
    return float(results[0].t_gyro_s[0]) if len(results[0].t_gyro_s) else 0.0


def _truth_attitude(log: Log, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(mask, R_true)``: which of the times ``t_s`` the truth covers and the truth attitude
    there (the truth samples themselves when the stamps match, else slerp); None without
    truth."""
    truth = log.truth
    t_s = np.asarray(t_s, dtype=float)
    if truth is None or len(truth.t_s) < 2 or len(t_s) == 0:
        return None
    if len(truth.t_s) == len(t_s) and np.allclose(truth.t_s, t_s, rtol=0, atol=SAME_TIME_TOL_S):
        return np.ones(len(t_s), dtype=bool), truth.R_nb
    inside = (t_s >= truth.t_s[0]) & (t_s <= truth.t_s[-1])
    if not inside.any():
        return None
    return inside, rotation_interpolator(truth.t_s, truth.R_nb)(t_s[inside])


def _ned_errors(result: EstimationResult, log: Log):
    """Full-rate NED error ``(t_s, e_n)`` and keyframe ``(t_kf, e_n, sigma_n)`` (rad), or None.

    ``e_n = Log(R_est R_true^T)`` (:func:`diacube.metrics.attitude_error_n`); with
    ``R_true = R_est Exp(dtheta_b)`` it is ``-R_est dtheta_b``, so its covariance is
    ``R_est P_att R_est^T`` (diacube.results).
    """
    full = _truth_attitude(log, result.t_gyro_s)
    kf = result.keyframes
    at_kf = _truth_attitude(log, kf.t_s)
    if full is None or at_kf is None:
        return None
    mask, R_true = full
    e_full = attitude_error_n(result.R_nb_gyro[mask], R_true)
    k_mask, R_true_kf = at_kf
    R_kf = kf.R_nb[k_mask]
    P_n = ned_covariance_rad2(R_kf, kf.P_att_rad2[k_mask])
    e_kf = attitude_error_n(R_kf, R_true_kf)
    return (result.t_gyro_s[mask], e_full), (kf.t_s[k_mask], e_kf, P_n)


def _log_axis(ax) -> None:
    """Log y axis with plain-number tick labels (0.5, 1, 2, not 5e-1) on every tick."""
    from matplotlib.ticker import FuncFormatter, LogLocator

    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.grid(True, which="both", alpha=0.25)


def _legend_outside(fig, handles, labels, top_in: float) -> None:
    """A figure legend in the top margin, above every panel."""
    fig.legend(
        handles,
        labels,
        loc="upper right",
        bbox_to_anchor=(1.0, 1.0 - 0.05 / fig.get_figheight()),
        ncols=min(len(labels), 5),
        fontsize=9,
        frameon=False,
    )


def plot_attitude_errors(results: Sequence[EstimationResult], log: Log, path: str | Path) -> bool:
    """Attitude error in NED vs time on a log scale: one row per estimator, columns north,
    east, down.

    Each panel shows ``|e_n|`` per component (deg, :func:`_ned_errors`) at every primary
    sample and, dashed, 3 sigma of that component from the keyframe covariance: a log axis
    keeps both readable when the covariance is far wider than the error (no band covering
    the panel). Rotation about the Earth's spin axis is observable only through the
    initial-attitude prior: the north and down components carry it.

    Returns:
        False (and no file) when the log has no truth attitude.
    """
    errors = [_ned_errors(r, log) for r in results]
    if all(e is None for e in errors):
        return False
    plt = _pyplot()
    t0 = _t0(log, results)
    fig, axes = _figure(
        len(results), 3, width_in=13.0, row_in=1.9, top_in=0.95, bottom_in=0.55, left_in=1.0
    )
    for row, (result, err) in enumerate(zip(results, errors, strict=True)):
        color = estimator_color(result.estimator)
        for col, axis in enumerate(AXES_NED):
            ax = axes[row, col]
            if err is not None:
                (t_s, e_n), (t_kf, _, P_n) = err
                e_deg = np.abs(e_n[:, col]) / DEG
                d = _decimate(len(t_s))
                ax.plot(t_s[d] - t0, np.maximum(e_deg[d], FLOOR_DEG), color=color, linewidth=1.0)
                sig = BAND_SIGMA * np.sqrt(np.maximum(P_n[:, col, col], 0.0)) / DEG
                dk = _decimate(len(t_kf))
                ax.plot(t_kf[dk] - t0, np.maximum(sig[dk], FLOOR_DEG), color=color,
                        linestyle="--", linewidth=1.0)  # fmt: skip
                rms = float(np.sqrt(np.mean(e_deg**2)))
                ax.set_title(f"{axis}: rms {rms:.3g} deg", fontsize=9)
            _log_axis(ax)
            if col == 0:
                ax.set_ylabel(result.estimator, fontsize=10, fontweight="bold", color=color)
            if row == len(results) - 1:
                ax.set_xlabel("time since log start (s)")
    style = [
        plt.Line2D([], [], color="0.2", linewidth=1.0),
        plt.Line2D([], [], color="0.2", linestyle="--", linewidth=1.0),
    ]
    _legend_outside(fig, style, ["|error| (deg)", f"{BAND_SIGMA:g} sigma (deg)"], 0.95)
    fig.suptitle(
        "Attitude error Log(R_est R_true^T) in NED, log scale (about the Earth's axis: prior only)",
        x=0.02,
        ha="left",
        y=1.0 - 0.15 / fig.get_figheight(),
        va="top",
        fontsize=11,
    )
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def plot_relative_attitude_error(
    results: Sequence[EstimationResult], log: Log, path: str | Path
) -> bool:
    """Angle of the attitude error relative to the start (the maintenance figure,
    :func:`diacube.metrics.relative_attitude_error`), deg, every estimator in one panel.

    Returns:
        False (and no file) when the log has no truth attitude.
    """
    curves = []
    for result in results:
        truth = _truth_attitude(log, result.t_gyro_s)
        if truth is None:
            continue
        mask, R_true = truth
        rel = relative_attitude_error(result.R_nb_gyro[mask], R_true)
        curves.append((result.estimator, result.t_gyro_s[mask], np.linalg.norm(rel, axis=1)))
    if not curves:
        return False
    plt = _pyplot()
    t0 = _t0(log, results)
    fig, axes = _figure(1, 1, width_in=11.0, row_in=3.6, top_in=0.8, bottom_in=0.6,
                        right_in=3.0)  # fmt: skip
    ax = axes[0, 0]
    for name, t_s, angle in curves:
        d = _decimate(len(t_s))
        ax.plot(t_s[d] - t0, angle[d] / DEG, color=estimator_color(name), linewidth=1.2,
                label=f"{name} (final {angle[-1] / DEG:.3g} deg)")  # fmt: skip
    ax.set_xlabel("time since log start (s)")
    ax.set_ylabel("angle (deg)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9, frameon=False)
    ax.set_title(
        "Attitude error relative to the start: |Log((R_true0^T R_true)^T (R_est0^T R_est))|",
        fontsize=10,
    )
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def plot_attitude_nees(results: Sequence[EstimationResult], log: Log, path: str | Path) -> bool:
    """Attitude NEES ``e^T P^-1 e`` (3 dof) at the keyframes, every estimator in one panel
    (log scale), with the two-sided 95 % interval of one trial (chi-square, 3 dof,
    :func:`diacube.metrics.average_nees_interval`) as dashed lines. The legend gives each
    estimator's time-average NEES and the fraction of keyframes inside the interval; the
    keyframes of one log are correlated, so that average is a diagnostic, not a test.

    Returns:
        False (and no file) when the log has no truth attitude.
    """
    curves = []
    for result in results:
        err = _ned_errors(result, log)
        if err is None:
            continue
        t_kf, e_kf, P_n = err[1]
        ok = np.linalg.det(P_n) > 0.0
        if ok.any():
            curves.append((result.estimator, t_kf[ok], nees(e_kf[ok], P_n[ok])))
    if not curves:
        return False
    lo, hi = average_nees_interval(1, 3)
    plt = _pyplot()
    t0 = _t0(log, results)
    fig, axes = _figure(1, 1, width_in=11.0, row_in=3.6, top_in=0.8, bottom_in=0.6,
                        right_in=3.4)  # fmt: skip
    ax = axes[0, 0]
    for name, t_s, values in curves:
        inside = float(np.mean((values >= lo) & (values <= hi)))
        d = _decimate(len(t_s))
        ax.plot(t_s[d] - t0, np.maximum(values[d], NEES_FLOOR), color=estimator_color(name),
                linewidth=1.0,
                label=f"{name}: mean {np.mean(values):.3g}, {100 * inside:.0f}% in")  # fmt: skip
    for bound in (lo, hi):
        ax.axhline(bound, color="black", linestyle="--", linewidth=1.0)
    ax.plot([], [], color="black", linestyle="--", label=f"95% interval [{lo:.2g}, {hi:.3g}]")
    _log_axis(ax)
    ax.set_xlabel("time since log start (s)")
    ax.set_ylabel("NEES (3 dof)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9, frameon=False)
    ax.set_title("Attitude NEES at the keyframes (a consistent estimator stays inside)",
                 fontsize=10)  # fmt: skip
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _sensor_terms(log: Log) -> list[tuple[str, str, float, object, object]]:
    """(title, unit, unit factor, estimate getter, truth) per panel; the truth is None, a
    constant, or a ``(t_s, values)`` curve (time-varying true drift), in display units."""
    e = log.truth.errors if log.truth is not None else None
    terms = []
    for i, axis in enumerate("xyz"):
        terms.append(
            (
                f"scale factor {axis}",
                "ppm",
                PPM,
                lambda kf, i=i: (kf.s[:, i], kf.P_s[:, i, i]),
                None if e is None else e.scale_factor_ppm[i],
            )
        )
    truth = log.truth
    for i, axis in enumerate("xyz"):
        if truth is not None and truth.b_g_radps is not None:
            drift = (truth.t_s, truth.b_g_radps[:, i] / DPH)
        else:
            drift = None if e is None else e.drift_dph[i]
        terms.append(
            (
                f"drift {axis}",
                "deg/h",
                DPH,
                lambda kf, i=i: (kf.b_g_radps[:, i], kf.P_bg[:, i, i]),
                drift,
            )
        )
    terms += [
        (
            "secondary scale factor",
            "ppm",
            PPM,
            lambda kf: (kf.s_h, kf.var_s_h),
            None if e is None else e.secondary_scale_factor_ppm,
        ),
        (
            "secondary drift",
            "deg/h",
            DPH,
            lambda kf: (kf.b_h_radps, kf.var_b_h),
            None if e is None else e.secondary_drift_dph,
        ),
        (
            "focal error",
            "ppm",
            PPM,
            lambda kf: (kf.f_e, kf.var_f_e),
            None if e is None else e.focal_error_ppm,
        ),
    ]
    return terms


def plot_sensor_errors(results: Sequence[EstimationResult], log: Log, path: str | Path) -> None:
    """Sensor-error estimates at the keyframes vs truth, one panel per error term.

    Rows: primary scale factors (ppm), primary drifts (deg/h), then secondary scale
    factor, secondary drift and focal error. Each estimator is a line in its own colour
    (:mod:`diacube.app.palette`) with its +-3 sigma as thin dotted lines; the truth is a
    dashed black line. The y range covers the estimates and the truth: an estimator whose
    3 sigma is off that scale (one that keeps its prior) is named in the panel title with
    its 3 sigma, nothing is drawn over the data.
    """
    _plot_terms(results, log, path, _sensor_terms(log), 3,
                "Sensor-error estimates vs truth (dotted: +-3 sigma; dashed black: truth)")  # fmt: skip


def _plot_terms(results, log, path, terms, ncols: int, title: str) -> None:
    plt = _pyplot()
    t0 = _t0(log, results)
    nrows = -(-len(terms) // ncols)
    fig, axes = _figure(
        nrows, ncols, width_in=14.0, row_in=3.1, top_in=0.8, bottom_in=1.1, hspace=0.6
    )
    for ax in axes.ravel()[len(terms) :]:
        ax.set_visible(False)
    drawn: set[str] = set()
    for ax, (name_unit, unit, factor, getter, truth) in zip(axes.ravel(), terms, strict=False):
        curves = []
        for result in results:
            kf = result.keyframes
            got = getter(kf)
            if got is None:
                continue
            est, var = got
            sig = BAND_SIGMA * np.sqrt(np.maximum(var, 0.0)) / factor
            d = _decimate(len(kf.t_s))
            curves.append((result.estimator, kf.t_s[d] - t0, est[d] / factor, sig[d]))
        truth_values = truth[1] if isinstance(truth, tuple) else truth
        values = [_settled(t, est) for _, t, est, _ in curves]
        values += [np.ravel(truth_values)] if truth is not None else []
        if not values:
            ax.set_visible(False)
            continue
        low = min(float(np.min(v)) for v in values)
        high = max(float(np.max(v)) for v in values)
        pad = 0.15 * (high - low) if high > low else max(abs(high), 1.0) * 0.5
        off_scale = []
        for name, t, est, sig in curves:
            color = estimator_color(name)
            if np.median(sig) > 2.0 * (high - low + 2.0 * pad):
                off_scale.append(f"{name} {_short(float(np.median(sig)))}")
            else:
                for sign in (-1.0, 1.0):
                    ax.plot(t, est + sign * sig, color=color, linestyle=":", linewidth=0.8)
            ax.plot(t, est, color=color, linewidth=1.3, label=name)
            drawn.add(name)
        if isinstance(truth, tuple):
            d = _decimate(len(truth[0]))
            ax.plot(truth[0][d] - t0, truth[1][d], "k--", linewidth=1.2, label="truth", zorder=5)
        elif truth is not None:
            ax.axhline(truth, color="black", linestyle="--", linewidth=1.2, label="truth")
        ax.set_ylim(low - pad, high + pad)
        ax.set_title(f"{name_unit} ({unit})", fontsize=10, pad=4 + 10 * _wrap_lines(off_scale))
        if off_scale:
            ax.annotate(
                _wrap("3 sigma off scale: " + ", ".join(off_scale)),
                xy=(0.5, 1.0), xycoords="axes fraction", xytext=(0, 2), textcoords="offset points",
                ha="center", va="bottom", fontsize=7, color="0.3",
            )  # fmt: skip
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time since log start (s)")
    names = [r.estimator for r in results if r.estimator in drawn]
    handles = [plt.Line2D([], [], color=estimator_color(n), linewidth=1.3) for n in names]
    handles.append(plt.Line2D([], [], color="black", linestyle="--", linewidth=1.2))
    fig.legend(handles, [*names, "truth"], loc="lower center", ncols=min(len(names) + 1, 7),
               frameon=False, bbox_to_anchor=(0.5, 0.0))  # fmt: skip
    fig.suptitle(title, fontsize=12)
    fig.savefig(path, dpi=90)
    plt.close(fig)


OFF_SCALE_WIDTH = 60
"""Characters per line of the 'off scale' note above a panel."""


def _wrap(text: str) -> str:
    return textwrap.fill(text, OFF_SCALE_WIDTH)


def _wrap_lines(off_scale: list[str]) -> int:
    if not off_scale:
        return 0
    return _wrap("3 sigma off scale: " + ", ".join(off_scale)).count("\n") + 1


def _calibration_terms(log: Log, results: Sequence[EstimationResult]) -> list:
    """Panels of the time offsets and misalignments that some estimator estimates."""
    e = log.truth.errors if log.truth is not None else None
    terms = []
    for label, value, var, truth in (
        ("camera time offset", "tau_c_s", "var_tau_c", "camera_time_offset_ms"),
        ("secondary time offset", "tau_h_s", "var_tau_h", "secondary_time_offset_ms"),
    ):
        if any(getattr(r.keyframes, value) is not None for r in results):
            terms.append((label, "ms", 1e-3,
                          lambda kf, v=value, w=var: None if getattr(kf, v) is None
                          else (getattr(kf, v), getattr(kf, w)),
                          None if e is None else getattr(e, truth)))  # fmt: skip
    if any(r.keyframes.m_rad is not None for r in results):
        for j, (row, col) in enumerate(MISALIGNMENT_INDEX):
            terms.append((f"misalignment M{row}{col}", "urad", 1e-6,
                          lambda kf, j=j: None if kf.m_rad is None
                          else (kf.m_rad[:, j], kf.P_m[:, j, j]),
                          None if e is None else e.misalignment_urad[row, col]))  # fmt: skip
    return terms


def plot_calibration(results: Sequence[EstimationResult], log: Log, path: str | Path) -> bool:
    """Time offsets (ms) and misalignments (urad) vs truth, like :func:`plot_sensor_errors`;
    False (and no file) when no estimator estimates any of them."""
    terms = _calibration_terms(log, results)
    if not terms:
        return False
    _plot_terms(results, log, path, terms, 3,
                "Time offsets and misalignment vs truth (dotted: +-3 sigma; dashed: truth)")  # fmt: skip
    return True


def _settled(t_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` after the first :data:`SETTLE_FRACTION` of the time span (all if short)."""
    if len(t_s) < 10:
        return values
    late = t_s >= t_s[0] + SETTLE_FRACTION * (t_s[-1] - t_s[0])
    return values[late]


def _short_deg(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g} deg"


def _short(value: float) -> str:
    return f"{value:.2g}"


def _split_components(components: dict[str, np.ndarray]) -> tuple[dict, dict, dict]:
    """(components within [0, 1], pixel-valued ``*_px`` ones, the other ones: counts)."""
    unit, px, other = {}, {}, {}
    for name, values in components.items():
        values = np.asarray(values, dtype=float)
        finite = values[np.isfinite(values)]
        if name.endswith("_px"):
            px[name] = values
        elif finite.size and finite.min() >= 0.0 and finite.max() <= 1.0:
            unit[name] = values
        else:
            other[name] = values
    return unit, px, other


def plot_camera_confidence(rotations: RelativeRotations, t0_s: float, path: str | Path) -> None:
    """The frontend's confidence index per test image, accepted vs rejected (with reasons);
    below, the confidence components in [0, 1]; then the other diagnostics (counts on the
    left axis, pixel values dashed on the right axis)."""
    plt = _pyplot()
    unit, px, other = _split_components(rotations.components)
    nrows = 1 + bool(unit) + bool(px or other)
    fig, axes = _figure(
        nrows, 1, width_in=14.0, row_in=2.8, top_in=0.45, bottom_in=0.6, right_in=3.3
    )
    ax = axes[0, 0]
    t = rotations.t_test_s - t0_s
    acc = np.asarray(rotations.accepted, dtype=bool)
    ax.plot(t, rotations.confidence, color="0.75", linewidth=0.5, zorder=1)
    ax.scatter(t[acc], rotations.confidence[acc], s=8, color="tab:green", label="accepted")
    reasons = np.array([r or "rejected" for r in rotations.reason])
    markers = "xv^s+D*"
    for k, reason in enumerate(sorted(set(reasons[~acc]))):
        sel = ~acc & (reasons == reason)
        ax.scatter(
            t[sel],
            rotations.confidence[sel],
            s=18,
            marker=markers[k % len(markers)],
            color=REJECTED_COLORS[k % len(REJECTED_COLORS)],
            label=f"rejected: {reason} ({int(sel.sum())})",
        )
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("confidence index")
    ax.grid(True, alpha=0.3)
    ax.legend(**LEGEND_RIGHT)
    ax.set_title(
        f"Camera measurements: {int(acc.sum())} accepted, {int((~acc).sum())} rejected "
        f"of {len(rotations)}"
    )
    row = 1
    if unit:
        ax = axes[row, 0]
        for name, values in unit.items():
            ax.plot(t, values, linewidth=1.0, label=name)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("components (0-1)")
        ax.grid(True, alpha=0.3)
        ax.legend(**LEGEND_RIGHT)
        row += 1
    if px or other:
        ax = axes[row, 0]
        handles = []
        for name, values in other.items():
            handles += ax.plot(t, values, linewidth=1.0, label=name)
        ax.set_ylabel("count")
        ax.grid(True, alpha=0.3)
        if px:
            right = ax.twinx()
            colors = plt.get_cmap("Dark2")
            for k, (name, values) in enumerate(px.items()):
                handles += right.plot(
                    t, values, linestyle="--", linewidth=1.0, color=colors(k % 8), label=name
                )
            right.set_ylabel("px")
        ax.legend(handles=handles, **{**LEGEND_RIGHT, "bbox_to_anchor": (1.08, 1.0)})
    axes[-1, 0].set_xlabel("time since log start (s)")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def markdown_table(summaries: Sequence[dict]) -> str:
    """The comparison table (:func:`diacube.app.summary.comparison_rows`) as Markdown."""
    lines = [
        "| " + " | ".join(COMPARISON_COLUMNS) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(COMPARISON_COLUMNS) - 1)) + "|",
    ]
    lines += ["| " + " | ".join(row) + " |" for row in comparison_rows(summaries)]
    return "\n".join(lines)


def diagnostics_markdown(summaries: Sequence[dict]) -> list[str]:
    """The report's Diagnostics section: per estimator, the RMS of each residual family in
    units of its noise, and every finding (:mod:`diacube.diagnostics`)."""
    families = sorted({f for s in summaries for f in s["diagnostics"]["families"]})
    md = [
        "## Diagnostics",
        "",
        (
            "Post-fit residuals per family in units of their declared noise (1 when the data "
            "fit the model; chi-square test overall and per time segment), each estimate "
            "against its prior, and the scale factors against their plausible range."
        ),
        "",
        "| estimator | " + " | ".join(f"{f} rms / noise" for f in families) + " | findings |",
        "|---|" + "---:|" * len(families) + "---:|",
    ]
    for s in summaries:
        d = s["diagnostics"]
        cells = []
        for f in families:
            fam = d["families"].get(f)
            cells.append("-" if fam is None else f"{fam['rms_ratio']:.3g}")
        md.append(f"| {s['estimator']} | " + " | ".join(cells) + f" | {len(d['findings'])} |")
    md.append("")
    lines = [
        f"- **{s['estimator']}** {f['severity']}: {f['line']}"
        for s in summaries
        for f in s["diagnostics"]["findings"]
    ]
    md += (lines or ["No findings: the data agree with the model."]) + [""]
    return md


def write_report(
    out_dir: str | Path,
    log_path: str,
    log: Log,
    results: Sequence[EstimationResult],
    summaries: Sequence[dict],
    rotations: RelativeRotations | None,
) -> list[Path]:
    """Write the plots and ``report.md`` into ``out_dir`` (an existing folder).

    Args:
        out_dir: destination folder (the caller makes the whole folder atomic).
        log_path: the log's path as given by the user.
        log: the log the estimators ran on.
        results, summaries: per estimator, in the same order.
        rotations: the frontend's measurements, or None without camera.

    Returns:
        The files written.
    """
    out_dir = Path(out_dir)
    written = []
    has_att = plot_attitude_errors(results, log, out_dir / ATTITUDE_PNG)
    if has_att:
        written.append(out_dir / ATTITUDE_PNG)
        for name, plot in (
            (RELATIVE_PNG, plot_relative_attitude_error),
            (NEES_PNG, plot_attitude_nees),
        ):
            if plot(results, log, out_dir / name):
                written.append(out_dir / name)
    plot_sensor_errors(results, log, out_dir / SENSORS_PNG)
    written.append(out_dir / SENSORS_PNG)
    if plot_calibration(results, log, out_dir / CALIBRATION_PNG):
        written.append(out_dir / CALIBRATION_PNG)
    if rotations is not None and len(rotations):
        plot_camera_confidence(rotations, _t0(log, results), out_dir / CAMERA_PNG)
        written.append(out_dir / CAMERA_PNG)
    names = {p.name for p in written}

    present = [
        name
        for name, stream in (
            ("primary triad", log.primary),
            ("secondary gyro", log.secondary),
            ("camera", log.camera),
            ("truth", log.truth),
        )
        if stream is not None
    ]
    truth_note = (
        "Errors are `estimate - truth`."
        if log.truth is not None
        else "The log has no truth: sensor cells are estimates, attitude errors are absent."
    )
    md = [
        f"# diacube comparison: `{Path(log_path).name}`",
        "",
        f"- log: `{log_path}` ({log.duration_s:.1f} s; {', '.join(present) or 'no streams'})",
        f"- estimators: {', '.join(r.estimator for r in results)}",
        "",
        "## Summary",
        "",
        truth_note + " Attitude errors are the rotation vector `Log(R_est R_true^T)` in NED "
        "and its angle, deg, and the error of the attitude relative to the start; x real time "
        "is log duration / runtime. Full figures: `summary.json`.",
        "",
        markdown_table(summaries),
        "",
        "## What the sensors cannot see",
        "",
        UNOBSERVABLE_NOTE + " (docs/design.md §6). Final 1-sigma about the Earth's spin axis "
        "per estimator: "
        + ", ".join(
            f"{s['estimator']} {_short_deg(s['unobservable_direction']['sigma_deg']['final'])}"
            for s in summaries
        )
        + ".",
        "",
    ]
    notes = [
        (s["estimator"], kind, line)
        for s in summaries
        for kind, lines in (
            ("unobservable", [", ".join(s["unobservable"])] if s["unobservable"] else []),
            ("warning", s["warnings"]),
        )
        for line in lines
    ]
    if notes:
        md += ["## Notes", ""]
        md += [f"- **{est}** {kind}: {line}" for est, kind, line in notes]
        md.append("")
    md += diagnostics_markdown(summaries)
    if has_att:
        md += [
            "## Attitude error",
            "",
            (
                "The attitude error `Log(R_est R_true^T)` in NED (north, east, down), one row "
                "per estimator, on a log scale: solid `|error|`, dashed 3 sigma of the "
                "estimator's own covariance; a consistent estimator keeps the solid line "
                "below the dashed one. Without accelerometers, rotation about the Earth's "
                "spin axis (in the north-down plane) is observable only through the "
                "initial-attitude prior."
            ),
            "",
            f"![attitude error]({ATTITUDE_PNG})",
            "",
        ]
    if RELATIVE_PNG in names:
        md += [
            "### Relative to the start",
            "",
            (
                "The maintenance figure: the angle of the attitude error relative to the "
                "first sample, which the initial-attitude error does not enter."
            ),
            "",
            f"![relative attitude error]({RELATIVE_PNG})",
            "",
        ]
    if NEES_PNG in names:
        md += [
            "### Consistency",
            "",
            (
                "Attitude NEES `e^T P^-1 e` (3 dof) at the keyframes with the 95 % "
                "chi-square interval of one trial; above it the estimator is over-confident, "
                "below it over-cautious."
            ),
            "",
            f"![attitude NEES]({NEES_PNG})",
            "",
        ]
    md += [
        "## Sensor errors",
        "",
        (
            "Estimates of the primary scale factors and drifts, the secondary gyro's errors "
            "and the camera focal error at the keyframes, with +-3 sigma bands; dashed: "
            "truth. An estimator that cannot observe a term keeps its prior (flat line at "
            "zero, wide band)."
        ),
        "",
        f"![sensor errors]({SENSORS_PNG})",
        "",
    ]
    if CALIBRATION_PNG in names:
        md += [
            "## Time offsets and misalignment",
            "",
            (
                "Camera / secondary latency behind the primaries (ms) and the primaries' "
                "misalignment `M` (urad), for the estimators that estimate them."
            ),
            "",
            f"![calibration]({CALIBRATION_PNG})",
            "",
        ]
    if CAMERA_PNG in names:
        md += [
            "## Camera",
            "",
            (
                "The image frontend's confidence index per test image; rejected "
                "measurements are marked with their reason. Below: the confidence components."
            ),
            "",
            f"![camera confidence]({CAMERA_PNG})",
            "",
        ]
    else:
        md += ["## Camera", "", "The log has no camera: no camera measurements.", ""]
    (out_dir / "report.md").write_text("\n".join(md))
    written.append(out_dir / "report.md")
    return written
