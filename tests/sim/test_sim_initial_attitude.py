"""The initial attitude a simulated log hands to the estimators: drawn from its stated prior."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube.app.cli import main
from diacube.errors import ConfigError
from diacube.frames import matrix_from_quat_wxyz
from diacube.logs.reader import read_log
from diacube.metrics import attitude_error_n
from diacube.sim.simulate import simulate_log
from diacube.units import DEG

N_SEEDS = 400
SIGMA_DEG = 2.0
SIGMA_REL_TOL = 0.15
"""Sample std over 400 draws: ~3.5 % one sigma; 4 sigma of that."""
MEAN_TOL_DEG = 4 * SIGMA_DEG / np.sqrt(N_SEEDS)
"""Mean over 400 draws: 4 standard errors."""
EXACT_TOL_RAD = 1e-12
SHORT_S = 0.02


def _given_error_n(log) -> np.ndarray:
    R_given = matrix_from_quat_wxyz(log.sensors.initial_q_nb_wxyz)
    return attitude_error_n(R_given, log.truth.R_nb[0])


def test_initial_attitude_is_drawn_in_ned_with_the_stated_sigma():
    e_deg = np.array(
        [
            _given_error_n(
                simulate_log(
                    "survey",
                    SHORT_S,
                    seed,
                    images=False,
                    progress=False,
                    initial_attitude_sigma_deg=SIGMA_DEG,
                )
            )
            / DEG
            for seed in range(N_SEEDS)
        ]
    )
    assert_allclose(e_deg.mean(axis=0), 0.0, rtol=0, atol=MEAN_TOL_DEG)
    assert_allclose(e_deg.std(axis=0, ddof=1), SIGMA_DEG, rtol=SIGMA_REL_TOL)
    corr = np.corrcoef(e_deg.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 4 / np.sqrt(N_SEEDS)), corr


def test_sigma_zero_hands_over_the_truth_and_the_draw_leaves_the_rest_unchanged():
    exact = simulate_log(
        "vehicle", 2.0, 7, images=False, progress=False, initial_attitude_sigma_deg=0.0
    )
    drawn = simulate_log("vehicle", 2.0, 7, images=False, progress=False)
    assert np.abs(_given_error_n(exact)).max() < EXACT_TOL_RAD
    assert exact.sensors.initial_attitude_sigma_deg == 1.0  # the spec's own
    assert drawn.sensors.initial_attitude_sigma_deg == 1.0
    assert np.linalg.norm(_given_error_n(drawn)) > 0.0
    assert np.array_equal(exact.truth.R_nb, drawn.truth.R_nb)
    assert np.array_equal(exact.primary.omega_b_radps, drawn.primary.omega_b_radps)
    assert np.array_equal(exact.secondary.omega_h_radps, drawn.secondary.omega_h_radps)
    with pytest.raises(ConfigError, match="initial_attitude_sigma_deg"):
        simulate_log("survey", 1.0, images=False, initial_attitude_sigma_deg=-1.0)


def test_cli_writes_the_drawn_attitude_and_its_sigma(tmp_path, capsys):
    out = tmp_path / "s.mcap"
    args = ["simulate", "--duration", "1", "--seed", "4", "--no-images", "--quiet"]
    assert main([*args, "--initial-attitude-sigma-deg", "2.5", "-o", str(out)]) == 0
    log = read_log(out)
    ref = simulate_log(
        "survey", 1.0, 4, images=False, progress=False, initial_attitude_sigma_deg=2.5
    )
    assert log.sensors.initial_attitude_sigma_deg == 2.5
    assert_allclose(log.sensors.initial_q_nb_wxyz, ref.sensors.initial_q_nb_wxyz, atol=1e-12)
    bad = tmp_path / "bad.mcap"
    assert main([*args, "--initial-attitude-sigma-deg", "-1", "-o", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: --initial-attitude-sigma-deg: expected a number in [0, 180], got -1"
    assert not bad.exists()
