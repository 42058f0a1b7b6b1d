"""Comparison report: PNG plots (matplotlib, Agg) and a ``report.md`` that embeds them.

Plots:

- ``attitude_error.png``: heading/pitch/roll error vs time per estimator, with the
  +-3 sigma band of the keyframe attitude covariance mapped to heading/pitch/roll;
- ``sensor_errors.png``: scale-factor, drift, secondary and focal-error estimates vs
  truth with +-3 sigma bands;
- ``camera_confidence.png``: the frontend's confidence index over time, accepted and
  rejected measurements, and the confidence components.
"""

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from diacube import so3
from diacube.app.summary import AXES_YPR, COMPARISON_COLUMNS, attitude_error_rad, comparison_rows
from diacube.frames import attitude_error_ypr
from diacube.relative_rotations import RelativeRotations
from diacube.results import EstimationResult
from diacube.streams import Log
from diacube.units import DEG, DPH, PPM

BAND_SIGMA = 3.0
"""Half-width of the uncertainty bands, in sigma."""

MAX_PLOT_POINTS = 2000
"""Gyro-rate curves are decimated to at most this many points per line."""

BAND_ZOOM = 3.0
"""Attitude panels show the band up to this multiple of the peak error (the curve stays
readable when the covariance is much wider than the error)."""

SETTLE_FRACTION = 0.1
"""Sensor panels scale their y axis on the estimates after this fraction of the log (the
first seconds of a filter are transients)."""

JACOBIAN_STEP_RAD = 1e-6
"""Finite-difference step of the body-perturbation to heading/pitch/roll Jacobian."""

ATTITUDE_PNG = "attitude_error.png"
SENSORS_PNG = "sensor_errors.png"
CAMERA_PNG = "camera_confidence.png"


def ypr_sigma_rad(R_nb: np.ndarray, P_att_rad2: np.ndarray) -> np.ndarray:
    """1-sigma of heading, pitch, roll from the body-perturbation attitude covariance.

    With ``R_nb_true = R_nb Exp(dtheta_b)`` (diacube.results), the heading/pitch/roll
    error is ``J dtheta_b`` to first order, ``J = d ypr(R_nb Exp(x)) / dx`` at x = 0
    (central differences), so ``sigma_ypr = sqrt(diag(J P J^T))``.

    Args:
        R_nb: attitudes, (K, 3, 3).
        P_att_rad2: their covariances, rad^2, (K, 3, 3).

    Returns:
        (K, 3) sigmas, rad.
    """
    R_nb = np.asarray(R_nb, dtype=float)
    J = np.empty((len(R_nb), 3, 3))
    for i in range(3):
        step = np.zeros(3)
        step[i] = JACOBIAN_STEP_RAD
        plus = R_nb @ so3.exp(step)
        minus = R_nb @ so3.exp(-step)
        J[:, :, i] = attitude_error_ypr(plus, minus) / (2.0 * JACOBIAN_STEP_RAD)
    P = J @ np.asarray(P_att_rad2, dtype=float) @ np.transpose(J, (0, 2, 1))
    return np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2), 0.0))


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


