"""Each frontend trial of the suite is rendered from a scene of its own (docs/benchmarks.md):
the frames of two seeds at the same instant of the same trajectory show different textures,
while one seed renders the same frames again."""

import cv2
import numpy as np

from diacube.benchmarks.suite import Case, trial_log

CASE = Case("stare", 0.3, camera="frontend")
SAME_SCENE_MIN_NCC = 0.99
"""Normalised cross-correlation of one seed's frame rendered twice (deterministic)."""
OTHER_SCENE_MAX_NCC = 0.5
"""Between two seeds' frames: the same texture would correlate above 0.9 (noise, focal error
and the drawn attitude handed to the estimators barely change a stare frame)."""


def _first_frame(seed: int) -> np.ndarray:
    data = trial_log(CASE, seed).camera.data[0]
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    return image.astype(float)


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float(np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b)))


def test_two_seeds_are_rendered_from_two_scenes_and_a_seed_from_its_own():
    first = _first_frame(1)
    assert _ncc(first, _first_frame(1)) >= SAME_SCENE_MIN_NCC
    assert _ncc(first, _first_frame(2)) <= OTHER_SCENE_MAX_NCC
