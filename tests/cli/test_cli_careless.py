"""Careless commands: every one gets one line naming the option or path, exit 2 (130 for
Ctrl-C), and nothing written."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from diacube.app.cli import MAX_DURATION_S, main
from diacube.logs.writer import write_log
from diacube.sensors import SensorSpec
from diacube.sim.simulate import simulate_log
from diacube.streams import Log, PrimaryGyro

INTERRUPT_AFTER_S = 4.0
"""Ctrl-C this long after the start of a long simulation (imports take ~2 s)."""
CHILD = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from diacube.app.cli import main; sys.exit(main(sys.argv[1:]))"
)
"""The CLI in a child process that takes SIGINT as a terminal's Ctrl-C even when this
test runs with SIGINT ignored (as background jobs do)."""


def _one_line(capsys, prefix: str = "error: ") -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(prefix), err
    return err[0]


def _empty(folder, keep=()):
    assert sorted(p.name for p in folder.iterdir()) == sorted(keep)


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    log = simulate_log("survey", 20.0, seed=5, images=False, progress=False)
    path = tmp_path_factory.mktemp("log") / "s.mcap"
    write_log(path, log)
    return log, path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["simulate", "--seed", "-1"], "--seed: expected an integer in [0, 4294967295], got -1"),
        (["simulate", "--duration", "inf"], "--duration: expected a number in (0, 21600], got inf"),
        (
            ["simulate", "--duration", "1e9"],
            "--duration: expected a number in (0, 21600], got 1e+09",
        ),
        (["simulate", "--duration", "-1"], "--duration: expected a number in (0, 21600], got -1"),
        (["simulate", "--duration", "nan"], "--duration: expected a number in (0, 21600], got nan"),
        (["demo", "--duration", "0"], "--duration: expected a number in (0, 21600], got 0"),
        (["demo", "--seed", "-3"], "--seed: expected an integer in [0, 4294967295], got -3"),
        (["demo", "--jobs", "0"], "--jobs: expected an integer in [1, 64], got 0"),
        (["compare", "LOG", "--jobs", "-2"], "--jobs: expected an integer in [1, 64], got -2"),
        (
            ["import", "csv", "g.csv", "--gyro-unit", "counts", "--scale", "-1"],
            "--scale: expected a number in (0, inf), got -1",
        ),
        (
            ["import", "csv", "g.csv", "--offset", "inf"],
            "--offset: expected a number in (-inf, inf), got inf",
        ),
        (["allan", "g.csv", "--scale", "0"], "--scale: expected a number in (0, inf), got 0"),
        (["simulate", "--seed", "abc"], "Invalid value for '--seed'"),
        (["simulate", "--bogus"], "No such option: --bogus"),
    ],
)
def test_numeric_options_out_of_range(tmp_path, capsys, small_log, args, message):
    args = [str(small_log[1]) if a == "LOG" else a for a in args]
    args = [str(tmp_path / a) if a.endswith(".csv") else a for a in args]
    (tmp_path / "g.csv").write_text("t,x,y,z\n0,0,0,0\n0.01,0,0,0\n")
    code = main([*args, "-o", str(tmp_path / "out"), "--quiet"])
    assert code == 2
    line = _one_line(capsys)
    assert message in line, line
    _empty(tmp_path, ["g.csv"])
    assert MAX_DURATION_S == 21600.0


@pytest.mark.parametrize(
    ("command", "target"),
    [
        (["smooth", "LOG", "-e", "ekf"], "/proc/o.mcap"),
        (["smooth", "LOG", "-e", "ekf", "--summary-json", "/proc/s.json"], "OUT/e.mcap"),
        (["compare", "LOG", "--estimators", "ekf"], "/proc/out"),
        (["simulate", "--duration", "5"], "/proc/s.mcap"),
        (["simulate", "--duration", "5"], "MISSING/s.mcap"),
        (["import", "csv", "CSV"], "/proc/g.mcap"),
        (["allan", "LOG"], "/proc/allan"),
        (["frontend", "LOG"], "/proc/r.mcap"),
        (["bench", "--only", "nope"], "/proc/results.json"),
    ],
)
def test_unwritable_output_fails_before_any_work(tmp_path, capsys, small_log, command, target):
    csv = tmp_path / "g.csv"
    csv.write_text("t,x,y,z\n0,0,0,0\n0.01,0,0,0\n")
    subst = {"LOG": str(small_log[1]), "CSV": str(csv)}
    args = [subst.get(a, a) for a in command]
    target = target.replace("OUT", str(tmp_path)).replace("MISSING", str(tmp_path / "no"))
    start = time.perf_counter()
    code = main([*args, "-o", target, "--quiet"])
    elapsed = time.perf_counter() - start
    assert code == 2
    line = _one_line(capsys)
    bad = "/proc/s.json" if "/proc/s.json" in args else target
    assert bad in line and ("not writable" in line or "does not exist" in line), line
    _empty(tmp_path, ["g.csv"])
    assert elapsed < 5.0, f"failed after {elapsed:.1f} s: the check must come before the work"


def test_output_that_is_a_folder_or_a_file(tmp_path, capsys, small_log):
    folder = tmp_path / "d"
    folder.mkdir()
    assert main(["smooth", str(small_log[1]), "-o", str(folder), "-q"]) == 2
    assert _one_line(capsys).endswith(f"{folder}: --output: is a folder, expected a file")
    file = tmp_path / "f"
    file.write_text("x")
    assert main(["allan", str(small_log[1]), "-o", str(file), "-q"]) == 2
    assert "exists and is not a folder" in _one_line(capsys)
    _empty(tmp_path, ["d", "f"])


def test_ctrl_c_in_process_leaves_no_output(tmp_path, capsys, small_log, monkeypatch):
    from diacube.app import pipeline

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "run_estimator", interrupted)
    out = tmp_path / "e.mcap"
    code = main(["smooth", str(small_log[1]), "-o", str(out), "--summary-json", str(out) + ".json"])
    assert code == 130
    line = _one_line(capsys, "interrupted: ")
    assert line == "interrupted: diacube smooth: stopped by Ctrl-C, no output written"
    _empty(tmp_path)


def test_ctrl_c_signal_exits_130_with_one_line(tmp_path):
    out = tmp_path / "s.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, "simulate", "--duration", "3000", "-o", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(INTERRUPT_AFTER_S)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip() and "\r" not in ln]
    assert lines == ["interrupted: diacube simulate: stopped by Ctrl-C, no output written"]
    _empty(tmp_path)


def test_help_keeps_brackets_and_shows_no_bool(capsys):
    assert main(["allan", "--help"]) == 0
    text = capsys.readouterr().out
    assert "[sensors.primary] / [sensors.secondary]" in text
    assert "<bool>" not in text
    assert main(["frontend", "--help"]) == 0
    text = capsys.readouterr().out
    assert "[frontend]" in text and "<bool>" not in text
    assert main(["--help"]) == 0
    assert "--version" in capsys.readouterr().out


def test_version(capsys):
    from importlib.metadata import version

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"diacube {version('diacube')}"


def test_smooth_names_the_topic_to_map(tmp_path, capsys):
    from diacube.logs.topics import TopicMap

    t = np.arange(400) / 200.0
    log = Log(SensorSpec(), primary=PrimaryGyro(t, np.zeros((400, 3))))
    path = tmp_path / "other.mcap"
    write_log(path, log, TopicMap(primary="/imu/data"))
    out = tmp_path / "e.mcap"
    assert main(["smooth", str(path), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        f"error: {path}: primary: log has no primary gyro samples; no primary topic "
        "'/imu/primary'; Imu topics in the log: /imu/data (map one with --topic "
        "primary=/imu/data)"
    )
    assert err[0].startswith("warning: no primary topic '/imu/primary'")
    _empty(tmp_path, ["other.mcap"])


def test_frontend_names_the_camera_topic_to_map(tmp_path, capsys):
    from diacube.logs.topics import TopicMap

    log = simulate_log("survey", 1.0, seed=2, images=True, progress=False)
    path = tmp_path / "cam.mcap"
    write_log(path, log, TopicMap(camera_image="/cam0/image_raw/compressed"))
    out = tmp_path / "r.mcap"
    assert main(["frontend", str(path), "-o", str(out), "-q"]) == 2
    line = _one_line(capsys)
    assert "log has no camera frames; CompressedImage topics in the log: " in line
    assert "(map one with --topic camera_image=/cam0/image_raw/compressed)" in line
    _empty(tmp_path, ["cam.mcap"])


def test_truncated_log_warns_before_the_work(tmp_path, capsys, small_log):
    _, path = small_log
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "e.mcap"
    code = main(["smooth", str(cut), "-e", "primaries-only", "-o", str(out), "-q"])
    err = capsys.readouterr().err.splitlines()
    truncated = [ln for ln in err if "truncated or corrupt" in ln]
    assert len(truncated) == 1 and truncated[0].startswith("warning: "), err
    assert code == 0
    _empty(tmp_path, ["cut.mcap", "e.mcap"])
