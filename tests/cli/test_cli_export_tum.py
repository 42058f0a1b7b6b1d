"""`diacube export tum`: TUM trajectories that evo reads, with evo's rotation error equal to
diacube's attitude angle error (real estimates MCAP, real log, evo's own API and CLI)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.tools import file_interface

from diacube.app.cli import main
from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_batch
from diacube.logs.estimates import write_estimates
from diacube.logs.writer import write_log
from diacube.metrics import attitude_error_n
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations
from diacube.units import DEG

ANGLE_TOL_DEG = 1e-6
"""evo's rotation angle vs diacube's attitude angle error, per pose."""
DURATION_S = 20.0
T0_NS = 1_700_000_000_123_456_789
"""An epoch start, so the absolute stamps need all their digits."""


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tum")
    log = simulate_log("survey", DURATION_S, 5, images=False, progress=False)
    log = log.__class__(**{**log.__dict__, "t0_ns": T0_NS})
    result = run_batch(log, truth_fed_rotations(log, 5), SmootherConfig())
    log_path, est_path = folder / "log.mcap", folder / "est.mcap"
    write_log(log_path, log)
    write_estimates(est_path, result, log)
    out = folder / "est.txt"
    assert main(["export", "tum", str(est_path), "-o", str(out), "--truth", str(log_path)]) == 0
    return log, result, out, folder / "est_truth.txt"


def test_evo_rotation_error_equals_diacube_attitude_error(exported):
    log, result, est_txt, truth_txt = exported
    traj_ref = file_interface.read_tum_trajectory_file(str(truth_txt))
    traj_est = file_interface.read_tum_trajectory_file(str(est_txt))
    assert traj_est.num_poses == len(result.t_gyro_s)
    assert np.all(traj_est.positions_xyz == 0.0)
    traj_ref, traj_est = evo_sync.associate_trajectories(traj_ref, traj_est)
    assert traj_est.num_poses == len(log.truth.t_s)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.rotation_angle_deg)
    ape.process_data((traj_ref, traj_est))
    ours = np.linalg.norm(attitude_error_n(result.R_nb_gyro, log.truth.R_nb), axis=1) / DEG
    assert ours.max() > 0.01, "the comparison must see a non-trivial error"
    np.testing.assert_allclose(ape.error, ours, rtol=0, atol=ANGLE_TOL_DEG)
    stamps = traj_est.timestamps
    np.testing.assert_allclose(stamps - T0_NS * 1e-9, result.t_gyro_s, rtol=0, atol=1e-6)


def test_tum_files_load_in_evo_traj(exported, tmp_path):
    log, _, est_txt, truth_txt = exported
    evo_traj = Path(sys.executable).with_name("evo_traj")
    env = {**os.environ, "HOME": str(tmp_path), "MPLBACKEND": "Agg"}
    run = subprocess.run(
        [str(evo_traj), "tum", str(est_txt), f"--ref={truth_txt}"],
        capture_output=True, text=True, timeout=120, env=env, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert run.stdout.count(f"infos:\t{len(log.truth.t_s)} poses, 0.000m path length") == 2, (
        run.stdout
    )


def test_export_without_truth_fails_cleanly(tmp_path, capsys):
    log = simulate_log("static", 1.0, 0, images=False, progress=False)
    log = log.__class__(**{**log.__dict__, "truth": None})
    result = run_batch(log, None, SmootherConfig())
    log_path, est_path = tmp_path / "log.mcap", tmp_path / "est.mcap"
    write_log(log_path, log)
    write_estimates(est_path, result, log)
    out = tmp_path / "est.txt"
    assert main(["export", "tum", str(est_path), "-o", str(out), "--truth", str(log_path)]) == 2
    assert "no truth attitude" in capsys.readouterr().err
    assert not out.exists()
