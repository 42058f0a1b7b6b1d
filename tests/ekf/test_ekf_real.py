"""The filter on a real log (EuRoC MH_01 excerpt: ADIS16448 gyros only, real time stamps)."""

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from diacube import so3
from diacube.ekf.config import EkfConfig
from diacube.ekf.run import run_ekf, run_primaries_only
from diacube.frames import earth_rate_n
from diacube.streams import to_hold_convention
from diacube.units import PPM

EUROC = (
    Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real" / "euroc_mh01_kimera"
)
INTEGRATION_TOL_RAD = 1e-9
"""Primaries-only attitude vs sample-by-sample integration of the raw rates over the log."""


@pytest.fixture(scope="module")
def euroc_log():
    folder = EUROC / "ForOnlineAlignment_real_data"
    if not folder.is_dir():
        pytest.skip(f"real data folder absent: {folder}")
    from diacube.logs.euroc import import_euroc

    return import_euroc(folder)


def test_primaries_only_on_a_real_log_is_the_exact_integration_of_the_raw_rates(euroc_log):
    log = euroc_log
    result = run_primaries_only(log, None, EkfConfig())
    # EuRoC rates are instantaneous (sample_convention 'instant'): the estimators integrate
    # their hold-convention equivalent, the trapezoid mean of neighbouring samples.
    assert log.sensors.primary.sample_convention == "instant"
    primary = to_hold_convention(log).primary
    t, omega = primary.t_s, primary.omega_b_radps
    w_ie = earth_rate_n(np.radians(log.sensors.latitude_deg))
    R = result.R_nb_gyro[0]
    for k in range(len(t) - 1):
        dt = t[k + 1] - t[k]
        R = so3.exp(-w_ie * dt) @ R @ so3.exp(omega[k] * dt)
    err = np.linalg.norm(so3.log(R.T @ result.R_nb_gyro[-1]))
    assert err < INTEGRATION_TOL_RAD, f"{err:.2e} rad after {t[-1] - t[0]:.0f} s of real data"


def test_ekf_on_a_real_log_without_secondary_or_camera_warns_and_stays_at_the_priors(euroc_log):
    result = run_ekf(euroc_log, None, EkfConfig())
    assert any("no secondary gyro" in w for w in result.warnings)
    assert any("no accepted camera" in w for w in result.warnings)
    assert {"s", "b_g", "f_e"} <= set(result.unobservable)
    assert np.isfinite(result.R_nb_gyro).all()
    k = result.keyframes
    spec = euroc_log.sensors
    assert_allclose(k.s[-1], 0.0, rtol=0, atol=0)
    assert_allclose(
        np.sqrt(np.diag(k.P_s[-1])), spec.primary.scale_factor_sigma_ppm * PPM, rtol=1e-9
    )
