"""``diacube compare``: several estimators on one log, process pool, summary.json, plots,
report.md, all-or-nothing output folder."""

import json

import numpy as np
import pytest

import diacube.app.report
from diacube.app.cli import main
from diacube.app.pipeline import applicable_estimators
from diacube.logs.writer import write_log
from diacube.sim.simulate import simulate_log

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 20_000
ESTIMATORS = ("primaries-only", "diacube-only")
SCALE_REDUCTION = 10.0
"""diacube-only must bring every scale-factor error below its prior sigma / this (patent's
table: primaries + secondary correct the scale factors)."""


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    log = simulate_log("survey", 120.0, seed=21, images=False, progress=False)
    write_log(d / "survey.mcap", log)
    return log, d / "survey.mcap"


def _no_staging_left(folder):
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_compare_runs_in_a_pool_and_writes_report(survey, tmp_path, capsys):
    log, path = survey
    out = tmp_path / "cmp"
    code = main(
        ["compare", str(path), "--estimators", ",".join(ESTIMATORS)]
        + ["-o", str(out), "--jobs", "2", "-q"]
    )
    assert code == 0
    _no_staging_left(tmp_path)
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary) == list(ESTIMATORS)
    truth_s = np.array(log.truth.errors.scale_factor_ppm)
    err = {
        name: np.abs(np.array(s["scale_factor_ppm"]["estimate"]) - truth_s)
        for name, s in summary.items()
    }
    prior_ppm = log.sensors.primary.scale_factor_sigma_ppm
    assert np.all(err["diacube-only"] < prior_ppm / SCALE_REDUCTION), err
    assert np.allclose(err["primaries-only"], np.abs(truth_s))
    drift = summary["primaries-only"]["drift_dph"]
    assert np.allclose(drift["estimate"], 0.0) and drift["truth"] is not None
    for name in ("attitude_error.png", "sensor_errors.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > MIN_PNG_BYTES, name
    md = (out / "report.md").read_text()
    assert "](attitude_error.png)" in md and "](sensor_errors.png)" in md
    assert all(f"| {name} |" in md for name in ESTIMATORS)
    stdout = capsys.readouterr().out
    assert all(name in stdout for name in ESTIMATORS) and "report:" in stdout


def test_default_estimators_are_those_that_apply(survey):
    log, _ = survey
    names = applicable_estimators(log)
    assert "camera-primaries" not in names  # no camera in this log
    assert {"isam2", "batch", "ekf", "diacube-only", "primaries-only"} <= set(names)


def test_unknown_estimator_writes_nothing(survey, tmp_path, capsys):
    _, path = survey
    code = main(["compare", str(path), "--estimators", "ekf,nope", "-o", str(tmp_path / "c")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown estimator 'nope'" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_failure_while_writing_leaves_no_folder(survey, tmp_path, monkeypatch):
    _, path = survey

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(diacube.app.report, "plot_sensor_errors", broken)
    out = tmp_path / "cmp"
    with pytest.raises(RuntimeError, match="disk full"):
        main(["compare", str(path), "--estimators", "primaries-only", "-o", str(out), "-q"])
    assert list(tmp_path.iterdir()) == []


def test_rerun_into_an_existing_folder_replaces_its_files(survey, tmp_path):
    _, path = survey
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "summary.json").write_text("old")
    (out / "notes.txt").write_text("mine")
    code = main(["compare", str(path), "--estimators", "primaries-only", "-o", str(out), "-q"])
    assert code == 0
    assert list(json.loads((out / "summary.json").read_text())) == ["primaries-only"]
    assert (out / "notes.txt").read_text() == "mine"
    _no_staging_left(tmp_path)
