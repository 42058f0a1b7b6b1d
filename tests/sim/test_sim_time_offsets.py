"""`diacube simulate --camera-time-offset-ms X --secondary-time-offset-ms Y`: latencies written
as restamped measurements, the truth in ``diacube.truth``, real MCAP files read back."""

import numpy as np
from numpy.testing import assert_allclose

from diacube import so3
from diacube.app.cli import main
from diacube.logs.reader import read_log
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_attitude_at, truth_fed_rotations

STAMP_TOL_S = 1e-9
"""Stamps after the ns round trip."""


def test_offsets_restamp_the_streams(tmp_path):
    out = tmp_path / "late.mcap"
    args = ["simulate", "--duration", "1.5", "--seed", "4", "-o", str(out), "-q"]
    assert main([*args, "--camera-time-offset-ms", "30", "--secondary-time-offset-ms", "-2"]) == 0
    late = read_log(out)
    ref = simulate_log("survey", 1.5, 4, progress=False, camera_time_offset_ms=0.0)
    assert late.truth.errors.camera_time_offset_ms == 30.0
    assert late.truth.errors.secondary_time_offset_ms == -2.0
    assert_allclose(late.camera.t_s, ref.camera.t_s + 0.030, rtol=0, atol=STAMP_TOL_S)
    # 2 ms early at 200 Hz: the first sample would be stamped -2 ms and is not written.
    assert_allclose(late.secondary.t_s, ref.secondary.t_s[1:] - 0.002, rtol=0, atol=STAMP_TOL_S)
    assert_allclose(late.primary.t_s, ref.primary.t_s, rtol=0, atol=0)
    assert_allclose(late.secondary.omega_h_radps, ref.secondary.omega_h_radps[1:], atol=1e-12)
    assert late.camera.data == ref.camera.data


def test_bad_offset_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    code = main(["simulate", "--camera-time-offset-ms", "5000", "-o", str(out), "-q"])
    assert code == 2
    assert capsys.readouterr().err.startswith("error: --camera-time-offset-ms: must be within")
    assert list(tmp_path.iterdir()) == []


def test_truth_fed_rotations_see_the_latency():
    """A frame stamped t shows the attitude of t - tau_c."""
    log = simulate_log(
        "survey", 12.0, 1, images=False, noise_free=True, progress=False, camera_time_offset_ms=30
    )
    rot = truth_fed_rotations(log, 0, sigma_perp_deg=0.0, sigma_axial_deg=0.0)
    assert rot.t_ref_s[0] >= 0.030 - STAMP_TOL_S
    R_bc = log.sensors.R_bc
    m = len(rot) - 1
    R_i, R_j = truth_attitude_at(log, np.array([rot.t_ref_s[m], rot.t_test_s[m]]) - 0.030)
    f_e = log.truth.errors.focal_error_ppm * 1e-6
    expected = so3.log(R_bc.T @ R_i.T @ R_j @ R_bc) * np.array([1 / (1 + f_e), 1 / (1 + f_e), 1])
    assert_allclose(rot.theta_meas_c[m], expected, rtol=0, atol=1e-12)
