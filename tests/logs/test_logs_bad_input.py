"""Bad input to the log reader: one-line errors naming file and topic, or counted skips."""

import numpy as np
import pytest
from mcap.reader import make_reader
from numpy.testing import assert_array_equal

from diacube.errors import ConfigError, LogFormatError
from diacube.logs import ros2_schemas
from diacube.logs.mcap_writer import Ros2McapWriter, header
from diacube.logs.reader import read_log
from diacube.logs.topics import TopicMap, load_topic_map, resolve_topic_map
from diacube.logs.writer import imu_values, write_log
from diacube.sensors import SensorSpec
from diacube.streams import Log, PrimaryGyro, SecondaryGyro

IMU = ros2_schemas.IMU
V3 = ros2_schemas.VECTOR3_STAMPED


def _write_primary(path, t_ns, omega, *, sensors=True, topic="/imu/primary"):
    with Ros2McapWriter(path) as w:
        if sensors:
            w.metadata("diacube.sensors", SensorSpec().to_metadata())
        w.write_stamped(topic, IMU, np.asarray(t_ns), "body", imu_values(np.asarray(omega)))


def _one_line(exc: Exception) -> str:
    text = str(exc)
    assert "\n" not in text
    return text


def test_missing_mapped_topic_names_the_topic(tmp_path):
    path = tmp_path / "a.mcap"
    _write_primary(path, [0, 5], np.zeros((2, 3)))
    with pytest.raises(LogFormatError) as err:
        read_log(path, TopicMap(primary="/imu/data"))
    text = _one_line(err.value)
    assert "/imu/data" in text and str(path) in text and "/imu/primary" in text
    # a default-named topic that is absent just leaves the stream out
    assert read_log(path).secondary is None


def test_wrong_typed_topic_names_topic_and_schema(tmp_path):
    path = tmp_path / "a.mcap"
    with Ros2McapWriter(path) as w:
        w.write_stamped("/imu/primary", V3, np.array([0, 5]), "body", np.zeros((2, 3)))
    with pytest.raises(LogFormatError) as err:
        read_log(path)
    text = _one_line(err.value)
    assert "/imu/primary" in text and "geometry_msgs/msg/Vector3Stamped" in text
    assert "sensor_msgs/msg/Imu" in text


def test_duplicate_and_backward_stamps_are_skipped_and_counted(tmp_path):
    path = tmp_path / "a.mcap"
    t_ns = np.array([0, 5, 5, 3, 10, 10, 15]) * 1_000_000
    omega = np.arange(21, dtype=float).reshape(7, 3)
    _write_primary(path, t_ns, omega)
    log = read_log(path)
    assert_array_equal(log.primary.t_s, [0.0, 0.005, 0.010, 0.015])
    assert_array_equal(log.primary.omega_b_radps, omega[[0, 1, 4, 6]])
    assert log.skipped == {
        "/imu/primary: duplicate stamp": 2,
        "/imu/primary: stamp goes backwards": 1,
    }


def test_nan_and_inf_samples_are_skipped_and_counted(tmp_path):
    path = tmp_path / "a.mcap"
    omega = np.ones((6, 3))
    omega[1, 0] = np.nan
    omega[4, 2] = np.inf
    _write_primary(path, np.arange(6) * 5_000_000, omega)
    log = read_log(path)
    assert len(log.primary.t_s) == 4
    assert np.isfinite(log.primary.omega_b_radps).all()
    assert log.skipped == {"/imu/primary: non-finite value": 2}


def test_gaps_are_reported_not_fatal(tmp_path):
    path = tmp_path / "a.mcap"
    t_s = np.concatenate([np.arange(100), np.arange(150, 200), np.arange(210, 300)]) * 0.005
    spec = SensorSpec()
    log = Log(spec, primary=PrimaryGyro(t_s, np.zeros((len(t_s), 3))))
    write_log(path, log)
    back = read_log(path)
    assert len(back.primary.t_s) == len(t_s)
    (gap,) = [w for w in back.warnings if w.startswith("/imu/primary")]
    assert "2 gaps" in gap and "largest 0.255 s" in gap and "t = 0.495 s" in gap


def test_truncated_file_is_salvaged_and_reported(tmp_path):
    path = tmp_path / "a.mcap"
    n = 200_000  # several chunks
    t = np.arange(n) / 200.0  # on the ns grid: seconds round-trip bitwise
    write_log(path, Log(SensorSpec(), primary=PrimaryGyro(t, np.ones((n, 3)))))
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    log = read_log(cut)
    assert 0 < len(log.primary.t_s) < n
    assert_array_equal(log.primary.t_s, t[: len(log.primary.t_s)])
    (note,) = [w for w in log.warnings if "truncated or corrupt" in w]
    assert str(cut) in note and f"kept the {len(log.primary.t_s)} messages" in note


