"""The distribution maps every top-level folder into ``diacube.*`` and installs nothing bare."""

import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]


def _setuptools_config() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_package_folder_is_listed_and_mapped():
    cfg = _setuptools_config()
    packages, package_dir = set(cfg["packages"]), cfg["package-dir"]
    folders = {p.parent for p in ROOT.glob("*/__init__.py")} | {
        p.parent for p in ROOT.glob("*/*/__init__.py") if ".venv" not in p.parts
    }
    mapped = {ROOT / folder: name for name, folder in package_dir.items()}
    for folder in folders:
        if folder.name in {"tests", ".venv"} or ".venv" in folder.parts:
            continue
        assert folder in mapped, f"{folder.relative_to(ROOT)} has __init__.py but no package-dir"
        assert mapped[folder] in packages, (
            f"{mapped[folder]} missing from [tool.setuptools].packages"
        )


@pytest.mark.parametrize(
    "bare", ["graph", "factors", "frontend", "logs", "ekf", "sim", "benchmarks"]
)
def test_bare_top_level_modules_are_not_importable(bare):
    import importlib.util

    spec = importlib.util.find_spec(bare)
    assert spec is None or ROOT not in Path(spec.origin or "/").parents, (
        f"bare '{bare}' resolves to the repo: {spec.origin}"
    )


def test_console_entry_point_runs_help():
    from diacube.app.cli import main

    assert main(["--help"]) == 0
