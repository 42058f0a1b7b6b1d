"""``diacube allan``: Allan deviation of a log's gyros, noise fit, plot and noise TOML.

Uses :func:`diacube.allan.overlapping_adev` and :func:`diacube.allan.fit_noise` (IEEE Std
952-1997, App. C) per primary axis and for the secondary gyro. The ADEV assumes a constant
sample rate: the median rate of the (segment of the) stream is used, and an irregular
stream (dt spread over 5 %) is analysed as if regular at that rate, with a note saying so
(samples are not resampled).

``noise.toml`` has the sections ``[sensors.primary]`` and ``[sensors.secondary]`` of
:func:`diacube.app.config.load_config` (``diacube smooth --config``): ``arw_dprh``,
``bias_instability_dph`` and ``rate_rw_dph_per_rth`` where the curve shows them, each the
mean over the primary axes; the per-axis figures are in comments.

Motion: the Allan deviation holds for a gyro at rest. Windows of the segment where any gyro
moves (:func:`diacube.allan.moving_windows`) are left out: the longest static stretch is
analysed, with a note naming what was dropped, so ``noise.toml`` never holds figures of
moving data; with no static stretch of MIN_SAMPLES samples the command fails.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diacube.allan import MOTION_WINDOW_S, NoiseFit, fit_noise, moving_windows, overlapping_adev
from diacube.atomic import atomic_path
from diacube.errors import ConfigError, LogFormatError
from diacube.streams import Log
from diacube.units import DPH, DPH_PER_RTH, DPRH

IRREGULAR_DT_SPREAD = 0.05
"""max dt / min dt above 1 + this: the stream is irregularly sampled."""

MIN_SAMPLES = 100
"""Fewest samples in the analysed segment."""

_FIELDS = ("arw_dprh", "bias_instability_dph", "rate_rw_dph_per_rth")


@dataclass(frozen=True, eq=False)
class AllanCurve:
    """One gyro channel: label ('primary x', 'secondary'), ADEV (rad/s) and its fit."""

    sensor: str
    label: str
    rate_hz: float
    taus_s: np.ndarray
    adev_radps: np.ndarray
    fit: NoiseFit


@dataclass(frozen=True, eq=False)
class AllanAnalysis:
    """All channels of one log, plus notes for the user."""

    source: str
    segment_s: tuple[float, float]
    curves: tuple[AllanCurve, ...]
    notes: tuple[str, ...] = field(default=())

    def sensor_means(self, sensor: str) -> dict[str, float]:
        """Per noise term, the mean over the sensor's channels where every channel has it."""
        fits = [c.fit for c in self.curves if c.sensor == sensor]
        out = {}
        for name in _FIELDS:
            values = [getattr(f, name) for f in fits]
            if fits and all(v is not None for v in values):
                out[name] = float(np.mean(values))
        return out

    def table(self) -> str:
        """Per channel: ARW, bias instability (and its tau), rate random walk."""
        head = f"{'channel':<12} {'rate_hz':>9} {'ARW deg/rt(h)':>14} {'BI deg/h':>10} "
        head += f"{'BI tau s':>9} {'RRW deg/h/rt(h)':>16}"
        lines = [
            (
                f"Allan deviation of {self.source}, t = {self.segment_s[0]:.3f} .. "
                f"{self.segment_s[1]:.3f} s"
            ),
            head,
        ]

        def fmt(v, w, spec=".4g"):
            return f"{'-':>{w}}" if v is None else f"{v:>{w}{spec}}"

        for c in self.curves:
            f = c.fit
            lines.append(
                f"{c.label:<12} {c.rate_hz:>9.3f} {fmt(f.arw_dprh, 14)} "
                f"{fmt(f.bias_instability_dph, 10)} {fmt(f.bias_instability_tau_s, 9, '.3g')} "
                f"{fmt(f.rate_rw_dph_per_rth, 16)}"
            )
        return "\n".join(lines)


