"""The per-frame RANSAC generator created on first draw gives numpy's draws."""

import numpy as np

from diacube.frontend.pipeline import _FrameRng


def test_frame_rng_draws_equal_default_rng() -> None:
    seed = (7, 1234)
    lazy, eager = _FrameRng(seed), np.random.default_rng(seed)
    for n, size in ((100, 100), (99, 100), (37, 5)):
        np.testing.assert_array_equal(lazy.integers(n, size=size), eager.integers(n, size=size))
