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
