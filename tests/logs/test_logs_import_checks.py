"""Import checks: CSV gyro unit vs header and magnitude; EuRoC initial attitude from truth."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.app.cli import main
from diacube.frames import matrix_from_quat_wxyz, quat_wxyz_from_matrix
from diacube.logs.reader import read_log
from diacube.units import DEG

ATT_TOL_DEG = 1e-3
"""Initial attitude from the ground truth vs the analytic attitude (integration of a
constant rate: exact up to float rounding)."""
RATE_HZ = 200.0


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    return err[0]


def _static_csv(path, header: str | None, scale: float, seconds: float = 5.0, seed: int = 0):
    """Static MEMS-like rates in rad/s (sample noise 0.003 rad/s), times ``scale``."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE_HZ)
    omega = (rng.normal(scale=0.003, size=(n, 3)) + [0.001, -0.002, 0.0005]) * scale
    lines = [header] if header else []
    lines += [f"{k / RATE_HZ:.6f},{w[0]:.9g},{w[1]:.9g},{w[2]:.9g}" for k, w in enumerate(omega)]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("header", "unit", "says"),
    [
        ("t,gx (deg/s),gy (deg/s),gz (deg/s)", "rad/s", "deg/s"),
        ("t,gx [rad/s],gy [rad/s],gz [rad/s]", "deg/s", "rad/s"),
        ("t,gyro_x_dps,gyro_y_dps,gyro_z_dps", "rad/s", "deg/s"),
    ],
)
def test_csv_unit_contradicting_header_is_an_error(tmp_path, capsys, header, unit, says):
    src = tmp_path / "g.csv"
    _static_csv(src, header, 1.0)
    out = tmp_path / "g.mcap"
    assert main(["import", "csv", str(src), "-o", str(out), "--gyro-unit", unit]) == 2
    line = _error_line(capsys)
    column = header.split(",")[1]
    assert line == (
        f"error: {src}: --gyro-unit: column {column!r} says {says} but the gyro unit is "
        f"{unit}: pass --gyro-unit {says}"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.csv"]
    assert main(["import", "csv", str(src), "-o", str(out), "--gyro-unit", says]) == 0


def test_csv_deg_per_s_read_as_rad_per_s_warns(tmp_path, capsys):
    src = tmp_path / "g.csv"
    _static_csv(src, None, 1.0 / DEG)  # the same rates written in deg/s, no header
    out = tmp_path / "g.mcap"
    assert main(["import", "csv", str(src), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "if the file is in deg/s, pass --gyro-unit deg/s" in err
    assert main(["import", "csv", str(src), "-o", str(out), "--gyro-unit", "deg/s"]) == 0
    assert "pass --gyro-unit" not in capsys.readouterr().err
    rad = tmp_path / "r.csv"
    _static_csv(rad, "t,gx,gy,gz", 1.0)
    assert main(["import", "csv", str(rad), "-o", str(tmp_path / "r.mcap")]) == 0
    assert "pass --gyro-unit" not in capsys.readouterr().err


def _euroc_folder(root, gap_s: float, rate_radps: np.ndarray, R0: np.ndarray, bias: np.ndarray):
    """imu0 with a constant true rate (plus bias), gt0 starting ``gap_s`` later (or earlier)."""
    mav0 = root / "mav0"
    (mav0 / "imu0").mkdir(parents=True)
    (mav0 / "gt0").mkdir(parents=True)
    t0_ns = 1_403_715_523_912_140_000
    n = int(4.0 * RATE_HZ)
    t_imu = t0_ns + np.arange(n) * int(1e9 / RATE_HZ)
    rows = ["#timestamp,wx,wy,wz,ax,ay,az"]
    w = rate_radps + bias
    rows += [f"{t},{w[0]:.17g},{w[1]:.17g},{w[2]:.17g},0,0,9.81" for t in t_imu]
    (mav0 / "imu0" / "data.csv").write_text("\n".join(rows) + "\n")
    t_gt = t_imu[0] + int(gap_s * 1e9) + np.arange(200) * 10_000_000
    rows = ["#timestamp,px,py,pz,qw,qx,qy,qz,vx,vy,vz,bwx,bwy,bwz,bax,bay,baz"]
    for t in t_gt:
        R_nb = R0 @ so3.exp_one(rate_radps * (t - t_imu[0]) / 1e9)
        R_RS = np.diag([1.0, -1.0, -1.0]) @ R_nb
        q = quat_wxyz_from_matrix(R_RS[None])[0]
        rows.append(
            f"{t},0,0,0,{q[0]:.17g},{q[1]:.17g},{q[2]:.17g},{q[3]:.17g},0,0,0,"
            f"{bias[0]:.17g},{bias[1]:.17g},{bias[2]:.17g},0,0,0"
        )
    (mav0 / "gt0" / "data.csv").write_text("\n".join(rows) + "\n")


@pytest.mark.parametrize("gap_s", [0.75, -0.5])
def test_euroc_initial_attitude_from_ground_truth(tmp_path, capsys, gap_s):
    rate = np.array([0.1, -0.2, 0.3])
    bias = np.array([0.002, 0.02, 0.08])
    R0 = so3.exp_one(np.array([0.3, -0.2, 2.0]))
    _euroc_folder(tmp_path / "ds", gap_s, rate, R0, bias)
    out = tmp_path / "e.mcap"
    assert main(["import", "euroc", str(tmp_path / "ds"), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert ("carried back from its first pose" in err) == (gap_s > 0)
    log = read_log(out)
    q0 = log.sensors.initial_q_nb_wxyz
    assert q0 is not None
    err_deg = np.linalg.norm(so3.log((matrix_from_quat_wxyz(q0).T @ R0)[None])) / DEG
    assert_allclose(err_deg, 0.0, atol=ATT_TOL_DEG)


ARW_REL_TOL = 0.15
"""Allan fit of the static part vs the configured angle random walk."""
MOVE_RATE_RADPS = 5.0 * DEG
"""Rotation rate of the moving part of the test log (a slow hand-held turn)."""


def _moving_log(seconds_static: float, seconds_moving: float):
    import dataclasses

    from diacube.sim.simulate import simulate_log

    log = simulate_log("static", seconds_static + seconds_moving, 2, images=False, progress=False)
    t = log.primary.t_s
    moving = (t > seconds_static / 2) & (t < seconds_static / 2 + seconds_moving)
    omega = log.primary.omega_b_radps.copy()
    omega[moving, 2] += MOVE_RATE_RADPS * np.sin(np.pi * (t[moving] - t[moving][0]))
    h = log.secondary.omega_h_radps.copy()
    moving_h = (log.secondary.t_s > seconds_static / 2) & (
        log.secondary.t_s < seconds_static / 2 + seconds_moving
    )
    h[moving_h] += MOVE_RATE_RADPS
    primary = dataclasses.replace(log.primary, omega_b_radps=omega)
    secondary = dataclasses.replace(log.secondary, omega_h_radps=h)
    return dataclasses.replace(log, primary=primary, secondary=secondary)


def test_allan_leaves_moving_parts_out_of_noise_toml(tmp_path, capsys):
    import tomllib

    from diacube.logs.writer import write_log

    log = _moving_log(240.0, 30.0)
    path = tmp_path / "m.mcap"
    write_log(path, log)
    out = tmp_path / "allan"
    assert main(["allan", str(path), "-o", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "the gyros move in 3" in err and "left out of noise.toml" in err
    toml = (out / "noise.toml").read_text()
    assert "# note: the gyros move in" in toml
    noise = tomllib.loads(toml)["sensors"]["primary"]
    got, want = noise["arw_dprh"], log.sensors.primary.arw_dprh
    assert abs(got / want - 1.0) < ARW_REL_TOL, f"ARW {got:.4g} vs {want:.4g}"


def test_allan_refuses_a_log_without_static_part(tmp_path, capsys):
    from diacube.logs.writer import write_log

    log = _moving_log(0.2, 60.0)
    path = tmp_path / "m.mcap"
    write_log(path, log)
    out = tmp_path / "allan"
    assert main(["allan", str(path), "-o", str(out), "--quiet"]) == 2
    line = _error_line(capsys)
    assert "the gyros move in" in line and "needs the gyro at rest" in line
    assert not out.exists()