def test_corrupt_chunk_is_salvaged_and_reported(tmp_path):
    path = tmp_path / "a.mcap"
    n = 200_000
    omega = np.random.default_rng(0).normal(size=(n, 3))
    write_log(path, Log(SensorSpec(), primary=PrimaryGyro(np.arange(n) / 200.0, omega)))
    with open(path, "rb") as f:
        second_chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    at = second_chunk.chunk_start_offset + second_chunk.chunk_length // 2
    data[at : at + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    log = read_log(bad)
    first_chunk_messages = len(log.primary.t_s)
    assert 0 < first_chunk_messages < n
    assert_array_equal(log.primary.omega_b_radps, omega[:first_chunk_messages])
    (note,) = [w for w in log.warnings if "truncated or corrupt" in w]
    assert f"at byte {second_chunk.chunk_start_offset}" in note


@pytest.mark.parametrize("content", [b"", b"hello world, not mcap", b"\x89MCAP0\r\n\x01"])
def test_not_an_mcap_file_is_a_one_line_error(tmp_path, content):
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(LogFormatError) as err:
        read_log(path)
    assert str(path) in _one_line(err.value)


def test_missing_file_and_folder_without_mcap(tmp_path):
    with pytest.raises(LogFormatError, match="no such file"):
        read_log(tmp_path / "nope.mcap")
    with pytest.raises(LogFormatError, match="no .mcap file"):
        read_log(tmp_path)


def test_rosbag2_folder_with_other_storage_is_refused(tmp_path):
    (tmp_path / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n"
        "  relative_file_paths: [a.db3]\n"
    )
    with pytest.raises(LogFormatError, match="sqlite3"):
        read_log(tmp_path)


def test_missing_metadata_gives_default_spec_and_a_warning(tmp_path):
    path = tmp_path / "a.mcap"
    _write_primary(path, np.arange(50) * 20_000_000, np.zeros((50, 3)), sensors=False)
    log = read_log(path)
    assert log.sensors.primary.rate_hz == pytest.approx(50.0)
    assert any("no diacube.sensors metadata" in w for w in log.warnings)


def test_bad_metadata_record_is_an_error_naming_the_record(tmp_path):
    path = tmp_path / "a.mcap"
    with Ros2McapWriter(path) as w:
        w.metadata("diacube.sensors", {"latitude_deg": "45", "bogus": "1"})
        w.write_stamped("/imu/primary", IMU, np.array([0, 5]), "b", imu_values(np.zeros((2, 3))))
    with pytest.raises(LogFormatError) as err:
        read_log(path)
    assert "diacube.sensors" in _one_line(err.value) and "bogus" in str(err.value)


def test_unsupported_image_format_names_topic_and_field(tmp_path):
    path = tmp_path / "a.mcap"
    with Ros2McapWriter(path) as w:
        msg = {"header": header(0, "camera"), "format": "tiff", "data": b"xx"}
        w.write("/camera/image/compressed", ros2_schemas.COMPRESSED_IMAGE, msg, 0)
    with pytest.raises(LogFormatError) as err:
        read_log(path)
    assert "/camera/image/compressed.format" in _one_line(err.value)


def test_secondary_nan_is_counted(tmp_path):
    path = tmp_path / "a.mcap"
    t = np.arange(10) * 0.005
    h = np.ones(10)
    h[3] = np.nan
    write_log(path, Log(SensorSpec(), secondary=SecondaryGyro(t, h)))
    log = read_log(path)
    assert log.skipped == {"/gyro/secondary: non-finite value": 1}
    assert len(log.secondary.t_s) == 9


def test_topic_map_files_and_overrides(tmp_path):
    toml = tmp_path / "map.toml"
    toml.write_text('primary = "/imu/data"\ncamera_image = ""\n')
    assert load_topic_map(toml) == TopicMap(primary="/imu/data", camera_image="")
    yml = tmp_path / "map.yaml"
    yml.write_text("primary: /imu/data\nsecondary: /hrg\n")
    assert load_topic_map(yml).secondary == "/hrg"
    tm = resolve_topic_map(toml, ["secondary=/x", "primary = /y"])
    assert (tm.primary, tm.secondary, tm.camera_image) == ("/y", "/x", "")
    for path, text in (
        (tmp_path / "bad.toml", 'primery = "/a"\n'),
        (tmp_path / "bad.yaml", "x: 1\n"),
    ):
        path.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_topic_map(path)
        assert str(path) in _one_line(err.value)
    with pytest.raises(ConfigError, match="primery"):
        load_topic_map(tmp_path / "bad.toml")
    with pytest.raises(ConfigError, match="role=/name"):
        TopicMap().with_overrides(["primary"])
    with pytest.raises(ConfigError, match="unknown topic role 'gyro'"):
        TopicMap().with_overrides(["gyro=/a"])
    with pytest.raises(ConfigError, match="cannot read"):
        load_topic_map(tmp_path / "missing.toml")
