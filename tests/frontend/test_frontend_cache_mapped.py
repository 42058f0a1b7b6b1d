"""The frontend cache read back as file mappings (docs/design.md §9): the same rows as the
arrays saved, no copy in memory, pages dropped once read; a damaged cache file is
recomputed; the estimators' covariances written block by block into a file equal the
in-memory ones bit for bit."""

import zipfile
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from diacube.frontend import cache
from diacube.frontend import pipeline as frontend_pipeline
from diacube.frontend.cache import load_rotations, mapped_npz, save_rotations
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import for_estimators
from diacube.logs import spill
from diacube.relative_rotations import RelativeRotations

ROWS = 50_000
"""Measurements in the cached result (about 7 hours of frames at 2 Hz: 10 MB of rows)."""
REFERENCES = 700
"""Distinct reference times among them (the shared error's counts differ per reference)."""
RESIDENT_MAX_KIB = 128
"""Pages of the cache file and of spill files left mapped after the rows were read and
dropped, at most (the blocks' edges and the kernel's fault-around)."""
_FIELDS = ("t_ref_s", "t_test_s", "theta_meas_c", "cov_c_rad2", "confidence", "accepted")


def _rotations(m: int, seed: int = 0) -> RelativeRotations:
    rng = np.random.default_rng(seed)
    t_test = np.arange(1, m + 1) * 0.5
    t_ref = np.floor(rng.uniform(0, REFERENCES, m)) * (m * 0.5 / REFERENCES)
    a = rng.normal(scale=1e-4, size=(m, 3, 3))
    accepted = rng.uniform(size=m) > 0.1
    return RelativeRotations(
        t_ref_s=np.minimum(t_ref, t_test - 0.5),
        t_test_s=t_test,
        theta_meas_c=rng.normal(scale=0.01, size=(m, 3)),
        cov_c_rad2=a @ a.transpose(0, 2, 1) + 1e-10 * np.eye(3),
        confidence=rng.uniform(size=m),
        accepted=accepted,
        reason=tuple("" if ok else "low_texture" for ok in accepted),
        components={"texture": rng.uniform(size=m), "n_inliers": rng.integers(0, 90, m) * 1.0},
    )


def _resident_kib(path: Path) -> int:
    """Resident KiB of this process's mappings of ``path`` and of spill files."""
    total, name, target = 0, "", str(Path(path).resolve())
    with open("/proc/self/smaps") as f:
        for line in f:
            fields = line.split()
            if not fields[0].endswith(":"):
                name = " ".join(fields[5:])
            elif fields[0] == "Rss:" and (name == target or "diacube-spill-" in name):
                total += int(fields[1])
    return total


def _assert_same(a: RelativeRotations, b: RelativeRotations) -> None:
    for name in _FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, name
        assert_array_equal(x, y, err_msg=name)
    assert a.reason == b.reason
    assert a.components.keys() == b.components.keys()
    for key in a.components:
        assert_array_equal(a.components[key], b.components[key], err_msg=key)


def test_loaded_rows_are_the_saved_ones_mapped_from_the_file(tmp_path):
    saved = _rotations(ROWS)
    path = tmp_path / "frontend-x.npz"
    save_rotations(path, saved)
    loaded = load_rotations(path)
    _assert_same(loaded, saved)
    for name in _FIELDS:
        value = getattr(loaded, name)
        assert spill._mapping(value) is not None, name  # a file mapping, not a copy
        assert not value.flags.writeable, name
    for value in loaded.components.values():
        assert spill._mapping(value) is not None
    # Read every row, drop the pages: nothing of the file is left resident.
    total = sum(float(np.sum(getattr(loaded, name))) for name in _FIELDS)
    assert _resident_kib(path) > RESIDENT_MAX_KIB
    spill.evict_fields(loaded)
    for value in loaded.components.values():  # read by the comparison above
        spill.evict(value)
    assert _resident_kib(path) <= RESIDENT_MAX_KIB
    assert sum(float(np.sum(getattr(loaded, name))) for name in _FIELDS) == total


