"""``diacube frontend`` on a real MCAP log, the output round trip, and the cache."""

import time
from pathlib import Path

import numpy as np
import pytest

from diacube.app.cli import main
from diacube.frontend import cache
from diacube.frontend.config import FrontendConfig
from diacube.logs.reader import read_log
from diacube.logs.rotations_mcap import read_rotations_mcap
from diacube.logs.writer import write_log
from diacube.sim.simulate import simulate_log

LOG_DURATION_S = 4.0


@pytest.fixture(scope="module")
def log_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("frontend") / "survey.mcap"
    write_log(path, simulate_log("survey", LOG_DURATION_S, seed=2, progress=False))
    return path


def test_frontend_command_writes_rotations_and_plot(log_path: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "rot.mcap"
    assert main(["frontend", str(log_path), "-o", str(out), "--quiet"]) == 0
    assert out.is_file() and out.with_suffix(".png").is_file()
    assert "median error vs truth" in capsys.readouterr().out
    back = read_rotations_mcap(out)
    log = read_log(log_path)
    assert len(back) == len(log.camera.t_s) - 1
    direct = cache.load_or_run(log_path, log, FrontendConfig(), progress=False)
    np.testing.assert_allclose(back.theta_meas_c, direct.theta_meas_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.t_test_s, direct.t_test_s, rtol=0, atol=1e-9)
    assert back.reason == direct.reason
    assert set(back.components) == set(direct.components)


def test_frontend_command_errors(tmp_path: Path, capsys) -> None:
    out = tmp_path / "rot.mcap"
    nocam = tmp_path / "nocam.mcap"
    write_log(nocam, simulate_log("static", 2.0, seed=0, images=False, progress=False))
    assert main(["frontend", str(nocam), "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no camera frames" in err and err.count("\n") == 1
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_cache_hit_and_invalidation(log_path: Path, monkeypatch) -> None:
    log = read_log(log_path)
    cfg = FrontendConfig()
    first = cache.load_or_run(log_path, log, cfg, progress=False)
    assert cache.cache_path(log_path, cfg).is_file()
    calls = []
    monkeypatch.setattr(cache, "run_segmented", lambda *a, **k: calls.append(1))
    again = cache.load_or_run(log_path, log, cfg, progress=False)
    assert calls == [], "second run recomputed despite the cache"
    np.testing.assert_array_equal(again.theta_meas_c, first.theta_meas_c)
    assert again.reason == first.reason
    other = FrontendConfig(confidence_threshold=0.6)
    assert cache.cache_path(log_path, other) != cache.cache_path(log_path, cfg)


def test_cache_keeps_the_most_recently_computed(log_path: Path, monkeypatch) -> None:
    log = read_log(log_path)
    kept = cache.load_or_run(log_path, log, FrontendConfig(), progress=False)
    monkeypatch.setattr(cache, "run_segmented", lambda *a, **k: kept)
    configs = [FrontendConfig(seed=s) for s in range(1, cache.MAX_CACHE_FILES + 3)]
    for cfg in configs:
        time.sleep(0.01)  # file times have a clock-tick granularity
        cache.load_or_run(log_path, log, cfg, progress=False)
    folder = cache.cache_path(log_path, FrontendConfig()).parent
    assert len(list(folder.glob("frontend-*.npz"))) == cache.MAX_CACHE_FILES
    assert all(cache.cache_path(log_path, c).is_file() for c in configs[-cache.MAX_CACHE_FILES :])
    assert not cache.cache_path(log_path, configs[0]).is_file()
    assert not cache.cache_path(log_path, FrontendConfig()).is_file()
