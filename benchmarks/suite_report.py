"""Outputs of a suite run: ``results.csv``, ``summary.md`` and the PNG plots.

- ``results.csv``: one row per case, estimator and seed (:func:`diacube.benchmarks.suite.run_trial`);
  floats written in full precision, so a rerun with the same seeds gives the same file
  apart from the timing columns (:data:`~diacube.benchmarks.suite.TIMING_COLUMNS`);
- ``summary.md``: per case and estimator, the error figures and their ratio to the
  Cramér-Rao bound, average NEES against the two-sided 95 % chi-square interval (flagged
  OUTSIDE), the mean error in standard errors (flagged BIAS beyond 3), the bound itself per
  NED axis and along the Earth's spin axis, runtime, and every failed trial with its error;
- ``error_distributions.png``, ``error_over_crlb.png``, ``nees.png``: one colour per
  estimator (:mod:`diacube.app.palette`).

Everything is written into a staging folder and moved into place at the end
(:func:`diacube.app.pipeline.atomic_dir`).
"""

import csv
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diacube.app.config import RunConfig
from diacube.app.frontend_evaluation import MAX_TWO_VIEW_FRACTION, TAIL_NEES, TAIL_SIGMA
from diacube.app.palette import estimator_color
from diacube.app.pipeline import atomic_dir, check_output_dir
from diacube.benchmarks.executors import run_trials
from diacube.benchmarks.suite import NED, NEES_TERMS, Z_FLAG, Case, aggregate, trials_of

RESULTS_CSV = "results.csv"
SUMMARY_MD = "summary.md"
DISTRIBUTIONS_PNG = "error_distributions.png"
RATIOS_PNG = "error_over_crlb.png"
NEES_PNG = "nees.png"

UNOBSERVABLE_NOTE = (
    "Without accelerometers gravity does not enter: a rotation about the Earth's spin axis "
    "leaves every measurement unchanged, so the attitude along that axis is observable only "
    "through the initial-attitude prior (its bound stays at the prior sigma, plus what the "
    "gyro noise adds over the log); the two other directions are observed only through the "
    "Earth rate, slowly. The attitude figures below are absolute attitude in NED; an "
    "estimator cannot do better along the Earth's axis than the prior it is handed."
)


@dataclass(frozen=True)
class SuiteRun:
    """What a suite run measured: the per-trial rows, the aggregates and the run facts."""

    rows: list[dict]
    aggregates: list[dict]
    meta: dict


def run_suite(
    suite: str,
    cases: Sequence[Case],
    n_trials: int,
    out_dir: str | Path,
    *,
    jobs: int = 2,
    scheduler: str | None = None,
    config: RunConfig | None = None,
) -> SuiteRun:
    """Run every trial of ``cases`` and write the outputs into ``out_dir``."""
    from diacube.benchmarks.runner import environment

    check_output_dir(out_dir)
    trials = trials_of(cases, n_trials)
    t0 = time.perf_counter()
    per_trial = run_trials(trials, config, jobs=jobs, scheduler=scheduler)
    wall_s = time.perf_counter() - t0
    rows = [row for rows in per_trial for row in rows]
    env = environment()
    meta = {
        "suite": suite,
        "trials": n_trials,
        "n_trials": len(trials),
        "n_failed": sum(any(r["status"] != "ok" for r in t) for t in per_trial),
        "executor": f"Dask ({scheduler})" if scheduler else f"local process pool ({jobs} jobs)",
        "wall_s": wall_s,
        "cpu_count": env["cpu_count"],
        "git_sha": env["git_sha"],
    }
    aggregates = aggregate(rows)
    write_outputs(out_dir, rows, aggregates, meta)
    return SuiteRun(rows, aggregates, meta)


def write_outputs(
    out_dir: str | Path, rows: Sequence[dict], aggregates: Sequence[dict], meta: dict
) -> Path:
    """Write the CSV, the summary and the plots into ``out_dir`` (all or nothing)."""
    with atomic_dir(out_dir) as tmp:
        write_csv(tmp / RESULTS_CSV, rows)
        (tmp / SUMMARY_MD).write_text(summary_markdown(aggregates, meta))
        plot_distributions(rows, tmp / DISTRIBUTIONS_PNG)
        plot_ratios(aggregates, tmp / RATIOS_PNG)
        plot_nees(aggregates, tmp / NEES_PNG)
    return Path(out_dir)


def write_csv(path: Path, rows: Sequence[dict]) -> None:
    """One line per row; columns in order of first appearance."""
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns), restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(v) for k, v in row.items()})


def _cell(value):
    if isinstance(value, float):
        return repr(value)
    return value


