"""The one-way layer contract: every module imports only its own package and the layers below.

    diacube (core) <- factors | logs | sim | frontend <- graph | ekf <- app <- benchmarks

Packages on one line are independent of each other (``|``). The checker walks the AST of
every module (static imports and imports inside functions alike), so an upward import
fails ``.ci/run``. The one allowed exception is the ``diacube bench`` command, which loads
:mod:`diacube.benchmarks` inside the command (the benchmarks sit above the application).
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

LAYERS: tuple[tuple[str, ...], ...] = (
    ("diacube",),
    ("factors", "logs", "sim", "frontend"),
    ("graph", "ekf"),
    ("app",),
    ("benchmarks",),
)
"""Folders from the bottom up; each maps to ``diacube.<folder>`` (the core to ``diacube``)."""

ALLOWED = {("app/cli.py", "benchmarks")}
"""(file, imported folder) pairs allowed to go upward, with the reason in the docstring."""


def package_of(module: str) -> str | None:
    """The folder of an imported ``diacube.*`` module name, or None for third-party modules."""
    parts = module.split(".")
    if parts[0] != "diacube":
        return None
    folders = {f for layer in LAYERS for f in layer}
    return parts[1] if len(parts) > 1 and parts[1] in folders else "diacube"


def imports_of(source: str) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in ``source``, function bodies included."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            found += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return found


def layer_violations(root: Path) -> list[str]:
    """Every import under ``root`` that goes up or sideways, once per line: ``file:line: a -> b``."""
    rank = {f: (i, f) for i, layer in enumerate(LAYERS) for f in layer}
    problems = []
    for folder, (level, _) in rank.items():
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            for line, module in imports_of(path.read_text()):
                target = package_of(module)
                if target is None or target == folder or (rel, target) in ALLOWED:
                    continue
                if rank[target][0] >= level:
                    problems.append(f"{rel}:{line}: {folder} -> {target}")
    return sorted(set(problems))


def test_no_module_imports_upward_or_sideways():
    problems = layer_violations(REPO)
    assert not problems, "layer contract broken:\n" + "\n".join(problems)


@pytest.mark.parametrize(
    ("folder", "source", "expected"),
    [
        ("diacube", "from diacube.graph.run import run_batch\n", "diacube -> graph"),
        ("logs", "def f():\n    import diacube.frontend.pipeline\n", "logs -> frontend"),
        ("graph", "from diacube.app.config import RunConfig\n", "graph -> app"),
        ("ekf", "from diacube.graph import keys\n", "ekf -> graph"),
    ],
)
def test_checker_catches_an_upward_import(tmp_path, folder, source, expected):
    for layer in LAYERS:
        for f in layer:
            (tmp_path / f).mkdir()
            (tmp_path / f / "__init__.py").write_text("import numpy\nfrom diacube import units\n")
    (tmp_path / folder / "bad.py").write_text(source)
    problems = layer_violations(tmp_path)
    assert len(problems) == 1 and expected in problems[0], problems


def test_every_package_folder_is_in_a_layer():
    folders = {p.parent.name for p in REPO.glob("*/__init__.py")}
    assert folders == {f for layer in LAYERS for f in layer}
