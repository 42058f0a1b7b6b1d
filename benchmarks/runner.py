"""``diacube bench``: run every ``benchmarks/bench_<topic>.py`` and record the figures.

Each bench module exposes ``run(quick: bool = False) -> list[BenchRow]``. The runner prints
speed/memory rows apart from accuracy rows, and writes ``results.json`` with the package
versions, CPU count and git SHA, so figures from different machines can be told apart.
"""

import contextlib
import importlib
import json
import os
import pkgutil
import platform
import subprocess
import sys
import time
from dataclasses import asdict
from importlib import metadata
from pathlib import Path

from diacube.atomic import atomic_path
from diacube.benchmarks.rows import BenchRow

VERSIONED_PACKAGES = (
    "diacube",
    "gtsam",
    "numpy",
    "scipy",
    "opencv-python-headless",
    "pycolmap",
    "mcap",
    "mcap-ros2-support",
)


def available_benches() -> list[str]:
    """Topics of the bench modules shipped in ``diacube.benchmarks``."""
    import diacube.benchmarks as pkg

    return sorted(
        m.name.removeprefix("bench_")
        for m in pkgutil.iter_modules(pkg.__path__)
        if m.name.startswith("bench_")
    )


def run_benches(
    topics: list[str], quick: bool, quiet: bool = False
) -> tuple[list[BenchRow], dict[str, float]]:
    """Run the named benches; returns all rows and each bench's wall time (s).

    What a bench prints while it runs is progress, not the result (the tables of
    :func:`print_rows` are): it goes to stderr, or nowhere with ``quiet``, so the figures
    are printed once.
    """
    rows: list[BenchRow] = []
    wall_s: dict[str, float] = {}
    for topic in topics:
        module = importlib.import_module(f"diacube.benchmarks.bench_{topic}")
        t0 = time.perf_counter()
        with contextlib.ExitStack() as stack:
            sink = stack.enter_context(open(os.devnull, "w")) if quiet else sys.stderr
            stack.enter_context(contextlib.redirect_stdout(sink))
            rows.extend(module.run(quick=quick))
        wall_s[topic] = time.perf_counter() - t0
    return rows, wall_s


def environment() -> dict:
    """Versions, CPU count and git SHA of this run."""
    versions = {}
    for name in VERSIONED_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        sha = None
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "git_sha": sha,
        "versions": versions,
    }


def write_results(path: Path, rows: list[BenchRow], wall_s: dict[str, float], quick: bool) -> None:
    """Write ``results.json`` atomically."""
    payload = {
        "environment": environment(),
        "quick": quick,
        "bench_wall_s": wall_s,
        "rows": [{**asdict(r), "passed": r.passed} for r in rows],
    }
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2) + "\n")


WIDTH_OFF_TERMINAL = 200
"""Table width when stdout is not a terminal (a file or a pipe: nothing to fit)."""


def print_rows(rows: list[BenchRow]) -> None:
    """Print speed/memory rows and accuracy rows as two tables, fitted to the terminal:
    bench and figure names are never cut (the note column wraps instead)."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if not console.is_terminal:
        console = Console(width=WIDTH_OFF_TERMINAL)
    for title, kinds in (("speed and memory", {"speed", "memory"}), ("accuracy", {"accuracy"})):
        selected = [r for r in rows if r.kind in kinds]
        if not selected:
            continue
        table = Table(title=title)
        for col in ("bench", "name", "value", "unit", "target", "ok"):
            table.add_column(col, no_wrap=True)
        table.add_column("note", overflow="fold", ratio=1)
        for r in selected:
            target = "" if r.target is None else f"{r.comparison} {r.target:g}"
            ok = {None: "", True: "yes", False: "NO"}[r.passed]
            table.add_row(r.bench, r.name, f"{r.value:.4g}", r.unit, target, ok, r.note)
        console.print(table)
