"""``diacube demo`` end to end on a short simulated survey with rendered images: the real
image frontend, every applicable estimator, the smoothed estimates and the comparison."""

import json

import pytest

from diacube.app.cli import main
from diacube.app.registry import ESTIMATORS
from diacube.logs.estimates import read_estimates

DEMO_TEST_DURATION_S = 8.0
"""Short enough for the test budget (80 rendered frames), long enough for every estimator."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "diacube-demo"
    code = main(["demo", "--duration", str(DEMO_TEST_DURATION_S), "-o", str(out), "-q"])
    return code, out


def test_demo_writes_log_estimates_and_report(demo_run):
    code, out = demo_run
    assert code == 0
    names = {p.name for p in out.iterdir()}
    expected = {"compare", "estimates.mcap", "summary.json", "survey.mcap"}
    assert expected <= names and names - expected <= {"survey.mcap.diacube-cache"}, names
    s = json.loads((out / "summary.json").read_text())
    assert s["estimator"] == "batch" and s["attitude_error_deg"] is not None
    assert s["camera"]["measurements"] > 0, "the demo log has images: the frontend must run"
    assert read_estimates(out / "estimates.mcap").estimator == "batch"
    compare = json.loads((out / "compare" / "summary.json").read_text())
    assert list(compare) == list(ESTIMATORS), "a log with every sensor runs every estimator"
    for name in ("attitude_error.png", "sensor_errors.png", "camera_confidence.png"):
        assert (out / "compare" / name).read_bytes().startswith(PNG_SIGNATURE), name
    assert "](camera_confidence.png)" in (out / "compare" / "report.md").read_text()


def test_demo_rejects_a_bad_duration(tmp_path, capsys):
    code = main(["demo", "--duration", "-5", "-o", str(tmp_path / "d"), "-q"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--duration" in err[0]
    assert not (tmp_path / "d").exists()


def test_smooth_on_the_demo_log_reuses_the_frontend_cache(demo_run, tmp_path):
    code, out = demo_run
    assert code == 0
    cache = out / "survey.mcap.diacube-cache"
    before = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    assert len(before) == 1, "the demo ran the frontend once and cached it beside the log"
    js = tmp_path / "s.json"
    code = main(
        ["smooth", str(out / "survey.mcap"), "-e", "camera-primaries", "-q"]
        + ["-o", str(tmp_path / "e.mcap"), "--summary-json", str(js)]
    )
    assert code == 0
    assert {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == before
    s = json.loads(js.read_text())
    assert s["camera"]["accepted"] > 0 and "s_h" in " ".join(s["unobservable"])