def parse_segment(text: str | None) -> tuple[float, float]:
    """``START:END`` (seconds, either may be empty) -> (start, end) with +-inf defaults."""
    if text is None:
        return (-math.inf, math.inf)
    start, sep, end = text.partition(":")
    try:
        if not sep:
            raise ValueError
        window = (
            float(start) if start.strip() else -math.inf,
            float(end) if end.strip() else math.inf,
        )
    except ValueError as exc:
        raise ConfigError(
            f"expected START:END in seconds, got {text!r}", field="--segment"
        ) from exc
    if window[1] <= window[0]:
        raise ConfigError(f"END must exceed START, got {text!r}", field="--segment")
    return window


def _channel_rate(label: str, t_s: np.ndarray, notes: list[str]) -> float:
    dt = np.diff(t_s)
    med = float(np.median(dt))
    if dt.max() > (1.0 + IRREGULAR_DT_SPREAD) * dt.min():
        notes.append(
            f"{label}: irregular sampling (dt {dt.min() * 1e3:.3f} .. {dt.max() * 1e3:.3f} ms); "
            f"analysed at the median rate {1.0 / med:.3f} Hz without resampling"
        )
    return 1.0 / med


def allan_analysis(log: Log, segment_s: tuple[float, float]) -> AllanAnalysis:
    """Allan deviation and noise fit of every gyro channel of ``log`` inside ``segment_s``.

    Raises:
        LogFormatError: no gyro stream, or fewer than MIN_SAMPLES samples in the segment.
    """
    streams = []
    if log.primary is not None:
        streams.append(
            (
                "primary",
                ["primary x", "primary y", "primary z"],
                log.primary.t_s,
                log.primary.omega_b_radps,
            )
        )
    if log.secondary is not None:
        streams.append(
            ("secondary", ["secondary"], log.secondary.t_s, log.secondary.omega_h_radps[:, None])
        )
    if not streams:
        raise LogFormatError("no gyro stream to analyse", log.source or None)
    notes: list[str] = []
    curves = []
    lo, hi = _static_part(streams, segment_s, log.source or None, notes)
    used = [math.inf, -math.inf]
    for sensor, labels, t_s, rates in streams:
        sel = (t_s >= lo) & (t_s <= hi)
        n = int(np.count_nonzero(sel))
        if n < MIN_SAMPLES:
            raise LogFormatError(
                f"{sensor}: {n} samples in the segment, need {MIN_SAMPLES}",
                log.source or None,
                "--segment",
            )
        t = t_s[sel]
        used = [min(used[0], t[0]), max(used[1], t[-1])]
        rate_hz = _channel_rate(sensor, t, notes)
        taus, adev = overlapping_adev(rates[sel], rate_hz)
        for i, label in enumerate(labels):
            fit = fit_noise(taus, adev[:, i])
            curves.append(AllanCurve(sensor, label, rate_hz, taus, adev[:, i], fit))
    return AllanAnalysis(log.source, (float(used[0]), float(used[1])), tuple(curves), tuple(notes))