def test_mapped_npz_reads_empty_and_fortran_arrays_as_np_load_does(tmp_path):
    path = tmp_path / "a.npz"
    arrays = {
        "empty": np.zeros((0, 3, 3)),
        "fortran": np.asfortranarray(np.arange(12.0).reshape(3, 4)),
        "text": np.array(["", "low_texture"]),
        "flags": np.array([True, False, True]),
    }
    np.savez(path, **arrays)
    mapped = mapped_npz(path)
    with np.load(path) as z:
        for name in arrays:
            assert mapped[name].dtype == z[name].dtype, name
            assert_array_equal(mapped[name], z[name], err_msg=name)


def test_mapped_npz_rejects_compressed_and_damaged_files(tmp_path):
    compressed = tmp_path / "c.npz"
    np.savez_compressed(compressed, a=np.arange(10.0))
    with pytest.raises(ValueError, match="not a stored .npy file"):
        mapped_npz(compressed)
    good = tmp_path / "g.npz"
    save_rotations(good, _rotations(100))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:-500])
    with pytest.raises(zipfile.BadZipFile):
        mapped_npz(cut)


def test_a_damaged_cache_file_is_recomputed_and_replaced(tmp_path, monkeypatch):
    log_path = tmp_path / "log.mcap"
    log_path.write_bytes(b"the cache key reads the log's path, size and time")
    config = FrontendConfig()
    path = cache.cache_path(log_path, config)
    path.parent.mkdir()
    path.write_bytes(b"PK\x03\x04 not a zip file")
    computed = _rotations(300, seed=1)
    monkeypatch.setattr(cache, "run_segmented", lambda *args, **kwargs: computed)

    class _Log:
        camera = object()

    again = cache.load_or_run(log_path, _Log(), config, progress=False)
    _assert_same(again, computed)
    _assert_same(load_rotations(path), computed)  # the damaged file was replaced
    monkeypatch.setattr(cache, "run_segmented", None)  # a hit runs nothing
    hit = cache.load_or_run(log_path, _Log(), config, progress=False)
    _assert_same(hit, computed)
    assert spill._mapping(hit.cov_c_rad2) is not None


@pytest.mark.parametrize("row_block", [1, 7, 4096, ROWS])
def test_estimator_rows_in_a_file_equal_the_in_memory_ones(tmp_path, monkeypatch, row_block):
    config = FrontendConfig()
    path = tmp_path / "frontend-x.npz"
    saved = _rotations(ROWS)
    save_rotations(path, saved)
    expected = _whole_array_for_estimators(saved, config)
    monkeypatch.setattr(frontend_pipeline, "ROW_BLOCK", row_block)
    handed = for_estimators(
        load_rotations(path), config, empty=lambda shape: spill.empty(shape, min_bytes=0)
    )
    spill.evict_fields(handed)
    assert spill._mapping(handed.cov_c_rad2) is not None
    assert _resident_kib(path) <= RESIDENT_MAX_KIB
    for name in ("cov_c_rad2", "own_cov_c_rad2", "shared_cov_c_rad2"):
        assert_array_equal(getattr(handed, name), getattr(expected, name), err_msg=name)
    assert handed.shared_cov_c_rad2.strides[0] == 0  # one matrix, not a copy per row
    _assert_same(handed, expected)


def _whole_array_for_estimators(
    rotations: RelativeRotations, config: FrontendConfig
) -> RelativeRotations:
    """The shared error added over the whole arrays at once (the definition)."""
    acc = rotations.accepted
    _, index, counts = np.unique(rotations.t_ref_s[acc], return_inverse=True, return_counts=True)
    n = np.zeros(len(rotations))
    n[acc] = counts[index]
    perp = np.radians(config.shared_sigma_perp_deg)
    axial = np.radians(config.shared_sigma_axial_deg)
    S = np.diag([perp**2, perp**2, axial**2])
    return RelativeRotations(
        t_ref_s=rotations.t_ref_s,
        t_test_s=rotations.t_test_s,
        theta_meas_c=rotations.theta_meas_c,
        cov_c_rad2=rotations.cov_c_rad2 + n[:, None, None] * S,
        confidence=rotations.confidence,
        accepted=rotations.accepted,
        reason=rotations.reason,
        components=rotations.components,
        own_cov_c_rad2=np.array(rotations.cov_c_rad2),
        shared_cov_c_rad2=np.repeat(S[None], len(rotations), axis=0),
    )