def _f(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if abs(value) >= 1000 or (value != 0 and abs(value) < 10 ** -(digits - 1)):
        return f"{value:.{digits - 1}e}"
    return f"{value:.{digits}g}"


def _by_case(aggregates: Sequence[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for a in aggregates:
        out.setdefault(a["case"], []).append(a)
    return out


def _table(header: Sequence[str], lines: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(line) + " |" for line in lines]
    return out


def _nees_cell(a: dict, term: str, where: str) -> str:
    key = f"anees_{term}_{where}"
    if key not in a:
        return "-"
    flag = " OUTSIDE" if a[f"{key}_outside"] else ""
    return f"{_f(a[key])}{flag}"


def summary_markdown(aggregates: Sequence[dict], meta: dict) -> str:
    """The summary tables (module docstring) as Markdown."""
    lines = [f"# diacube bench: suite `{meta['suite']}`", ""]
    lines += [
        (
            f"- trials: {meta['trials']} requested per case, {meta['n_trials']} run "
            f"({meta['n_failed']} failed); seeds 0..N-1 per case"
        ),
        (
            f"- executor: {meta['executor']}; wall time {meta['wall_s']:.1f} s "
            f"({meta['wall_s'] / 60.0:.1f} min)"
        ),
        f"- machine: {meta.get('cpu_count')} CPUs, git {meta.get('git_sha') or 'unknown'}",
        (
            "- errors are estimate minus truth at the last keyframe unless stated; attitude error "
            "`Log(R_est R_true^T)` in NED; b_g against the mean of the true (wandering) drift "
            "over the data each estimate uses (whole log: smoothers; up to the keyframe: filters)"
        ),
        "",
        "## What the sensors cannot see",
        "",
        UNOBSERVABLE_NOTE,
        "",
    ]
    groups = _by_case(aggregates)
    lines += ["## Accuracy and its limit (Cramér-Rao bound)", ""]
    lines += [
        (
            "Ratios are the RMS error over the trials divided by the RMS of the per-trial bound "
            "of the information the estimator uses (end of log); a ratio below 1 beyond the "
            "Monte Carlo spread is a bug. `att N/E/D`: final attitude error per NED axis; "
            "`rel. start`: final angle of the attitude relative to the first keyframe (the "
            "maintenance figure, free of the initial-attitude error); "
            "`s`, `b_g`: worst primary axis."
        ),
        "",
    ]
    for case, group in groups.items():
        lines += [f"### {case}", ""]
        header = (
            "estimator",
            "n",
            "att RMS (t) deg",
            "att p95 deg",
            "att final RMS deg",
            "N/E/D final RMS deg",
            "att N/E/D / CRLB",
            "Earth-axis / CRLB",
            "rel. start final RMS deg",
            "rel. start / CRLB",
            "s / CRLB",
            "b_g / CRLB",
            "f_e / CRLB",
            "s_h / CRLB",
            "b_h / CRLB",
        )
        body = []
        for a in group:
            if "att_rms_angle_deg" not in a:
                body.append((a["estimator"], "0", *("-",) * (len(header) - 2)))
                continue
            ned_rms = "/".join(_f(a[f"att_rms_{x}_deg"]) for x in NED)
            ned_ratio = "/".join(_f(a[f"ratio_att_{x}"]) for x in NED)
            body.append(
                (
                    a["estimator"],
                    str(a["trials"] - a["failed"]),
                    _f(a["att_rms_angle_deg"]),
                    _f(a["att_p95_angle_deg"]),
                    _f(a["att_final_angle_rms_deg"]),
                    ned_rms,
                    ned_ratio,
                    _f(a["ratio_att_earth_axis"]),
                    _f(a["att_rel_final_angle_rms_deg"]),
                    _f(a["ratio_att_rel"]),
                    _f(a["ratio_s_worst"]),
                    _f(a["ratio_bg_worst"]),
                    _f(a["ratio_f_e"]),
                    _f(a["ratio_s_h"]),
                    _f(a["ratio_b_h"]),
                )
            )
        lines += _table(header, body) + [""]

    lines += ["## Consistency: average NEES and bias", ""]
    lines += [
        (
            "Average NEES over the trials at the last keyframe / at mid-log, against the two-sided "
            "95 % chi-square interval for N trials (OUTSIDE when out of it); attitude and s, b_g "
            "3 dof, f_e and the latencies tau_c, tau_h 1 dof ('-' where not estimated). "
            "`worst |z|`: largest mean error over the trials in standard errors "
            f"(attitude N/E/D, s, b_g, f_e, tau_c, tau_h; BIAS beyond {Z_FLAG:g}). "
            "`vs batch, sigma`: largest distance of the final estimate (attitude N/E/D, s, "
            "b_g, f_e, tau_c) from batch's on the same trial, in batch's sigma (iSAM2 and fixed-lag: "
            "within 0.2)."
        ),
        "",
    ]
    for case, group in groups.items():
        ok = [a for a in group if "anees_att_interval" in a]
        if not ok:
            continue
        lo3, hi3 = ok[0]["anees_att_interval"]
        lo1, hi1 = ok[0]["anees_fe_interval"]
        lines += [
            f"### {case}",
            "",
            (
                f"Interval (N = {ok[0]['trials'] - ok[0]['failed']}): 3 dof [{lo3:.2f}, {hi3:.2f}], "
                f"1 dof [{lo1:.2f}, {hi1:.2f}]."
            ),
            "",
        ]
        header = (
            "estimator",
            *(f"{t} end / mid" for t in NEES_TERMS),
            "worst |z|",
            "vs batch, sigma",
        )
        body = []
        for a in ok:
            cells = [f"{_nees_cell(a, t, 'end')} / {_nees_cell(a, t, 'mid')}" for t in NEES_TERMS]
            z = _f(a["bias_worst_z"]) + (" BIAS" if a["bias_flag"] else "")
            body.append((a["estimator"], *cells, z, _f(a.get("agree_batch_max_sigma"))))
        lines += _table(header, body) + [""]

    fronts = [
        (case, max((a for a in g if "fe_frames" in a), key=lambda a: a["fe_frames"]))
        for case, g in groups.items()
        if any("fe_frames" in a for a in g)
    ]
    if fronts:
        lines += ["## The frontend against the truth", ""]
        lines += [
            (
                "Every frame of the trials through the frontend (those of the estimator with the most trials that ran), its measurements against the "
                "true rotation (`app.frontend_evaluation.honesty`, the covariance handed to the "
                "estimators). On pure rotation (every simulated scenario) fewer than "
                f"{MAX_TWO_VIEW_FRACTION:.1%} of the frames may go to the two-view test and no "
                f"accepted measurement may lie beyond {TAIL_SIGMA:g} sigma (NEES > "
                f"{TAIL_NEES:.1f}); an honest mean NEES is 3."
            ),
            "",
        ]
        header = (
            "case",
            "frames",
            "accepted",
            "two-view tested",
            "two-view accepted",
            f"accepted beyond {TAIL_SIGMA:g} sigma",
            "NEES max",
            "NEES mean",
        )
        body = [
            (
                case,
                f"{a['fe_frames']:.0f}",
                f"{a['fe_accepted']:.0f}",
                f"{a['fe_two_view_fraction']:.3%}",
                f"{a['fe_two_view_accepted']:.0f}",
                f"{a['fe_beyond_tail']:.0f}",
                _f(a["fe_nees_max"]),
                _f(a["fe_nees_mean"]),
            )
            for case, a in fronts
        ]
        lines += _table(header, body) + [""]

    lines += ["## The bound itself (end of log, 1 sigma, deg)", ""]
    header = ("case", "estimator", "north", "east", "down", "Earth's spin axis")
    body = []
    for case, group in groups.items():
        for a in group:
            if "crlb_att_north_deg" in a:
                body.append(
                    (
                        case,
                        a["estimator"],
                        *(_f(a[f"crlb_att_{x}_deg"]) for x in NED),
                        _f(a["crlb_att_earth_axis_deg"]),
                    )
                )
    lines += _table(header, body) + [""]

    lines += ["## Runtime", ""]
    lines += [
        (
            "Mean over the trials. Speed cases (`-speed`): the log is written to MCAP and read "
            "back; `floor` = read + image decode, and each estimator's time over that floor; "
            "peak memory is the trial process's maximum resident set (one process per trial on "
            "the local pool; a reused Dask worker reports its own maximum so far)."
        ),
        "",
    ]
    header = (
        "case",
        "estimator",
        "runtime s",
        "realtime x",
        "camera accepted / measured",
        "floor s",
        "frontend s",
        "runtime / floor",
        "peak MiB",
    )
    body = []
    for case, group in groups.items():
        for a in group:
            if "runtime_s" not in a:
                continue
            body.append(
                (
                    case,
                    a["estimator"],
                    _f(a["runtime_s"]),
                    _f(a["realtime_factor"]),
                    f"{a['cam_accepted']:.0f} / {a['cam_measurements']:.0f}",
                    _f(a.get("floor_s")),
                    _f(a.get("frontend_s")),
                    _f(a.get("runtime_over_floor")),
                    _f(a.get("peak_rss_mib"), 4),
                )
            )
    lines += _table(header, body) + [""]

    failed = [a for a in aggregates if a["failed"]]
    lines += ["## Failed trials", ""]
    if not failed:
        lines += ["None.", ""]
    for a in failed:
        lines.append(f"- {a['case']} / {a['estimator']}: {a['failed']} of {a['trials']}")
        lines += [f"  - {e}" for e in a["errors"]]
    if failed:
        lines.append("")
    return "\n".join(lines)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _grid(n: int, width_in: float = 11.0, row_in: float = 3.2):
    plt = _pyplot()
    ncols = min(2, n)
    nrows = max(1, math.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(width_in, 0.8 + row_in * nrows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return plt, fig, axes.flat


def plot_distributions(rows: Sequence[dict], path: Path) -> None:
    """Final attitude-angle error over the trials, per estimator, one panel per case."""
    cases: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        if r["status"] == "ok":
            by_est = cases.setdefault(r["case"], {})
            by_est.setdefault(r["estimator"], []).append(r["att_final_angle_deg"])
    plt, fig, axes = _grid(max(1, len(cases)))
    for ax, (case, by_est) in zip(axes, cases.items(), strict=False):
        names = list(by_est)
        for i, name in enumerate(names):
            values = np.asarray(by_est[name])
            color = estimator_color(name)
            ax.boxplot(
                values,
                positions=[i],
                widths=0.6,
                patch_artist=True,
                boxprops={"facecolor": color, "alpha": 0.35, "edgecolor": color},
                medianprops={"color": color},
                showfliers=False,
            )
            jitter = np.linspace(-0.15, 0.15, len(values)) if len(values) > 1 else [0.0]
            ax.scatter(i + np.asarray(jitter), values, s=10, color=color, zorder=3)
        ax.set_xticks(range(len(names)), names, rotation=35, ha="right", fontsize=8)
        ax.set_title(case, fontsize=9)
        ax.set_ylabel("final attitude error, deg")
        ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


RATIO_TERMS = (
    ("ratio_att_worst_ned", "attitude (worst NED axis)"),
    ("ratio_s_worst", "s (worst axis)"),
    ("ratio_bg_worst", "b_g (worst axis)"),
    ("ratio_f_e", "f_e"),
)


def plot_ratios(aggregates: Sequence[dict], path: Path) -> None:
    """RMS error over the bound per case: grouped bars, one colour per estimator."""
    groups = _by_case(aggregates)
    plt, fig, axes = _grid(max(1, len(groups)))
    for ax, (case, group) in zip(axes, groups.items(), strict=False):
        ok = [a for a in group if "ratio_f_e" in a]
        width = 0.8 / max(1, len(ok))
        for j, a in enumerate(ok):
            values = [a[key] for key, _ in RATIO_TERMS]
            x = np.arange(len(RATIO_TERMS)) + (j - (len(ok) - 1) / 2) * width
            ax.bar(x, values, width, color=estimator_color(a["estimator"]), label=a["estimator"])
        ax.axhline(1.0, color="black", linewidth=0.8)
        ax.set_yscale("log")
        ax.set_xticks(range(len(RATIO_TERMS)), [label for _, label in RATIO_TERMS], fontsize=8)
        ax.set_ylabel("RMS error / CRLB")
        ax.set_title(case, fontsize=9)
        ax.legend(fontsize=6, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_nees(aggregates: Sequence[dict], path: Path) -> None:
    """Average NEES per dof at the end of the log, with the 95 % interval of each dof."""
    groups = _by_case(aggregates)
    plt, fig, axes = _grid(max(1, len(groups)))
    terms = list(NEES_TERMS)
    for ax, (case, group) in zip(axes, groups.items(), strict=False):
        ok = [a for a in group if "anees_att_end" in a]
        for t, term in enumerate(terms):
            dof = NEES_TERMS[term]
            lo, hi = ok[0][f"anees_{term}_interval"] if ok else (np.nan, np.nan)
            ax.fill_between([t - 0.4, t + 0.4], lo / dof, hi / dof, color="0.85", linewidth=0)
        width = 0.8 / max(1, len(ok))
        for j, a in enumerate(ok):
            x = np.arange(len(terms)) + (j - (len(ok) - 1) / 2) * width
            y = [a[f"anees_{term}_end"] / NEES_TERMS[term] for term in terms]
            ax.scatter(x, y, color=estimator_color(a["estimator"]), label=a["estimator"], s=14)
        ax.axhline(1.0, color="black", linewidth=0.6)
        ax.set_yscale("log")
        ax.set_xticks(range(len(terms)), [f"{t} ({NEES_TERMS[t]} dof)" for t in terms])
        ax.set_ylabel("average NEES / dof (end)")
        ax.set_title(f"{case} (grey: 95 % interval)", fontsize=9)
        ax.legend(fontsize=6, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
