"""Sensor metadata records and run-config TOML: round trips and one-line errors."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from diacube.app.config import RunConfig, load_config
from diacube.atomic import atomic_path
from diacube.errors import ConfigError, LogFormatError
from diacube.frames import matrix_from_ypr
from diacube.noise import ProcessNoise
from diacube.sensors import SensorErrors, SensorSpec


def test_sensor_spec_metadata_round_trip_is_exact():
    spec = SensorSpec(
        latitude_deg=48.8,
        R_bc=matrix_from_ypr(np.array([0.1, -0.2, 0.3])),
        initial_q_nb_wxyz=np.array([0.9, 0.1, -0.2, 0.3]),
    )
    back = SensorSpec.from_metadata(spec.to_metadata(), "x.mcap")
    assert back.primary == spec.primary and back.secondary == spec.secondary
    assert back.camera == spec.camera and back.latitude_deg == spec.latitude_deg
    assert_array_equal(back.R_bc, spec.R_bc)
    assert_array_equal(back.initial_q_nb_wxyz, spec.initial_q_nb_wxyz)


def test_sensor_errors_round_trip_and_unknown_key_error():
    errors = SensorErrors(
        scale_factor_ppm=np.array([1.0, 2.0, 3.0]),
        drift_dph=np.array([-4.0, 5.0, 6.0]),
        focal_error_ppm=5000.0,
    )
    back = SensorErrors.from_metadata(errors.to_metadata())
    assert_array_equal(back.scale_factor_ppm, errors.scale_factor_ppm)
    assert back.focal_error_ppm == 5000.0
    with pytest.raises(LogFormatError, match=r"log\.mcap: diacube\.truth: unknown key 'bogus'"):
        SensorErrors.from_metadata({**errors.to_metadata(), "bogus": "1"}, "log.mcap")


def test_config_overrides_sensor_noise(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[sensors.primary]\narw_dprh = 0.15\nbias_instability_dph = 0.7\n")
    cfg = load_config(path)
    spec = cfg.apply_sensor_overrides(SensorSpec())
    assert spec.primary.arw_dprh == 0.15 and spec.primary.bias_instability_dph == 0.7
    assert spec.secondary == SensorSpec().secondary
    assert RunConfig().apply_sensor_overrides(spec) is spec


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[nonsense]\nx = 1\n", r"c\.toml: nonsense: unknown section"),
        ("[sensors.primary]\nbogus = 1\n", r"c\.toml: sensors\.primary\.bogus: unknown key"),
        ("[sensors.primary]\narw_dprh = 'a'\n", r"sensors\.primary\.arw_dprh: expected float"),
        ("[sensors.lidar]\nx = 1\n", r"unknown section \[sensors\.lidar\]"),
        ("not toml = = 1", r"c\.toml: invalid TOML"),
    ],
)
def test_config_errors_name_file_and_key(tmp_path, text, match):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(path)


def test_every_module_config_field_loads_from_toml(tmp_path):
    cfg = RunConfig()
    lines = []
    for section in ("smoother", "ekf", "frontend", "noise"):
        sub = getattr(cfg, section)
        lines.append(f"[{section}]")
        for f in dataclasses.fields(sub):
            value = getattr(sub, f.name)
            if not dataclasses.is_dataclass(value):
                lines.append(f"{f.name} = {_toml(value)}")
    path = tmp_path / "all.toml"
    path.write_text("\n".join(lines) + "\n")
    assert load_config(path) == cfg


def test_noise_section_reaches_smoother_and_ekf_and_former_keys_say_where_they_went(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("[noise]\ndrift_rw_dph_per_rth = 0.02\nscale_factor_rw_ppm_per_rth = 5.0\n")
    cfg = load_config(path)
    expected = ProcessNoise(drift_rw_dph_per_rth=0.02, scale_factor_rw_ppm_per_rth=5.0)
    assert cfg.noise == cfg.smoother.noise == cfg.ekf.noise == expected
    for section, key, moved in (
        ("smoother", "drift_rw_dph_per_rth", "moved to \\[noise\\] drift_rw_dph_per_rth"),
        ("ekf", "drift_rw_scale", "replaced by \\[noise\\] drift_rw_dph_per_rth"),
        ("ekf", "scale_factor_rw_ppm_per_rth", "moved to \\[noise\\]"),
    ):
        path.write_text(f"[{section}]\n{key} = 1.0\n")
        with pytest.raises(ConfigError, match=rf"run\.toml: {section}\.{key}: {moved}"):
            load_config(path)
    path.write_text("[noise]\nscale_factor_rw_ppm_per_rth = -1.0\n")
    with pytest.raises(ConfigError, match=r"noise\.scale_factor_rw_ppm_per_rth: expected a number"):
        load_config(path)


def _toml(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"partial")
        raise RuntimeError("boom")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"whole")
    assert target.read_bytes() == b"whole"


@pytest.mark.parametrize(
    ("text", "key", "accepted"),
    [
        ("[ekf]\nmax_clones = 2.5\n", "ekf.max_clones", "an integer in [1, 32]"),
        ("[smoother]\nkeyframe_interval_s = -1\n", "smoother.keyframe_interval_s", "[0.001, 3600]"),
        ("[smoother]\nrobust_loss = 'tukey'\n", "smoother.robust_loss", "'huber', 'cauchy'"),
        ("[frontend]\nconfidence_threshold = 1.5\n", "frontend.confidence_threshold", "[0, 1]"),
        ("[ekf]\nloop_rate_hz = 0\n", "ekf.loop_rate_hz", "(0, 10000]"),
        ("[ekf]\nloop_rate_hz = inf\n", "ekf.loop_rate_hz", "(0, 10000]"),
    ],
)
def test_value_out_of_range_is_one_line_naming_file_key_and_range(tmp_path, text, key, accepted):
    path = tmp_path / "run.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    line = str(err.value)
    assert "\n" not in line and line.startswith(f"{path}: {key}: expected"), line
    assert accepted in line, line


def test_bad_config_value_exits_2_before_reading_the_log(tmp_path, capsys):
    from diacube.app.cli import main

    path = tmp_path / "run.toml"
    path.write_text("[smoother]\nkeyframe_interval_s = -1\n")
    out = tmp_path / "o.mcap"
    code = main(["smooth", str(tmp_path / "missing.mcap"), "--config", str(path), "-o", str(out)])
    assert code == 2 and not out.exists()
    assert "smoother.keyframe_interval_s" in capsys.readouterr().err
