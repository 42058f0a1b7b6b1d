"""The Monte Carlo benchmark suite: executors agree exactly, outputs, failures, CLI exit codes."""

import csv
import time

import numpy as np
import pytest

from diacube.app.cli import main
from diacube.benchmarks.executors import longest_first
from diacube.benchmarks.suite import (
    TIMING_COLUMNS,
    Case,
    EstimatorTimeout,
    aggregate,
    get_suite,
    run_trial,
    select_cases,
    time_limit,
)
from diacube.benchmarks.suite_report import (
    DISTRIBUTIONS_PNG,
    NEES_PNG,
    RATIOS_PNG,
    RESULTS_CSV,
    SUMMARY_MD,
    run_suite,
    summary_markdown,
)

TINY_ESTIMATORS = ("batch", "ekf")
TINY = (
    Case("survey", 20.0, estimators=TINY_ESTIMATORS),
    Case("vehicle", 20.0, estimators=TINY_ESTIMATORS, speed=True),
)
TINY_SEEDS = 2


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _same(a: str, b: str) -> bool:
    return a == b or (a == "nan" and b == "nan")


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("suite")
    pool = run_suite("tiny", TINY, TINY_SEEDS, base / "pool", jobs=2)
    dask = run_suite("tiny", TINY, TINY_SEEDS, base / "dask", scheduler="local")
    return base, pool, dask


def test_local_pool_and_dask_local_cluster_give_identical_numbers(tiny_runs):
    base, pool, dask = tiny_runs
    a, b = _read_csv(base / "pool" / RESULTS_CSV), _read_csv(base / "dask" / RESULTS_CSV)
    assert len(a) == len(b) == len(TINY) * TINY_SEEDS * len(TINY_ESTIMATORS)
    assert list(a[0]) == list(b[0])
    compared = [c for c in a[0] if c not in TIMING_COLUMNS]
    assert {"att_final_angle_deg", "nees_att_end", "crlb_s_x_ppm", "f_e_err_ppm"} <= set(compared)
    for row_a, row_b in zip(a, b, strict=True):
        assert row_a["status"] == "ok", row_a["error"]
        diff = [c for c in compared if not _same(row_a[c], row_b[c])]
        assert not diff, f"{row_a['case']} {row_a['estimator']} {row_a['seed']}: {diff}"
    seeds = {(r["case"], r["estimator"]): set() for r in a}
    for r in a:
        seeds[(r["case"], r["estimator"])].add(r["seed"])
    assert all(s == {"0", "1"} for s in seeds.values())
    assert pool.meta["n_failed"] == dask.meta["n_failed"] == 0
    # a different seed is a different trial
    first = [r for r in a if r["case"] == TINY[0].name and r["estimator"] == "batch"]
    assert first[0]["att_final_angle_deg"] != first[1]["att_final_angle_deg"]


def test_outputs_cover_every_estimator_and_case_with_bounds_and_nees(tiny_runs):
    base, pool, _ = tiny_runs
    out = base / "pool"
    for name in (SUMMARY_MD, DISTRIBUTIONS_PNG, RATIOS_PNG, NEES_PNG):
        assert (out / name).stat().st_size > 0, name
    assert (out / DISTRIBUTIONS_PNG).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / SUMMARY_MD).read_text()
    assert "observable only through the initial-attitude prior" in text
    for case in TINY:
        assert f"### {case.name}" in text
    for agg in pool.aggregates:
        assert agg["trials"] == TINY_SEEDS and agg["failed"] == 0
        for key in (
            "ratio_att_north",
            "ratio_att_rel",
            "ratio_s_worst",
            "ratio_bg_worst",
            "ratio_f_e",
        ):
            assert np.isfinite(agg[key]) and agg[key] > 0, (agg["estimator"], key)
        for key in ("anees_att_end", "anees_s_mid", "anees_bg_end", "anees_fe_end"):
            assert np.isfinite(agg[key]) and agg[key] >= 0
        if agg["estimator"] != "batch":
            assert np.isfinite(agg["agree_batch_max_sigma"]) and agg["agree_batch_max_sigma"] > 0
    for est in TINY_ESTIMATORS:
        accuracy_rows = [
            ln for ln in text.splitlines() if ln.startswith(f"| {est} | {TINY_SEEDS} |")
        ]
        assert len(accuracy_rows) == len(TINY), est
    speed = [a for a in pool.aggregates if a["case"] == TINY[1].name]
    assert all(a["floor_s"] > 0 and a["runtime_over_floor"] > 0 for a in speed)
    assert all(a["peak_rss_mib"] > 10 for a in speed)
    # the bound along the Earth's spin axis does not fall below the initial-attitude prior
    rows = _read_csv(out / RESULTS_CSV)
    assert all(float(r["crlb_att_earth_axis_end_deg"]) >= 1.0 - 1e-9 for r in rows)
    # ... while the attitude relative to the first keyframe carries none of it
    assert all(0.0 < float(r["crlb_att_rel_end_deg"]) < 0.5 for r in rows)


