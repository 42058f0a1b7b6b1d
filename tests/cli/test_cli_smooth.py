"""``diacube smooth``: real MCAP logs in tmp_path, exit codes, summary JSON, one-line errors,
no partial output."""

import dataclasses
import json

import numpy as np
import pytest

from diacube.app.cli import main
from diacube.logs.estimates import read_estimates
from diacube.logs.writer import write_log
from diacube.sim.simulate import simulate_log

SURVEY_DURATION_S = 150.0
SCALE_REDUCTION = 10.0
"""The scale-factor error must end below the prior sigma divided by this."""
ESTIMATOR = "ekf"
"""Estimator of the error-path tests (fast)."""
SMOOTHER = "batch"


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A 2.5-min survey (primaries, secondary, truth; no images), its copy without truth,
    and a primaries-only copy without truth (a third-party IMU recording)."""
    d = tmp_path_factory.mktemp("logs")
    log = simulate_log("survey", SURVEY_DURATION_S, seed=11, images=False, progress=False)
    paths = {
        "survey": d / "survey.mcap",
        "no_truth": d / "no_truth.mcap",
        "imu_only": d / "imu_only.mcap",
    }
    write_log(paths["survey"], log)
    write_log(paths["no_truth"], dataclasses.replace(log, truth=None))
    write_log(paths["imu_only"], dataclasses.replace(log, truth=None, secondary=None))
    return log, paths


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def _only(folder, names):
    """The folder holds exactly ``names`` (no temp files left behind)."""
    assert sorted(p.name for p in folder.iterdir()) == sorted(names)


def test_smooth_writes_estimates_and_summary_that_beat_the_prior(logs, tmp_path, capsys):
    log, paths = logs
    out, js = tmp_path / "est.mcap", tmp_path / "s.json"
    code = main(
        ["smooth", str(paths["survey"]), "-e", SMOOTHER, "-o", str(out)]
        + ["--summary-json", str(js), "--quiet"]
    )
    assert code == 0
    _only(tmp_path, ["est.mcap", "s.json"])
    s = json.loads(js.read_text())
    assert s["estimator"] == SMOOTHER and s["log"] == str(paths["survey"])
    assert s["duration_s"] == pytest.approx(SURVEY_DURATION_S, abs=0.01)
    truth = np.array(s["scale_factor_ppm"]["truth"])
    err = np.abs(np.array(s["scale_factor_ppm"]["estimate"]) - truth)
    prior_ppm = log.sensors.primary.scale_factor_sigma_ppm
    assert np.all(err < prior_ppm / SCALE_REDUCTION), f"|error| {err} ppm, prior {prior_ppm} ppm"
    assert s["attitude_error_deg"]["angle"]["rms"] > 0
    assert s["relative_attitude_error_deg"]["angle"]["rms"] > 0
    assert s["unobservable_direction"]["sigma_deg"]["final"] > 0
    back = read_estimates(out)
    assert back.estimator == SMOOTHER and len(back.t_gyro_s) == len(log.primary.t_s)
    stdout = capsys.readouterr().out
    assert "scale factor x (ppm)" in stdout and "attitude error angle" in stdout
    assert "observable only through the initial attitude" in " ".join(stdout.split())


def test_smooth_without_truth_has_null_truth_fields(logs, tmp_path):
    _, paths = logs
    js = tmp_path / "s.json"
    code = main(
        ["smooth", str(paths["no_truth"]), "-e", ESTIMATOR, "-q"]
        + ["-o", str(tmp_path / "e.mcap"), "--summary-json", str(js)]
    )
    assert code == 0
    s = json.loads(js.read_text())
    assert s["attitude_error_deg"] is None
    assert s["scale_factor_ppm"]["truth"] is None and s["drift_dph"]["truth"] is None


def test_primaries_only_log_smooths_and_names_what_is_unobservable(logs, tmp_path, capsys):
    _, paths = logs
    js = tmp_path / "s.json"
    code = main(
        ["smooth", str(paths["imu_only"]), "-e", ESTIMATOR, "-q"]
        + ["-o", str(tmp_path / "e.mcap"), "--summary-json", str(js)]
    )
    assert code == 0
    s = json.loads(js.read_text())
    assert s["unobservable"], "an IMU-only log cannot observe the scale factors"
    lines = [x for x in capsys.readouterr().out.splitlines() if x.startswith("unobservable")]
    assert len(lines) == 1 and all(term in lines[0] for term in s["unobservable"])
    prior = logs[0].sensors.primary.scale_factor_sigma_ppm
    np.testing.assert_allclose(s["scale_factor_ppm"]["sigma"], prior, rtol=0.05)


@pytest.mark.parametrize(
    "case, args, message",
    [
        ("unknown estimator", ["-e", "kalman"], "choose from isam2, fixed-lag, batch"),
        ("missing log", ["-e", ESTIMATOR, "--log-missing"], "file not found"),
        ("corrupt log", ["-e", ESTIMATOR, "--log-corrupt"], "corrupt.mcap"),
        ("bad config", ["-e", ESTIMATOR, "--config-bad"], "unknown key"),
        ("bad topic", ["-e", ESTIMATOR, "--topic", "gyro=/imu"], "unknown topic role"),
        ("mapped away", ["-e", ESTIMATOR, "--topic", "primary=/nothing"], "primary"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    logs, tmp_path, capsys, case, args, message
):
    _, paths = logs
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    log_path = str(paths["survey"])
    if "--log-missing" in args:
        args.remove("--log-missing")
        log_path = str(tmp_path / "missing.mcap")
    if "--log-corrupt" in args:
        args.remove("--log-corrupt")
        corrupt = tmp_path / "corrupt.mcap"
        corrupt.write_bytes(np.random.default_rng(0).bytes(5000))
        log_path = str(corrupt)
    if "--config-bad" in args:
        args.remove("--config-bad")
        cfg = tmp_path / "bad.toml"
        cfg.write_text("[smoother]\nno_such_option = 1\n")
        args += ["--config", str(cfg)]
    code = main(
        ["smooth", log_path, *args, "-q"]
        + ["-o", str(out_dir / "e.mcap"), "--summary-json", str(out_dir / "s.json")]
    )
    assert code == 2, case
    line = _one_error_line(capsys)
    assert message in line, line
    _only(out_dir, [])


def test_output_that_is_a_folder_is_refused(logs, tmp_path, capsys):
    _, paths = logs
    code = main(["smooth", str(paths["survey"]), "-e", ESTIMATOR, "-o", str(tmp_path), "-q"])
    assert code == 2
    assert "is a folder" in _one_error_line(capsys)