def _colors(n: int) -> list:
    plt = _pyplot()
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def plot_attitude_errors(results: Sequence[EstimationResult], log: Log, path: str | Path) -> bool:
    """Heading/pitch/roll error vs time: one row per estimator, one column per axis.

    Each panel shows the error (deg) and the +-3 sigma band from the keyframe attitude
    covariance (:func:`ypr_sigma_rad`). The y range follows the error and the median
    band, so an initial prior does not flatten the curve.

    Returns:
        False (and no file) when the log has no truth attitude.
    """
    errors = [attitude_error_rad(r, log) for r in results]
    if all(e is None for e in errors):
        return False
    plt = _pyplot()
    t0 = _t0(log, results)
    fig, axes = _figure(
        len(results), 3, width_in=13.0, row_in=1.9, top_in=0.95, bottom_in=0.55, left_in=1.0
    )
    for row, (result, err, color) in enumerate(
        zip(results, errors, _colors(len(results)), strict=True)
    ):
        kf = result.keyframes
        sigma_deg = BAND_SIGMA * ypr_sigma_rad(kf.R_nb, kf.P_att_rad2) / DEG
        for col, axis in enumerate(AXES_YPR):
            ax = axes[row, col]
            dk = _decimate(len(kf.t_s))
            ax.fill_between(
                kf.t_s[dk] - t0,
                -sigma_deg[dk, col],
                sigma_deg[dk, col],
                color=color,
                alpha=0.18,
                linewidth=0,
                label=f"+-{BAND_SIGMA:g} sigma",
            )
            peak = 0.0
            if err is not None:
                t_s, e_deg = err[0], err[1][:, col] / DEG
                d = _decimate(len(t_s))
                ax.plot(t_s[d] - t0, e_deg[d], color=color, linewidth=1.0, label="error")
                peak = float(np.max(np.abs(e_deg)))
            band = float(np.median(sigma_deg[:, col])) if len(kf.t_s) else 0.0
            limit = 1.2 * max(peak, min(band, BAND_ZOOM * peak), 1e-6)
            ax.set_ylim(-limit, limit)
            ax.axhline(0.0, color="0.5", linewidth=0.5)
            ax.grid(True, alpha=0.3)
            if row == 0:
                ax.set_title(f"{axis} error (deg)")
            if col == 0:
                ax.set_ylabel(result.estimator, fontsize=10, fontweight="bold")
            if row == len(results) - 1:
                ax.set_xlabel("time since log start (s)")
            rms = float(np.sqrt(np.mean(e_deg**2))) if err is not None else float("nan")
            ax.text(
                0.01,
                0.97,
                f"rms {rms:.3g} deg, median {BAND_SIGMA:g} sigma {band:.3g} deg",
                transform=ax.transAxes,
                va="top",
                fontsize=8,
                bbox={"facecolor": "white", "alpha": 0.7, "linewidth": 0},
            )
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", ncols=2, fontsize=9)
    fig.suptitle(
        "Attitude error vs truth (shaded: +-3 sigma of the estimator's covariance)",
        x=0.4,
        y=1.0 - 0.15 / fig.get_figheight(),
        va="top",
    )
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
    factor, secondary drift and focal error. Each estimator is a line with its
    +-3 sigma band; the truth is a dashed black line. The y range covers the estimates
    and the truth (bands of estimators that keep their prior are clipped).
    """
    plt = _pyplot()
    t0 = _t0(log, results)
    colors = _colors(len(results))
    fig, axes = _figure(3, 3, width_in=14.0, row_in=2.9, top_in=0.6, bottom_in=1.0)
    for ax, (title, unit, factor, getter, truth) in zip(
        axes.ravel(), _sensor_terms(log), strict=True
    ):
        curves = []
        for result, color in zip(results, colors, strict=True):
            kf = result.keyframes
            est, var = getter(kf)
            sig = BAND_SIGMA * np.sqrt(np.maximum(var, 0.0)) / factor
            d = _decimate(len(kf.t_s))
            curves.append((result.estimator, color, kf.t_s[d] - t0, est[d] / factor, sig[d]))
        truth_values = truth[1] if isinstance(truth, tuple) else truth
        values = [_settled(t, est) for _, _, t, est, _ in curves]
        values += [np.ravel(truth_values)] if truth is not None else []
        low = min(float(np.min(v)) for v in values)
        high = max(float(np.max(v)) for v in values)
        pad = 0.15 * (high - low) if high > low else max(abs(high), 1.0) * 0.5
        off_scale = []
        for name, color, t, est, sig in curves:
            if np.median(sig) > 2.0 * (high - low + 2.0 * pad):
                off_scale.append(f"{name} {_short(float(np.median(sig)))}")
            else:
                ax.fill_between(t, est - sig, est + sig, color=color, alpha=0.08, linewidth=0)
            ax.plot(t, est, color=color, linewidth=1.3, label=name)
        if isinstance(truth, tuple):
            d = _decimate(len(truth[0]))
            ax.plot(truth[0][d] - t0, truth[1][d], "k--", linewidth=1.2, label="truth", zorder=5)
        elif truth is not None:
            ax.axhline(truth, color="black", linestyle="--", linewidth=1.2, label="truth")
        if off_scale:
            lines = [", ".join(off_scale[i : i + 3]) for i in range(0, len(off_scale), 3)]
            note = ax.text(
                0.01,
                0.02,
                "3 sigma off scale: " + "\n".join(lines),
                transform=ax.transAxes,
                fontsize=7,
                va="bottom",
                bbox={"facecolor": "white", "alpha": 0.7, "linewidth": 0},
            )
            note.set_in_layout(False)
        ax.set_ylim(low - pad, high + pad)
        ax.set_title(f"{title} ({unit})")
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time since log start (s)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncols=min(len(labels), 6))
    fig.suptitle("Sensor-error estimates vs truth (shaded: +-3 sigma; dashed: truth)", fontsize=12)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _settled(t_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` after the first :data:`SETTLE_FRACTION` of the time span (all if short)."""
    if len(t_s) < 10:
        return values
    late = t_s >= t_s[0] + SETTLE_FRACTION * (t_s[-1] - t_s[0])
    return values[late]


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
        nrows, 1, width_in=12.0, row_in=2.8, top_in=0.45, bottom_in=0.6, right_in=0.9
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
            color=plt.get_cmap("Set1")(k % 9),
            label=f"rejected: {reason} ({int(sel.sum())})",
        )
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("confidence index")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower left", fontsize=8, ncols=3)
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
        ax.legend(loc="best", fontsize=8, ncols=len(unit))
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
        ax.legend(handles=handles, loc="best", fontsize=8, ncols=len(handles))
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
    plot_sensor_errors(results, log, out_dir / SENSORS_PNG)
    written.append(out_dir / SENSORS_PNG)
    if rotations is not None and len(rotations):
        plot_camera_confidence(rotations, _t0(log, results), out_dir / CAMERA_PNG)
        written.append(out_dir / CAMERA_PNG)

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
        truth_note + " Attitude errors are heading/pitch/roll, deg; x real time is "
        "log duration / runtime. Full figures: `summary.json`.",
        "",
        markdown_table(summaries),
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
    if has_att:
        md += [
            "## Attitude error",
            "",
            (
                "Heading, pitch and roll error against truth over the log, one row per "
                "estimator. The shaded band is +-3 sigma of the estimator's own attitude "
                "covariance: a consistent estimator keeps its error inside it."
            ),
            "",
            f"![attitude error]({ATTITUDE_PNG})",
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
    if CAMERA_PNG in {p.name for p in written}:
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
