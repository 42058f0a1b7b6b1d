"""`diacube inspect`, `import csv` and `allan` through diacube.app.cli.main: exit codes, one-line
errors, no partial output, and the Allan fit on a simulated static log."""

import tomllib

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from diacube.app.cli import main
from diacube.app.config import load_config
from diacube.logs.reader import read_log
from diacube.logs.writer import write_log
from diacube.sensors import SensorSpec
from diacube.streams import Log, PrimaryGyro
from diacube.units import DEG

ARW_REL_TOL = 0.10
"""Allan fit vs configured angle random walk (within 10 %)."""
STATIC_DURATION_S = 300.0


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    return err[0]


def test_inspect_lists_topics_counts_rates_and_metadata(tmp_path, capsys):
    path = tmp_path / "log.mcap"
    t = np.arange(400) / 200.0
    t = np.delete(t, np.arange(100, 140))  # one gap of 0.205 s
    write_log(path, Log(SensorSpec(), primary=PrimaryGyro(t, np.zeros((len(t), 3)))))
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/imu/primary" in out and "sensor_msgs/msg/Imu" in out
    row = next(line for line in out.splitlines() if line.strip().startswith("/imu/primary "))
    assert row.split()[2:6] == ["360", "200.000", "1.995", "1"]
    assert "diacube.sensors:" in out and "latitude_deg = 45.0" in out
    assert "largest 0.205 s" in out


def test_inspect_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_text("not an mcap")
    assert main(["inspect", str(bad)]) == 2
    assert str(bad) in _error_line(capsys)
    good = tmp_path / "good.mcap"
    write_log(good, Log(SensorSpec(), primary=PrimaryGyro(np.arange(3) / 200, np.zeros((3, 3)))))
    assert main(["inspect", str(good), "--topic", "primary=/imu/data"]) == 2
    assert "/imu/data" in _error_line(capsys)
    assert main(["inspect", str(good), "--topic", "primery=/imu/data"]) == 2
    assert "primery" in _error_line(capsys)


def test_import_csv_units_and_columns(tmp_path, capsys):
    src = tmp_path / "g.txt"
    rng = np.random.default_rng(0)
    t_ms = np.round(np.cumsum(rng.uniform(9.0, 11.0, size=50)), 3)
    counts = rng.integers(30000, 35000, size=(50, 3))
    rows = ["time_ms gx gy gz temp"]
    rows += [f"{t:.3f} {c[0]} {c[1]} {c[2]} 25.0" for t, c in zip(t_ms, counts, strict=True)]
    rows.insert(10, "12.0 nan 1 2 3")  # a bad row: skipped and counted
    src.write_text("\n".join(rows) + "\n")
    out = tmp_path / "g.mcap"
    args = ["import", "csv", str(src), "-o", str(out), "--delimiter", "whitespace"]
    args += ["--time-column", "time_ms", "--time-unit", "ms", "--gyro", "gx,gy,gz"]
    args += ["--gyro-unit", "counts", "--scale", "0.001", "--offset", "32768"]
    assert main(args) == 0
    log = read_log(out)
    assert_array_equal(log.t0_ns + np.rint(log.primary.t_s * 1e9), np.rint(t_ms * 1e6))
    assert_allclose(log.primary.omega_b_radps, (counts - 32768) * 0.001, rtol=0, atol=1e-15)
    assert log.skipped == {"g.txt: non-numeric or non-finite value": 1}
    assert "skipped: g.txt: non-numeric or non-finite value: 1" in capsys.readouterr().err


def test_import_csv_bad_input_leaves_no_output(tmp_path, capsys):
    src = tmp_path / "g.csv"
    src.write_text("t,x,y,z\n0,1,2,3\n0.01,1,2,3\n")
    out = tmp_path / "g.mcap"
    assert main(["import", "csv", str(src), "-o", str(out), "--gyro", "x,y,w"]) == 2
    assert "no column 'w'" in _error_line(capsys)
    assert main(["import", "csv", str(src), "-o", str(out), "--gyro-unit", "counts"]) == 2
    assert "--scale" in _error_line(capsys)
    assert main(["import", "csv", str(src), "-o", str(out), "--time-unit", "min"]) == 2
    assert "min" in _error_line(capsys)
    assert main(["import", "csv", str(src), "-o", str(out), "--sample-convention", "mid"]) == 2
    assert "--sample-convention: unknown sample convention 'mid'" in _error_line(capsys)
    assert main(["import", "csv", str(tmp_path / "none.csv"), "-o", str(out)]) == 2
    _error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.csv"]
    assert main(["import", "csv", str(src), "-o", str(out), "--gyro-unit", "deg/s"]) == 0
    assert_allclose(read_log(out).primary.omega_b_radps[0], np.array([1, 2, 3]) * DEG, rtol=1e-15)


