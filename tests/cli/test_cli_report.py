"""Comparison report (diacube.app.report): PNG plots a person can open and report.md."""

import dataclasses

import pytest

from diacube.app.config import RunConfig
from diacube.app.palette import estimator_color
from diacube.app.registry import ESTIMATORS, get_estimator
from diacube.app.report import (
    ATTITUDE_PNG,
    CALIBRATION_PNG,
    CAMERA_PNG,
    NEES_PNG,
    REJECTED_COLORS,
    RELATIVE_PNG,
    SENSORS_PNG,
    write_report,
)
from diacube.app.summary import summarize
from diacube.sim.simulate import simulate_log
from diacube.testing import truth_fed_rotations

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 20_000
"""A PNG with axes, curves and labels at this size is well above this; an empty canvas is not."""


@pytest.fixture(scope="module")
def runs():
    log = simulate_log("survey", 40.0, seed=5, images=False, progress=False)
    rotations = truth_fed_rotations(log, seed=5)
    rejected = rotations.accepted.copy()
    rejected[::9] = False
    rotations = dataclasses.replace(
        rotations,
        accepted=rejected,
        reason=tuple("" if a else "low_confidence" for a in rejected),
        confidence=rotations.confidence * (0.5 + 0.5 * rejected),
    )
    results = [
        get_estimator(name)(log, rotations, RunConfig())
        for name in ("primaries-only", "ekf", "camera-primaries")
    ]
    summaries = [summarize(r, log, "survey.mcap") for r in results]
    return log, rotations, results, summaries


def _assert_png(path):
    data = path.read_bytes()
    assert data.startswith(PNG_SIGNATURE), f"{path.name} is not a PNG"
    assert len(data) > MIN_PNG_BYTES, f"{path.name}: {len(data)} bytes"


def test_report_writes_readable_plots_and_markdown(runs, tmp_path):
    log, rotations, results, summaries = runs
    written = write_report(tmp_path, "survey.mcap", log, results, summaries, rotations)
    # the EKFs estimate the camera time offset: calibration.png shows it
    figures = (ATTITUDE_PNG, RELATIVE_PNG, NEES_PNG, SENSORS_PNG, CALIBRATION_PNG, CAMERA_PNG)
    assert {p.name for p in written} == {*figures, "report.md"}
    for name in figures:
        _assert_png(tmp_path / name)
    md = (tmp_path / "report.md").read_text()
    for name in figures:
        assert f"]({name})" in md
    assert "Earth's spin axis is observable only through the initial attitude" in md
    for r in results:
        assert f"| {r.estimator} |" in md
    assert "unobservable" in md  # primaries-only names what it cannot observe


def test_report_without_truth_or_camera_skips_those_plots(runs, tmp_path):
    log, _, results, _ = runs
    bare = dataclasses.replace(log, truth=None)
    summaries = [summarize(r, bare, "rec.mcap") for r in results[:2]]
    written = write_report(tmp_path, "rec.mcap", bare, results[:2], summaries, None)
    assert {p.name for p in written} == {SENSORS_PNG, CALIBRATION_PNG, "report.md"}
    _assert_png(tmp_path / SENSORS_PNG)
    md = (tmp_path / "report.md").read_text()
    assert "no truth" in md and "no camera" in md and ATTITUDE_PNG not in md


def test_report_shows_the_calibration_when_estimated(runs, tmp_path):
    log, rotations, _, _ = runs
    from diacube.graph.config import SmootherConfig
    from diacube.graph.run import run_batch

    result = run_batch(log, rotations, SmootherConfig(estimate_misalignment=True))
    summaries = [summarize(result, log, "survey.mcap")]
    written = write_report(tmp_path, "survey.mcap", log, [result], summaries, rotations)
    assert CALIBRATION_PNG in {p.name for p in written}
    _assert_png(tmp_path / CALIBRATION_PNG)
    assert f"]({CALIBRATION_PNG})" in (tmp_path / "report.md").read_text()


def test_colours_fixed_per_estimator_and_rejections_never_green():
    """An estimator's colour does not depend on which others a figure shows; rejected
    camera markers avoid the accepted green and the batch smoother's green."""
    colours = [estimator_color(n) for n in ESTIMATORS]
    assert len(set(colours)) == len(ESTIMATORS), "two estimators share a colour"
    for hex_colour in REJECTED_COLORS:
        r, g, b = (int(hex_colour[i : i + 2], 16) for i in (1, 3, 5))
        assert not (g > r and g > b), f"{hex_colour} is green"
