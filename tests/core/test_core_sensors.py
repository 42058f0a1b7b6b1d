"""Sensor records: per-role defaults, R_bc shapes, unknown truth stays unknown."""

import json

import numpy as np
import pytest

from diacube.errors import LogFormatError
from diacube.frames import default_R_bc
from diacube.sensors import HRG_SECONDARY, MEMS_TRIAD, SensorErrors, SensorSpec


def test_partial_secondary_falls_back_to_secondary_defaults():
    spec = SensorSpec.from_metadata({"secondary": json.dumps({"rate_hz": 100.0})}, "a.mcap")
    assert spec.secondary.rate_hz == 100.0
    assert spec.secondary.scale_factor_sigma_ppm == HRG_SECONDARY.scale_factor_sigma_ppm
    assert spec.secondary.bias_sigma_dph == HRG_SECONDARY.bias_sigma_dph
    assert spec.secondary.arw_dprh == HRG_SECONDARY.arw_dprh
    partial_primary = SensorSpec.from_metadata({"primary": json.dumps({"rate_hz": 50.0})})
    assert partial_primary.primary.arw_dprh == MEMS_TRIAD.arw_dprh


@pytest.mark.parametrize("shape", ["nested", "flat"])
def test_R_bc_nested_or_flat(shape):
    R = default_R_bc()
    value = R.tolist() if shape == "nested" else R.ravel().tolist()
    spec = SensorSpec.from_metadata({"R_bc": json.dumps(value)})
    np.testing.assert_array_equal(spec.R_bc, R)


@pytest.mark.parametrize("value", [[1, 0, 0], [[1, 0], [0, 1]], "eye", [1] * 8])
def test_R_bc_other_shapes_name_the_expected_ones(value):
    with pytest.raises(LogFormatError) as err:
        SensorSpec.from_metadata({"R_bc": json.dumps(value)}, "a.mcap")
    text = str(err.value)
    assert text.startswith("a.mcap: diacube.sensors.R_bc: expected a 3x3 nested list")
    assert "flat row-major list of 9 numbers" in text and "\n" not in text


def test_missing_truth_keys_are_unknown_not_zero():
    errors = SensorErrors.from_metadata(
        {"scale_factor_ppm": "[1, 2, 3]", "drift_dph": "[0, 0, 0]"}, "a.mcap"
    )
    assert np.isnan(errors.focal_error_ppm)
    assert np.isnan(errors.secondary_scale_factor_ppm)
    assert np.isnan(errors.secondary_drift_dph)
    assert np.isnan(errors.misalignment_urad).all()
    np.testing.assert_array_equal(errors.scale_factor_ppm, [1, 2, 3])


def test_unknown_truth_is_null_in_the_summary(tmp_path):
    import dataclasses

    from diacube.app.config import RunConfig
    from diacube.app.pipeline import run_estimator
    from diacube.app.summary import summarize
    from diacube.logs.reader import read_log
    from diacube.logs.writer import write_log
    from diacube.sim.simulate import simulate_log

    log = simulate_log("survey", 5.0, seed=1, images=False, progress=False)
    record = log.truth.errors.to_metadata()
    del record["focal_error_ppm"], record["secondary_drift_dph"]
    errors = SensorErrors.from_metadata(record, "a.mcap")
    path = tmp_path / "a.mcap"
    write_log(path, dataclasses.replace(log, truth=dataclasses.replace(log.truth, errors=errors)))
    back = read_log(path)
    s = summarize(run_estimator("ekf", back, None, RunConfig()), back, str(path))
    assert s["focal_error_ppm"]["truth"] is None
    assert s["secondary"]["drift_dph"]["truth"] is None
    assert s["secondary"]["scale_factor_ppm"]["truth"] == pytest.approx(
        log.truth.errors.secondary_scale_factor_ppm
    )
