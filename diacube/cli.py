"""The ``diacube`` command line: one typer app, one thin command per job.

Commands parse flags, call library functions and print; heavy imports stay inside the
commands so ``diacube --help`` is fast. Errors derived from DiacubeError print as one line
``error: <file>: <field>: <message>`` and exit with status 2.
"""

import sys
from pathlib import Path
from typing import Annotated

import typer

from diacube.errors import DiacubeError

app = typer.Typer(
    name="diacube",
    help="Gyro attitude maintenance: primary MEMS triad + secondary gyro + camera.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")]


def _set_quiet(quiet: bool) -> None:
    from diacube.progress import set_quiet

    set_quiet(quiet)


@app.callback()
def _root() -> None:
    """Gyro attitude maintenance: primary MEMS triad + secondary gyro + camera."""


# --- simulate (owner: sim) -------------------------------------------------------------------
@app.command()
def simulate(
    output: Annotated[Path | None, typer.Option("--output", "-o", help="Output MCAP log.")] = None,
    scenario: Annotated[str, typer.Option(help="Scenario name (see --list).")] = "survey",
    duration: Annotated[float, typer.Option(help="Duration, s.")] = 600.0,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    list_scenarios: Annotated[
        bool, typer.Option("--list", help="List scenarios and exit.")
    ] = False,
    quiet: Quiet = False,
) -> None:
    """Simulate a scenario and write it as an MCAP log."""
    raise DiacubeError("not implemented yet", field="simulate")


# --- bench (owner: coordinator) --------------------------------------------------------------
@app.command()
def bench(
    quick: Annotated[bool, typer.Option("--quick", help="Shorter logs, fewer repeats.")] = False,
    only: Annotated[str | None, typer.Option(help="Comma-separated bench topics.")] = None,
    output: Annotated[Path, typer.Option("--output", "-o", help="Results JSON.")] = Path(
        "results.json"
    ),
    quiet: Quiet = False,
) -> None:
    """Run the benchmarks (speed, memory, accuracy) and write results.json."""
    from diacube.benchmarks.runner import available_benches, print_rows, run_benches, write_results
    from diacube.errors import ConfigError

    _set_quiet(quiet)
    topics = available_benches()
    if only:
        wanted = [t.strip() for t in only.split(",") if t.strip()]
        unknown = [t for t in wanted if t not in topics]
        if unknown:
            raise ConfigError(
                f"unknown bench {unknown[0]!r} (choose from {', '.join(topics)})", field="--only"
            )
        topics = wanted
    rows, wall_s = run_benches(topics, quick)
    print_rows(rows)
    write_results(output, rows, wall_s, quick)
    failed = [r for r in rows if r.passed is False]
    print(f"{len(rows)} figures, {len(failed)} target(s) missed; written to {output}")
    if failed:
        raise typer.Exit(1)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turn DiacubeError into a one-line error and exit code 2."""
    try:
        app(args=argv, prog_name="diacube")
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except DiacubeError as exc:
        print(f"error: {exc.one_line()}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