@pytest.fixture(scope="module")
def static_log(tmp_path_factory):
    from diacube.sim.simulate import simulate_log

    log = simulate_log("static", STATIC_DURATION_S, 3, images=False, progress=False)
    path = tmp_path_factory.mktemp("static") / "static.mcap"
    write_log(path, log)
    return path, log


def test_allan_recovers_configured_arw(static_log, tmp_path, capsys):
    path, log = static_log
    out = tmp_path / "allan"
    assert main(["allan", str(path), "-o", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "primary x" in text and "secondary" in text
    assert (out / "allan.png").stat().st_size > 10_000
    noise = tomllib.loads((out / "noise.toml").read_text())
    for sensor in ("primary", "secondary"):
        want = getattr(log.sensors, sensor).arw_dprh
        got = noise["sensors"][sensor]["arw_dprh"]
        assert abs(got / want - 1.0) < ARW_REL_TOL, f"{sensor}: ARW {got:.4g} vs {want:.4g}"
    config = load_config(out / "noise.toml")
    assert set(config.sensor_overrides) == {"primary", "secondary"}
    spec = config.apply_sensor_overrides(log.sensors)
    assert spec.primary.arw_dprh == noise["sensors"]["primary"]["arw_dprh"]


def test_allan_segment_and_errors(static_log, tmp_path, capsys):
    path, _ = static_log
    out = tmp_path / "a"
    assert main(["allan", str(path), "-o", str(out), "--segment", "10:60"]) == 0
    assert "t = 10.000 .. 60.000 s" in capsys.readouterr().out
    for seg, msg in (("60:10", "END must exceed START"), ("abc", "START:END"), ("0:0.1", "need")):
        bad = tmp_path / f"bad{len(msg)}"
        assert main(["allan", str(path), "-o", str(bad), "--segment", seg]) == 2
        assert msg in _error_line(capsys)
        assert not bad.exists()


def test_import_euroc_bad_input_leaves_no_output(tmp_path, capsys):
    out = tmp_path / "o.mcap"
    assert main(["import", "euroc", str(tmp_path / "nope"), "-o", str(out)]) == 2
    assert "no such folder" in _error_line(capsys)
    imu0 = tmp_path / "ds" / "mav0" / "imu0"
    imu0.mkdir(parents=True)
    (imu0 / "data.csv").write_text("#timestamp,wx,wy,wz\n100,0.1,0.2\n")
    assert main(["import", "euroc", str(tmp_path / "ds"), "-o", str(out)]) == 2
    assert str(imu0 / "data.csv") in _error_line(capsys)
    (imu0 / "data.csv").write_text("#timestamp,wx,wy,wz,ax,ay,az\n100,0.1,0.2,0.3,0,0,9.8\n")
    (imu0 / "sensor.yaml").write_text("%YAML:1.0\nrate_hz: [200\n")
    assert main(["import", "euroc", str(tmp_path / "ds"), "-o", str(out)]) == 2
    assert "invalid YAML" in _error_line(capsys)
    assert not out.exists() and not list(tmp_path.glob(".o.mcap*"))


def test_import_csv_records_the_sample_convention(tmp_path):
    src = tmp_path / "g.csv"
    src.write_text("t,x,y,z\n0,1,2,3\n0.01,3,2,1\n0.02,1,1,1\n")
    out = tmp_path / "g.mcap"
    assert main(["import", "csv", str(src), "-o", str(out), "--sample-convention", "instant"]) == 0
    log = read_log(out)
    assert log.sensors.primary.sample_convention == "instant"
    assert main(["import", "csv", str(src), "-o", str(out)]) == 0
    assert read_log(out).sensors.primary.sample_convention == "hold"