def test_a_failing_estimator_is_counted_and_reported_not_dropped():
    rows = run_trial(Case("static", 5.0, estimators=("batch", "no-such-estimator")), 0)
    by_name = {r["estimator"]: r for r in rows}
    assert by_name["batch"]["status"] == "ok"
    bad = by_name["no-such-estimator"]
    assert bad["status"] == "failed" and "unknown estimator 'no-such-estimator'" in bad["error"]
    (agg_ok, agg_bad) = aggregate(rows)
    assert agg_bad["failed"] == 1 and agg_bad["errors"] == [bad["error"]]
    meta = {"suite": "t", "trials": 1, "n_trials": 1, "n_failed": 1}
    meta |= {"executor": "x", "wall_s": 1.0}
    text = summary_markdown([agg_ok, agg_bad], meta)
    assert "- static-5s-truth-fed / no-such-estimator: 1 of 1" in text


def test_an_estimator_past_its_time_limit_is_stopped():
    start = time.perf_counter()
    with pytest.raises(EstimatorTimeout, match="timed out after 0.2 s"), time_limit(0.2):
        time.sleep(5.0)
    assert time.perf_counter() - start < 2.0
    with time_limit(0.3):
        time.sleep(0.01)
    time.sleep(0.5)  # no alarm after the block: it was cancelled


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--suite", "nope", "-o", "{out}"], "error: --suite: unknown suite 'nope' (choose from"),
        (["--suite", "quick", "--trials", "0", "-o", "{out}"], "error: --trials: must be >= 1"),
        (["--suite", "quick", "--jobs", "0", "-o", "{out}"], "error: --jobs: must be >= 1"),
        (
            ["--suite", "quick", "--jobs", "2", "--scheduler", "local", "-o", "{out}"],
            "error: --scheduler: give --jobs or --scheduler, not both",
        ),
        (["--suite", "quick", "--quick", "-o", "{out}"], "error: --quick: not with --suite"),
        (["--suite", "quick"], "error: --output: an output folder is required with --suite"),
        (["--cases", "stare", "-o", "{out}"], "error: --cases: only with --suite"),
        (
            ["--suite", "quick", "--cases", "stare,nope", "-o", "{out}"],
            "error: --cases: 'nope' matches no case (cases: survey-120s-truth-fed-speed,",
        ),
    ],
)
def test_bench_suite_bad_options_exit_2_and_write_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    argv = ["bench", "--quiet", *[a.format(out=out) for a in args]]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(message), err
    assert "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_cases_select_the_suite_cases_by_name():
    cases = get_suite("full")
    picked = select_cases(cases, "survey-10min,stare-60min-truth")
    assert [c.name for c in picked] == [
        "survey-10min-frontend-speed",
        "stare-60min-truth-fed",
        "survey-10min-truth-fed-speed",
    ]
    assert select_cases(cases, None) == cases


def test_trials_are_submitted_longest_first():
    trials = [
        (Case("survey", 30.0), 0),
        (Case("survey", 20.0, camera="frontend"), 0),
        (Case("stare", 60.0), 1),
        (Case("stare", 60.0), 2),
    ]
    assert longest_first(trials) == [1, 2, 3, 0]


def test_agreement_with_batch_is_the_largest_distance_in_batch_sigma():
    from diacube.benchmarks.suite import AGREEMENT_TERMS, aggregate

    def row(est, seed, shift):
        r = {"case": "c", "estimator": est, "seed": seed, "status": "ok", "error": ""}
        for term in AGREEMENT_TERMS:
            err, sigma = term.split(":")
            r[err], r[sigma] = 0.0, 2.0
        r["s_err_y_ppm"] = shift
        return r

    rows = [row("batch", 0, 0.0), row("batch", 1, 0.0), row("isam2", 0, 0.1), row("isam2", 1, -0.6)]
    by_est = {a["estimator"]: a for a in aggregate(rows)}
    assert by_est["isam2"]["agree_batch_max_sigma"] == pytest.approx(0.3)
    assert "agree_batch_max_sigma" not in by_est["batch"]
