"""Diagnostics through the CLI: summary.json ``diagnostics``, one line per finding on the
terminal, ``smooth --strict``; the unobservable list follows what each estimator estimates."""

import dataclasses
import json

import numpy as np
import pytest

from diacube.app.cli import main
from diacube.app.config import RunConfig
from diacube.app.pipeline import run_estimator
from diacube.logs.writer import write_log
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

LOG_S = 40.0


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("diag")
    log = simulate_log("survey", LOG_S, seed=6, images=False, progress=False)
    n = len(log.secondary.t_s)
    wrong = dataclasses.replace(log.secondary, omega_h_radps=log.primary.omega_b_radps[:n, 1])
    paths = {"good": d / "good.mcap", "bad": d / "bad.mcap"}
    write_log(paths["good"], log)
    write_log(paths["bad"], dataclasses.replace(log, secondary=wrong))
    return log, paths


def test_healthy_log_strict_passes_and_summary_has_diagnostics(logs, tmp_path, capsys):
    _, paths = logs
    out, js = tmp_path / "e.mcap", tmp_path / "s.json"
    args = ["smooth", str(paths["good"]), "-e", "batch", "-o", str(out), "--summary-json", str(js)]
    assert main([*args, "--strict", "-q"]) == 0
    assert "diagnostic:" not in capsys.readouterr().err
    d = json.loads(js.read_text())["diagnostics"]
    assert d["passed"] is True and d["findings"] == []
    assert set(d["families"]) == {"delta"}
    assert 0.8 < d["families"]["delta"]["rms_ratio"] < 1.2
    assert len(d["families"]["delta"]["segments"]) == d["thresholds"]["segments"]
    assert set(d["priors"]) >= {"scale_factor_x", "drift_z", "secondary_scale_factor"}


@pytest.mark.parametrize("estimator", ["batch", "ekf"])
def test_wrong_axis_secondary_strict_fails_after_writing(logs, tmp_path, capsys, estimator):
    _, paths = logs
    out, js = tmp_path / "e.mcap", tmp_path / "s.json"
    args = ["smooth", str(paths["bad"]), "-e", estimator, "-o", str(out), "--summary-json", str(js)]
    assert main([*args, "-q"]) == 0
    err = capsys.readouterr().err.splitlines()
    lines = [ln for ln in err if ln.startswith("diagnostic: ")]
    assert lines and any(
        "secondary gyro" in ln or "outside the model's range" in ln for ln in lines
    )
    findings = json.loads(js.read_text())["diagnostics"]["findings"]
    assert [f"diagnostic: {f['severity']}: {f['line']}" for f in findings] == lines
    assert main([*args, "-q", "--strict"]) == 1
    captured = capsys.readouterr()
    assert f"strict: {len(findings)} diagnostic finding(s)" in captured.err
    if any(f["kind"] == "range" for f in findings):
        assert "(out of range)" in captured.out
    assert out.exists() and js.exists()


@pytest.mark.parametrize(
    ("estimator", "camera", "kept"),
    [
        ("ekf", True, {"s_h", "b_h", "f_e"}),
        ("ekf-fig5", True, set()),
        ("camera-primaries", True, {"s_h", "b_h", "f_e"}),
        ("diacube-only", False, {"f_e", "s_h", "b_g_perp_secondary_axis"}),
        ("batch", True, set()),
        ("primaries-only", True, {"s", "b_g", "s_h", "b_h", "f_e"}),
    ],
)
def test_unobservable_follows_what_is_estimated(logs, estimator, camera, kept):
    log, _ = logs
    rotations = truth_fed_rotations(log, seed=1) if camera else None
    result = run_estimator(estimator, log, rotations, RunConfig())
    assert kept <= set(result.unobservable), result.unobservable
    if not kept:
        assert not {"s", "b_g", "s_h", "b_h", "f_e"} & set(result.unobservable)
    kf = result.keyframes
    if "f_e" in result.unobservable:
        assert kf.f_e[-1] == 0.0 and np.sqrt(kf.var_f_e[-1]) > 0