def _static_part(
    streams: list, segment_s: tuple[float, float], where: str | None, notes: list[str]
) -> tuple[float, float]:
    """The longest stretch of ``segment_s`` in which no gyro moves (module docstring)."""
    lo, hi = segment_s
    t_lo = max(lo, min(t[0] for _, _, t, _ in streams))
    t_hi = min(hi, max(t[-1] for _, _, t, _ in streams))
    moving: set[int] = set()
    peak = 0.0
    for _, _, t_s, rates in streams:
        sel = (t_s >= lo) & (t_s <= hi)
        if np.count_nonzero(sel) < 3:
            continue
        idx, departure = moving_windows(t_s[sel], rates[sel], t_lo)
        moving.update(int(i) for i in idx)
        peak = max(peak, departure)
    if not moving:
        return segment_s
    n_windows = int(np.floor((t_hi - t_lo) / MOTION_WINDOW_S)) + 1
    static = np.ones(n_windows, bool)
    static[[i for i in moving if 0 <= i < n_windows]] = False
    best = (0, 0)
    start = None
    for i, ok in enumerate([*static, False]):
        if ok and start is None:
            start = i
        elif not ok and start is not None:
            best = max(best, (i - start, start))
            start = None
    length, first = best
    moved = f"the gyros move in {len(moving)} of {n_windows} windows of {MOTION_WINDOW_S:g} s"
    moved += f" (rate up to {peak * 180.0 / np.pi:.3g} deg/s beyond its noise)"
    static_lo = t_lo + first * MOTION_WINDOW_S
    static_hi = min(t_hi, static_lo + length * MOTION_WINDOW_S)
    rate_hz = max(1.0 / float(np.median(np.diff(t))) for _, _, t, _ in streams)
    if length == 0 or (static_hi - static_lo) * rate_hz < MIN_SAMPLES:
        raise LogFormatError(
            f"{moved}; no static stretch of {MIN_SAMPLES} samples to analyse: the Allan "
            "deviation needs the gyro at rest (record it static, or pick a static --segment)",
            where,
            "--segment",
        )
    notes.append(
        f"{moved}; analysed the longest static stretch t = {static_lo:.3f} .. "
        f"{static_hi:.3f} s, the moving parts are left out of noise.toml"
    )
    return (static_lo, static_hi)


def _noise_toml(analysis: AllanAnalysis) -> str:
    lines = [
        (
            f"# diacube allan: {analysis.source}, t = {analysis.segment_s[0]:.3f} .. "
            f"{analysis.segment_s[1]:.3f} s"
        ),
        "# Overlapping Allan deviation (IEEE Std 952-1997); values are means over the axes.",
        "# Use with: diacube smooth LOG --config noise.toml",
        *(f"# note: {line}" for line in analysis.notes),
    ]
    for sensor in ("primary", "secondary"):
        curves = [c for c in analysis.curves if c.sensor == sensor]
        if not curves:
            continue
        lines += ["", f"[sensors.{sensor}]"]
        for c in curves:
            per = ", ".join(
                f"{n} = {getattr(c.fit, n):.6g}" for n in _FIELDS if getattr(c.fit, n) is not None
            )
            lines.append(f"# {c.label}: {per or 'no noise term identified'}")
        for name, value in analysis.sensor_means(sensor).items():
            lines.append(f"{name} = {value:.6g}")
    return "\n".join(lines) + "\n"


def _plot(analysis: AllanAnalysis, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6))
    for c in analysis.curves:
        (line,) = ax.loglog(c.taus_s, c.adev_radps / DPH, label=c.label)
        color = line.get_color()
        tau = c.taus_s
        f = c.fit
        if f.arw_dprh is not None:
            ax.loglog(tau, f.arw_dprh * DPRH / np.sqrt(tau) / DPH, ":", color=color, lw=1)
        if f.bias_instability_dph is not None:
            ax.axhline(0.664 * f.bias_instability_dph, color=color, ls="--", lw=0.8)
        if f.rate_rw_dph_per_rth is not None:
            ax.loglog(
                tau,
                f.rate_rw_dph_per_rth * DPH_PER_RTH * np.sqrt(tau / 3.0) / DPH,
                "-.",
                color=color,
                lw=1,
            )
    ax.set_xlabel("cluster time tau (s)")
    ax.set_ylabel("Allan deviation (deg/h)")
    ax.set_title(
        "Overlapping Allan deviation; fits: ARW slope -1/2 (:), bias instability floor (--), "
        "RRW slope +1/2 (-.)",
        fontsize=9,
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def write_allan_outputs(analysis: AllanAnalysis, folder: Path) -> None:
    """``folder/allan.png`` and ``folder/noise.toml``, each written atomically."""
    folder = Path(folder)
    text = _noise_toml(analysis)
    with (
        atomic_path(folder / "allan.png") as tmp_png,
        atomic_path(folder / "noise.toml") as tmp_toml,
    ):
        _plot(analysis, tmp_png)
        tmp_toml.write_text(text)
