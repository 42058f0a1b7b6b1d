"""docs/foxglove_layout.json names only topics and fields that a real log and its estimates
have: one message of each topic decoded with mcap-ros2-support (as a viewer decodes it)."""

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from diacube.graph.config import SmootherConfig
from diacube.graph.run import run_isam2
from diacube.logs.estimates import write_estimates
from diacube.logs.writer import write_log
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"


def _panel_ids(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panel_ids(node["first"]) + _panel_ids(node["second"])


def _first_messages(paths: list[Path]) -> dict:
    out = {}
    for path in paths:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, decoded in reader.iter_decoded_messages():
                out.setdefault(channel.topic, decoded)
    return out


@pytest.fixture(scope="module")
def messages(tmp_path_factory):
    folder = tmp_path_factory.mktemp("foxglove")
    log = simulate_log("survey", 8.0, 2, progress=False, camera_time_offset_ms=20.0)
    result = run_isam2(log, truth_fed_rotations(log, 2), SmootherConfig())
    write_log(folder / "log.mcap", log)
    write_estimates(folder / "est.mcap", result, log)
    return _first_messages([folder / "log.mcap", folder / "est.mcap"])


def test_layout_names_existing_topics_and_fields(messages):
    layout = json.loads(LAYOUT.read_text())
    ids = _panel_ids(layout["layout"])
    assert sorted(ids) == sorted(layout["configById"]), "every panel placed once"
    checked = 0
    for panel_id, config in layout["configById"].items():
        for path in config.get("paths", []):
            topic, *fields = path["value"].split(".")
            assert topic in messages, f"{panel_id}: no topic {topic}"
            value = messages[topic]
            for name in fields:
                assert hasattr(value, name), f"{panel_id}: {topic} has no field {name}"
                value = getattr(value, name)
            assert isinstance(value, float), f"{panel_id}: {path['value']} is not a number"
            checked += 1
        image = config.get("imageMode", {}).get("imageTopic")
        if image is not None:
            assert image in messages and hasattr(messages[image], "data"), image
    assert checked >= 30
