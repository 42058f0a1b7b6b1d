"""The ``diacube`` command line: one typer app, one thin command per job.

Commands parse flags, call library functions and print; heavy imports stay inside the
commands so ``diacube --help`` is fast. Errors derived from DiacubeError print as one line
``error: <file>: <field>: <message>`` and exit with status 2, as do bad flags (typer's usage
errors, also one line). Every output path is checked before any work
(:func:`diacube.atomic.check_writable`) and every numeric option against its range
(:func:`_check_range`). Ctrl-C exits with status 130 and one line; outputs are written
atomically, so nothing partial is left. Help text is plain (no rich markup: config section
names such as ``[sensors.primary]`` print as written).
"""

import math
import sys
from pathlib import Path
from typing import Annotated

import typer

from diacube.errors import DiacubeError

try:
    from typer._click.exceptions import ClickException
except ImportError:  # typer releases before 0.2x use click itself
    from click.exceptions import ClickException

app = typer.Typer(
    name="diacube",
    help="Gyro attitude maintenance: primary MEMS triad + secondary gyro + camera.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

MAX_DURATION_S = 6 * 3600.0
"""Longest simulated log, s (a 6 h log at 200 Hz holds about 13 M samples per stream)."""
MAX_SEED = 2**32 - 1
"""Seeds are in [0, MAX_SEED]."""
MAX_JOBS = 64
"""Most worker processes a command accepts."""
EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT)."""

Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")]


def _set_quiet(quiet: bool) -> None:
    from diacube.progress import set_quiet

    set_quiet(quiet)


def _check_range(
    value: float | None,
    flag: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    kind: type = float,
) -> None:
    """ConfigError naming ``flag`` and its range when ``value`` (if given) is outside
    ``[lo, hi]`` (``(lo`` with ``lo_open``) or not finite."""
    from diacube.errors import ConfigError
    from diacube.validation import describe_range

    if value is None:
        return
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open}
    v = float(value)
    above = lo is None or v > lo or (v == lo and not lo_open)
    if not (math.isfinite(v) and above and (hi is None or v <= hi)):
        accepted = describe_range(meta, kind)
        if kind is int:
            accepted = f"an integer in [{lo}, {'inf)' if hi is None else f'{hi}]'}"
        raise ConfigError(f"expected {accepted}, got {value:g}", field=flag)


def _writable(path: Path | None, flag: str, *, folder: bool = False) -> None:
    from diacube.atomic import check_writable

    if path is not None:
        check_writable(path, flag, folder=folder)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        print(f"diacube {version('diacube')}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """Gyro attitude maintenance: primary MEMS triad + secondary gyro + camera."""


# --- simulate (owner: sim) -------------------------------------------------------------------
@app.command()
def simulate(
    output: Annotated[Path | None, typer.Option("--output", "-o", help="Output MCAP log.")] = None,
    scenario: Annotated[str, typer.Option(help="Scenario name (see --list).")] = "survey",
    duration: Annotated[float, typer.Option(help="Duration, s.")] = 600.0,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    no_images: Annotated[
        bool, typer.Option("--no-images", help="Gyros and truth only, no camera frames.")
    ] = False,
    camera_time_offset_ms: Annotated[
        float | None,
        typer.Option(
            help=(
                "Camera latency, ms: a frame exposed at t is stamped t + X "
                "(default: drawn from the camera's time-offset prior)."
            )
        ),
    ] = None,
    secondary_time_offset_ms: Annotated[
        float,
        typer.Option(
            help=(
                "Secondary gyro latency, ms: its samples are stamped Y late (default 0: the "
                "estimators' default configuration has no state for it)."
            )
        ),
    ] = 0.0,
    list_scenarios: Annotated[
        bool, typer.Option("--list", help="List scenarios and exit.")
    ] = False,
    initial_attitude_sigma_deg: Annotated[
        float,
        typer.Option(
            "--initial-attitude-sigma-deg",
            help="1-sigma of the initial attitude handed to the estimators (drawn), deg.",
        ),
    ] = 1.0,
    quiet: Quiet = False,
) -> None:
    """Simulate a scenario and write it as an MCAP log."""
    from diacube.errors import ConfigError
    from diacube.sim.scenarios import get_scenario
    from diacube.sim.scenarios import list_scenarios as scenario_list

    if list_scenarios:
        for name, description in scenario_list():
            print(f"{name:<10} {description}")
        return
    _set_quiet(quiet)
    get_scenario(scenario)
    if output is None:
        raise ConfigError("an output file is required", field="--output")
    _check_range(duration, "--duration", 0.0, MAX_DURATION_S, lo_open=True)
    _check_range(seed, "--seed", 0, MAX_SEED, kind=int)
    _check_range(initial_attitude_sigma_deg, "--initial-attitude-sigma-deg", 0.0, 180.0)
    _writable(output, "--output")

    from diacube.logs.writer import write_log
    from diacube.sim.simulate import simulate_log

    for name, value in (
        ("--camera-time-offset-ms", camera_time_offset_ms),
        ("--secondary-time-offset-ms", secondary_time_offset_ms),
    ):
        if value is not None and not abs(value) < 1000.0:
            raise ConfigError(f"must be within (-1000, 1000) ms, got {value}", field=name)
    log = simulate_log(
        scenario,
        duration,
        seed,
        images=not no_images,
        progress=not quiet,
        camera_time_offset_ms=camera_time_offset_ms,
        secondary_time_offset_ms=secondary_time_offset_ms,
        initial_attitude_sigma_deg=initial_attitude_sigma_deg,
        stream_images=True,
    )
    write_log(output, log)
    if not quiet:
        n_frames = 0 if log.camera is None else len(log.camera.t_s)
        print(
            f"wrote {output}: {scenario}, {log.duration_s:.1f} s, seed {seed}, "
            f"{len(log.primary.t_s)} primary samples, {n_frames} camera frames"
        )


# --- bench (owner: coordinator) --------------------------------------------------------------
@app.command()
def bench(
    quick: Annotated[bool, typer.Option("--quick", help="Shorter logs, fewer repeats.")] = False,
    only: Annotated[str | None, typer.Option(help="Comma-separated bench topics.")] = None,
    output: Annotated[
        Path | None,
        typer.Option("--output", "-o", help="Results JSON (with --suite: output folder)."),
    ] = None,
    suite: Annotated[
        str | None,
        typer.Option(
            "--suite",
            help="Monte Carlo suite: quick, full or acceptance (writes results.csv, summary.md).",
        ),
    ] = None,
    trials: Annotated[int, typer.Option("--trials", help="Seeds per case (--suite).")] = 3,
    cases: Annotated[
        str | None,
        typer.Option(
            "--cases",
            help="Only the suite's cases whose name contains one of these (comma-separated).",
        ),
    ] = None,
    jobs: Annotated[
        int | None, typer.Option("--jobs", help="Local worker processes (--suite, default 2).")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="Dask scheduler address for the --suite trials ('local': a LocalCluster).",
        ),
    ] = None,
    quiet: Quiet = False,
) -> None:
    """Run the benchmarks (speed, memory, accuracy) and write results.json; with --suite,
    the Monte Carlo suite (cases x estimators x seeds vs truth and the Cramér-Rao bound)."""
    from diacube.benchmarks.runner import available_benches, print_rows, run_benches, write_results
    from diacube.errors import ConfigError

    _set_quiet(quiet)
    if cases is not None and suite is None:
        raise ConfigError("only with --suite", field="--cases")
    if suite is not None:
        _bench_suite(suite, trials, cases, jobs, scheduler, output, quick, only)
        return
    output = Path("results.json") if output is None else output
    _writable(output, "--output")
    topics = available_benches()
    if only:
        wanted = [t.strip() for t in only.split(",") if t.strip()]
        unknown = [t for t in wanted if t not in topics]
        if unknown:
            raise ConfigError(
                f"unknown bench {unknown[0]!r} (choose from {', '.join(topics)})", field="--only"
            )
        topics = wanted
    rows, wall_s = run_benches(topics, quick, quiet)
    print_rows(rows)
    write_results(output, rows, wall_s, quick)
    failed = [r for r in rows if r.passed is False]
    print(f"{len(rows)} figures, {len(failed)} target(s) missed; written to {output}")
    if failed:
        raise typer.Exit(1)


def _bench_suite(suite, trials, cases, jobs, scheduler, output, quick, only) -> None:
    """``diacube bench --suite``: run the suite, write DIR, print the summary's path and
    counts; exit 1 when a trial failed."""
    from diacube.benchmarks.suite import get_suite, select_cases
    from diacube.errors import ConfigError

    if quick or only:
        raise ConfigError("not with --suite", field="--quick" if quick else "--only")
    if jobs is not None and scheduler is not None:
        raise ConfigError("give --jobs or --scheduler, not both", field="--scheduler")
    if output is None:
        raise ConfigError("an output folder is required with --suite", field="--output")
    _writable(output, "--output", folder=True)
    jobs = 2 if jobs is None else jobs
    if jobs < 1:
        raise ConfigError(f"must be >= 1, got {jobs}", field="--jobs")
    if trials < 1:
        raise ConfigError(f"must be >= 1, got {trials}", field="--trials")
    selected = select_cases(get_suite(suite), cases)
    from diacube.benchmarks.suite_report import SUMMARY_MD, run_suite

    run = run_suite(suite, selected, trials, output, jobs=jobs, scheduler=scheduler)
    meta = run.meta
    print(
        f"suite {suite}: {meta['n_trials']} trials ({meta['n_failed']} failed) in "
        f"{meta['wall_s']:.1f} s; summary: {output / SUMMARY_MD}"
    )
    if meta["n_failed"]:
        raise typer.Exit(1)


# --- smooth, compare, demo (owner: outputs) --------------------------------------------------
from diacube.app.registry import ESTIMATORS  # light: names only, targets load lazily

ConfigPath = Annotated[Path | None, typer.Option("--config", help="Run config TOML.")]
TopicsPath = Annotated[
    Path | None, typer.Option("--topics", help="Topic map file (TOML or YAML) for this log.")
]
TopicOverrides = Annotated[
    list[str] | None,
    typer.Option("--topic", help="Topic override role=/name (repeatable), e.g. primary=/imu/data."),
]
Jobs = Annotated[
    int | None, typer.Option("--jobs", help="Worker processes (default: min(2, estimators)).")
]
ESTIMATOR_NAMES = ", ".join(ESTIMATORS)
DEMO_SCENARIO = "survey"
DEMO_DURATION_S = 90.0
DEMO_ESTIMATOR = "batch"


def _console():
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=150)


def _summarize(result, prepared, log_path: str) -> dict:
    """The run summary with its diagnostics (camera measurements and thresholds of the run)."""
    from diacube.app.summary import summarize

    return summarize(
        result,
        prepared.log,
        log_path,
        rotations=prepared.rotations,
        diagnostics=prepared.config.diagnostics,
    )


def _print_notes(summary: dict, prefix: str = "", shown: tuple[str, ...] = ()) -> None:
    """The result's warnings (stderr, but for those ``shown`` already), its diagnostic
    findings (stderr, one line each) and one line naming what it cannot observe (stdout)."""
    for line in summary["warnings"]:
        if line not in shown:
            print(f"warning: {prefix}{line}", file=sys.stderr)
    for finding in summary["diagnostics"]["findings"]:
        print(f"diagnostic: {prefix}{finding['severity']}: {finding['line']}", file=sys.stderr)
    if summary["unobservable"]:
        print(f"{prefix}unobservable here (priors kept): {', '.join(summary['unobservable'])}")


def _reader_notes(log) -> None:
    """What ``inspect`` tells about a log, before the work starts: the reader's warnings
    (topic-mapping hints, truncation) on stderr; no primary gyro is an error carrying the
    topic-mapping hint."""
    from diacube.errors import EstimationError

    for line in log.warnings:
        print(f"warning: {line}", file=sys.stderr)
    if log.primary is None or len(log.primary.t_s) == 0:
        hints = [w for w in log.warnings if "--topic" in w]
        message = "log has no primary gyro samples" + (f"; {hints[0]}" if hints else "")
        raise EstimationError(message, log.source or None, "primary")


def _prepare_user_log(
    log: Path, config: Path | None, topics: Path | None, topic: list[str] | None, quiet: bool
):
    """:func:`diacube.app.pipeline.prepare_log` of a user's log with the CLI's config, topic
    mapping and progress flags; the reader's notes printed (:func:`_reader_notes`)."""
    from diacube.app.pipeline import prepare_log

    return prepare_log(
        log,
        config_path=config,
        topics_path=topics,
        topic_overrides=topic,
        progress=not quiet,
        on_read=_reader_notes,
    )


def _write_smooth_outputs(output: Path, summary_json: Path | None, result, log, summary) -> None:
    """OUT.mcap and the summary JSON, both or neither (temp files renamed at the end)."""
    import contextlib

    from diacube.app.summary import write_summary_json
    from diacube.atomic import atomic_path
    from diacube.logs.estimates import write_estimates

    with atomic_path(output) as tmp_out, contextlib.ExitStack() as stack:
        write_estimates(tmp_out, result, log)
        if summary_json is not None:
            tmp_json = stack.enter_context(atomic_path(summary_json))
            write_summary_json(tmp_json, summary)


@app.command()
def smooth(
    log: Annotated[Path, typer.Argument(help="MCAP log.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Output estimates MCAP.")],
    estimator: Annotated[
        str, typer.Option("--estimator", "-e", help=f"Estimator: {ESTIMATOR_NAMES}.")
    ] = "isam2",
    summary_json: Annotated[
        Path | None, typer.Option("--summary-json", help="Write the run summary JSON here.")
    ] = None,
    config: ConfigPath = None,
    topics: TopicsPath = None,
    topic: TopicOverrides = None,
    strict: Annotated[
        bool,
        typer.Option(
            "--strict", help="Exit with status 1 when the diagnostics find anything (outputs kept)."
        ),
    ] = False,
    quiet: Quiet = False,
) -> None:
    """Estimate sensor errors and attitude of a log; write the estimates as MCAP.

    Logs with a camera go through the image frontend first (cached beside the log). After
    the solve, diagnostics test the residuals against the declared noise, each estimate
    against its prior and the scale factors against their plausible range; each finding
    prints as one line (and goes to the summary's "diagnostics").
    """
    from diacube.app.pipeline import check_estimators, run_estimator
    from diacube.app.summary import summary_table
    from diacube.progress import enabled

    _set_quiet(quiet)
    check_estimators([estimator])
    _writable(output, "--output")
    _writable(summary_json, "--summary-json")
    prepared = _prepare_user_log(log, config, topics, topic, quiet)
    if enabled():
        print(f"running {estimator} on {log} ...", file=sys.stderr)
    result = run_estimator(estimator, prepared.log, prepared.rotations, prepared.config)
    summary = _summarize(result, prepared, str(log))
    _write_smooth_outputs(output, summary_json, result, prepared.log, summary)
    _console().print(summary_table(summary))
    _print_notes(summary, shown=prepared.log.warnings)
    print(f"estimates: {output}" + (f", summary: {summary_json}" if summary_json else ""))
    findings = summary["diagnostics"]["findings"]
    if strict and findings:
        print(f"strict: {len(findings)} diagnostic finding(s)", file=sys.stderr)
        raise typer.Exit(1)


def _estimator_names(text: str | None) -> list[str] | None:
    from diacube.app.pipeline import check_estimators

    if text is None:
        return None
    return check_estimators([n.strip() for n in text.split(",") if n.strip()])


def _compare_outputs(out_dir: Path, prepared, results, summaries) -> None:
    """DIR/summary.json, the plots and DIR/report.md, all or nothing."""
    from diacube.app.pipeline import atomic_dir
    from diacube.app.report import write_report
    from diacube.app.summary import write_summary_json

    with atomic_dir(out_dir) as tmp:
        write_summary_json(tmp / "summary.json", {s["estimator"]: s for s in summaries})
        write_report(tmp, prepared.log_path, prepared.log, results, summaries, prepared.rotations)


def _print_comparison(summaries: list[dict], title: str, shown: tuple[str, ...] = ()) -> None:
    from diacube.app.summary import comparison_table

    _console().print(comparison_table(summaries, title))
    for s in summaries:
        _print_notes(s, prefix=f"{s['estimator']}: ", shown=shown)


@app.command()
def compare(
    log: Annotated[Path, typer.Argument(help="MCAP log.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Output folder.")],
    estimators: Annotated[
        str | None,
        typer.Option(
            "--estimators",
            help=f"Comma-separated estimators (default: all that apply): {ESTIMATOR_NAMES}.",
        ),
    ] = None,
    config: ConfigPath = None,
    topics: TopicsPath = None,
    topic: TopicOverrides = None,
    jobs: Jobs = None,
    quiet: Quiet = False,
) -> None:
    """Run several estimators on one log; write summary.json, plots and report.md."""
    from diacube.app.pipeline import applicable_estimators, check_output_dir, run_estimators

    _set_quiet(quiet)
    names = _estimator_names(estimators)
    _check_range(jobs, "--jobs", 1, MAX_JOBS, kind=int)
    check_output_dir(output)
    _writable(output, "--output", folder=True)
    prepared = _prepare_user_log(log, config, topics, topic, quiet)
    names = names or applicable_estimators(prepared.log)
    results = run_estimators(names, prepared, jobs)
    summaries = [_summarize(r, prepared, str(log)) for r in results]
    _compare_outputs(output, prepared, results, summaries)
    _print_comparison(
        summaries, f"{Path(log).name}: {len(names)} estimators", shown=prepared.log.warnings
    )
    print(f"report: {output / 'report.md'}")


@app.command()
def demo(
    duration: Annotated[
        float, typer.Option(help="Simulated duration, s (the default runs in about 2 min).")
    ] = DEMO_DURATION_S,
    output: Annotated[Path, typer.Option("--output", "-o", help="Demo folder.")] = Path(
        "diacube-demo"
    ),
    seed: Annotated[int, typer.Option(help="Random seed of the simulation.")] = 0,
    jobs: Jobs = None,
    quiet: Quiet = False,
) -> None:
    """Simulate the default scenario, smooth it and compare every estimator with truth.

    Writes into the demo folder: the simulated log, the smoothed estimates and summary
    (estimator batch), and compare/ with summary.json, plots and report.md.
    """
    from diacube.app.pipeline import (
        applicable_estimators,
        check_output_dir,
        prepare_log,
        run_estimators,
    )
    from diacube.app.summary import summary_table
    from diacube.atomic import atomic_path
    from diacube.logs.writer import write_log
    from diacube.progress import enabled
    from diacube.sim.simulate import simulate_log

    _set_quiet(quiet)
    _check_range(duration, "--duration", 0.0, MAX_DURATION_S, lo_open=True)
    _check_range(seed, "--seed", 0, MAX_SEED, kind=int)
    _check_range(jobs, "--jobs", 1, MAX_JOBS, kind=int)
    check_output_dir(output)
    _writable(output, "--output", folder=True)
    log_path = output / f"{DEMO_SCENARIO}.mcap"
    if enabled():
        print(f"simulating {DEMO_SCENARIO}, {duration:g} s with images ...", file=sys.stderr)
    sim = simulate_log(DEMO_SCENARIO, duration, seed, images=True, stream_images=True)
    with atomic_path(log_path) as tmp:
        write_log(tmp, sim)
    prepared = prepare_log(log_path, progress=not quiet)
    names = applicable_estimators(prepared.log)
    results = run_estimators(names, prepared, jobs)
    summaries = [_summarize(r, prepared, str(log_path)) for r in results]
    main_result = results[names.index(DEMO_ESTIMATOR)]
    main_summary = summaries[names.index(DEMO_ESTIMATOR)]
    _write_smooth_outputs(
        output / "estimates.mcap",
        output / "summary.json",
        main_result,
        prepared.log,
        main_summary,
    )
    _console().print(summary_table(main_summary))
    _compare_outputs(output / "compare", prepared, results, summaries)
    _print_comparison(summaries, f"{DEMO_SCENARIO}, {duration:g} s: all estimators vs truth")
    print(f"log: {log_path}; estimates: {output / 'estimates.mcap'}")
    print(f"report: {output / 'compare' / 'report.md'}")


# --- inspect, import, allan (owner: logs) ----------------------------------------------------
CsvTimeColumn = Annotated[
    str, typer.Option("--time-column", help="Time column: header name or 0-based index.")
]
CsvTimeUnit = Annotated[str, typer.Option("--time-unit", help="Time unit: s, ms, us or ns.")]
CsvGyro = Annotated[
    str,
    typer.Option("--gyro", help="Gyro x,y,z columns: names or 0-based indices, comma-separated."),
]
CsvGyroUnit = Annotated[str, typer.Option("--gyro-unit", help="Gyro unit: rad/s, deg/s or counts.")]
CsvScale = Annotated[
    float | None, typer.Option("--scale", help="rad/s per count (with --gyro-unit counts).")
]
CsvOffset = Annotated[
    float, typer.Option("--offset", help="Zero-rate count (with --gyro-unit counts).")
]
CsvDelimiter = Annotated[str, typer.Option("--delimiter", help="Field separator, or 'whitespace'.")]


def _csv_format(
    time_column, time_unit, gyro, gyro_unit, scale, offset, delimiter, sample_convention="hold"
):
    from diacube.logs.csv_import import CsvFormat, parse_column

    _check_range(scale, "--scale", 0.0, lo_open=True)
    _check_range(offset, "--offset")
    columns = tuple(parse_column(c) for c in gyro.split(","))
    if len(columns) != 3:
        from diacube.errors import ConfigError

        raise ConfigError(f"expected three columns, got {gyro!r}", field="--gyro")
    delimiter = {"\\t": "\t", "tab": "\t"}.get(delimiter, delimiter)
    return CsvFormat(
        time_column=parse_column(time_column),
        time_unit=time_unit,
        gyro_columns=columns,
        gyro_unit=gyro_unit,
        scale=scale,
        offset=offset,
        delimiter=delimiter,
        sample_convention=sample_convention,
    )


@app.command()
def inspect(
    log: Annotated[Path, typer.Argument(help="MCAP log or rosbag2 folder.")],
    topics: TopicsPath = None,
    topic: TopicOverrides = None,
) -> None:
    """Topics, types, counts, rates, durations, gaps, skipped samples and metadata of a log."""
    from diacube.logs.inspection import inspect_report
    from diacube.logs.topics import resolve_topic_map

    print(inspect_report(log, resolve_topic_map(topics, topic)))


import_app = typer.Typer(
    help="Import third-party recordings as diacube MCAP logs.",
    no_args_is_help=True,
    rich_markup_mode=None,
)
app.add_typer(import_app, name="import")


@import_app.command("euroc")
def import_euroc_cmd(
    folder: Annotated[Path, typer.Argument(help="EuRoC/ASL folder (holding mav0/).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Output MCAP log.")],
    quiet: Quiet = False,
) -> None:
    """EuRoC/ASL folder (imu0, cam0, ground truth) -> diacube log."""
    from diacube.logs.euroc import import_euroc
    from diacube.logs.writer import write_log

    _set_quiet(quiet)
    _writable(output, "--output")
    log = import_euroc(folder)
    write_log(output, log)
    _print_import(log, output)


@import_app.command("csv")
def import_csv_cmd(
    file: Annotated[Path, typer.Argument(help="Gyro CSV or whitespace-separated text file.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Output MCAP log.")],
    time_column: CsvTimeColumn = "0",
    time_unit: CsvTimeUnit = "s",
    gyro: CsvGyro = "1,2,3",
    gyro_unit: CsvGyroUnit = "rad/s",
    scale: CsvScale = None,
    offset: CsvOffset = 0.0,
    delimiter: CsvDelimiter = ",",
    sample_convention: Annotated[
        str,
        typer.Option(
            help="A rate stamped t[k] is: hold (constant over [t[k], t[k+1])), instant (at "
            "t[k]) or previous (mean over (t[k-1], t[k]])."
        ),
    ] = "hold",
    quiet: Quiet = False,
) -> None:
    """Gyro text file (time + three rate columns) -> diacube log with primaries only."""
    from diacube.logs.csv_import import read_gyro_csv
    from diacube.logs.writer import write_log

    _set_quiet(quiet)
    _writable(output, "--output")
    fmt = _csv_format(
        time_column, time_unit, gyro, gyro_unit, scale, offset, delimiter, sample_convention
    )
    log = read_gyro_csv(file, fmt)
    write_log(output, log)
    _print_import(log, output)


def _print_import(log, output: Path) -> None:
    parts = []
    for name, stream in (
        ("primary", log.primary),
        ("secondary", log.secondary),
        ("camera", log.camera),
        ("truth", log.truth),
    ):
        if stream is not None:
            parts.append(f"{name} {len(stream.t_s)}")
    for key, count in sorted(log.skipped.items()):
        print(f"skipped: {key}: {count}", file=sys.stderr)
    for line in log.warnings:
        print(f"warning: {line}", file=sys.stderr)
    print(f"wrote {output}: {', '.join(parts)} samples, {log.duration_s:.3f} s")


export_app = typer.Typer(
    help="Export estimates for other tools.", no_args_is_help=True, rich_markup_mode=None
)
app.add_typer(export_app, name="export")


@export_app.command("tum")
def export_tum_cmd(
    estimates: Annotated[Path, typer.Argument(help="Estimates MCAP (diacube smooth -o).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Output TUM text file.")],
    truth: Annotated[
        Path | None, typer.Option(help="Input log: also write its truth attitude.")
    ] = None,
    truth_output: Annotated[
        Path | None,
        typer.Option(help="TUM file of the truth (default: OUTPUT's name + _truth.txt)."),
    ] = None,
) -> None:
    """Attitude as a TUM trajectory (zero position), for evo_ape / evo_traj."""
    from diacube.app.export import estimate_tum, truth_tum, write_tum
    from diacube.logs.estimates import read_estimates, read_estimates_t0_ns
    from diacube.logs.reader import read_log

    _writable(output, "--output")
    lines = estimate_tum(read_estimates(estimates), read_estimates_t0_ns(estimates))
    truth_lines = None
    if truth is not None:
        truth_output = truth_output or output.with_name(f"{output.stem}_truth.txt")
        _writable(truth_output, "--truth-output")
        truth_lines = truth_tum(read_log(truth))
    write_tum(output, lines)
    print(f"wrote {output}: {len(lines)} poses")
    if truth_lines is not None:
        write_tum(truth_output, truth_lines)
        print(f"wrote {truth_output}: {len(truth_lines)} poses")
    print("attitude only (zero position); rotation about the Earth's axis: prior only")


@app.command()
def allan(
    log: Annotated[Path, typer.Argument(help="MCAP log, rosbag2 folder, or gyro CSV/text file.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Output folder.")],
    segment: Annotated[
        str | None,
        typer.Option("--segment", help="START:END in log seconds (either may be empty)."),
    ] = None,
    topics: TopicsPath = None,
    topic: TopicOverrides = None,
    time_column: CsvTimeColumn = "0",
    time_unit: CsvTimeUnit = "s",
    gyro: CsvGyro = "1,2,3",
    gyro_unit: CsvGyroUnit = "rad/s",
    scale: CsvScale = None,
    offset: CsvOffset = 0.0,
    delimiter: CsvDelimiter = ",",
    quiet: Quiet = False,
) -> None:
    """Overlapping Allan deviation per gyro axis: fitted noise terms, allan.png, noise.toml.

    noise.toml holds [sensors.primary] / [sensors.secondary] for `diacube smooth --config`.
    """
    from diacube.logs.allan_report import allan_analysis, parse_segment, write_allan_outputs
    from diacube.logs.csv_import import read_gyro_csv
    from diacube.logs.reader import open_log
    from diacube.logs.topics import resolve_topic_map

    _set_quiet(quiet)
    _writable(output, "--output", folder=True)
    window = parse_segment(segment)
    if log.is_dir() or log.suffix.lower() == ".mcap":
        data = open_log(log, resolve_topic_map(topics, topic))
    else:
        fmt = _csv_format(time_column, time_unit, gyro, gyro_unit, scale, offset, delimiter)
        data = read_gyro_csv(log, fmt)
    analysis = allan_analysis(data, window)
    write_allan_outputs(analysis, output)
    for line in analysis.notes:
        print(f"note: {line}", file=sys.stderr)
    print(analysis.table())
    print(f"wrote {output / 'allan.png'} and {output / 'noise.toml'}")


# --- frontend (owner: frontend) --------------------------------------------------------------
@app.command()
def frontend(
    log: Annotated[Path, typer.Argument(help="MCAP log with camera frames.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Output rotations MCAP.")],
    config: Annotated[
        Path | None, typer.Option("--config", help="Run config TOML ([frontend] section).")
    ] = None,
    topics: TopicsPath = None,
    topic: TopicOverrides = None,
    quiet: Quiet = False,
) -> None:
    """Run the image frontend alone: relative rotations, confidence and reasons as MCAP,
    plus a PNG plot of confidence and rotation error (where truth exists) beside OUTPUT."""
    from collections import Counter
    from dataclasses import asdict

    import numpy as np

    from diacube.app.config import RunConfig, load_config
    from diacube.app.frontend_evaluation import expected_from_truth, rotation_errors
    from diacube.app.frontend_plot import plot_rotations
    from diacube.errors import EstimationError
    from diacube.frontend.pipeline import FrontendTiming
    from diacube.frontend.segments import run_segmented
    from diacube.logs.reader import read_log_scan
    from diacube.logs.rotations_mcap import write_rotations_mcap
    from diacube.logs.topics import resolve_topic_map
    from diacube.units import DEG

    _set_quiet(quiet)
    _writable(output, "--output")
    _writable(output.with_suffix(".png"), "--output")
    run_config = load_config(config) if config is not None else RunConfig()
    topic_map = resolve_topic_map(topics, topic)
    data, scan = read_log_scan(log, topic_map)
    for line in data.warnings:
        print(f"warning: {line}", file=sys.stderr)
    if data.camera is None:
        raise EstimationError(
            "log has no camera frames" + _camera_hint(scan), str(log), topic_map.camera_image
        )
    timing = FrontendTiming()
    rotations = run_segmented(data.camera, run_config.frontend, progress=not quiet, timing=timing)
    errors = None
    if data.truth is not None and len(data.truth.t_s) > 1:
        errors = rotation_errors(rotations, expected_from_truth(rotations, data))
    plot = output.with_suffix(".png")
    write_rotations_mcap(output, rotations, asdict(run_config.frontend), data.t0_ns)
    plot_rotations(plot, rotations, errors)
    counts = Counter(r or "accepted" for r in rotations.reason)
    print(f"{len(rotations)} test images: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    n = max(timing.frames, 1)
    print(
        f"time per frame: decode {1e3 * timing.decode_s / n:.2f} ms, "
        f"frontend {1e3 * timing.process_s / n:.2f} ms"
    )
    if errors is not None and rotations.accepted.any():
        acc = rotations.accepted
        perp = np.median(np.abs(errors[acc, :2])) / DEG
        axial = np.median(np.abs(errors[acc, 2])) / DEG
        print(f"median error vs truth: perpendicular {perp:.4f} deg, axial {axial:.4f} deg")
    print(f"rotations: {output}, plot: {plot}")


def _camera_hint(scan) -> str:
    """'; CompressedImage topics in the log: ... (map one with --topic camera_image=...)'."""
    images = sorted(
        name
        for name, data in scan.topics.items()
        if (data.schema_name or "").endswith("CompressedImage")
    )
    if not images:
        return ""
    return (
        f"; CompressedImage topics in the log: {', '.join(images)} "
        f"(map one with --topic camera_image={images[0]})"
    )


def _command_name(argv: list[str]) -> str:
    words = [a for a in argv if not a.startswith("-")][:2]
    if words[:1] == ["import"]:
        return " ".join(words)
    return words[0] if words else ""


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app; DiacubeError and bad flags become one line and exit code 2,
    Ctrl-C one line and exit code 130."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        code = app(args=argv, prog_name="diacube", standalone_mode=False)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except DiacubeError as exc:
        print(f"error: {exc.one_line()}", file=sys.stderr)
        return 2
    except ClickException as exc:
        print(f"error: {' '.join(exc.format_message().split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        code = EXIT_INTERRUPTED
    if code == EXIT_INTERRUPTED:
        name = _command_name(argv)
        print(
            f"interrupted: diacube {name}: stopped by Ctrl-C, no output written".replace("  ", " "),
            file=sys.stderr,
        )
        _exit_now_if_workers_linger(code)
    return code if isinstance(code, int) else 0


def _exit_now_if_workers_linger(code: int) -> None:
    """After Ctrl-C, stop worker processes and exit at once when they or worker-pool threads
    are still alive (interpreter exit would join them, waiting for the estimators to end);
    the outputs were already cleaned up."""
    import multiprocessing
    import os
    import threading

    workers = multiprocessing.active_children()
    for worker in workers:
        worker.kill()
    lingering = [
        t
        for t in threading.enumerate()
        if t is not threading.current_thread() and not t.daemon and t.is_alive()
    ]
    if workers or lingering:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
