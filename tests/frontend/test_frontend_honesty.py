"""The frontend's honesty figures of the benchmark suite (app.frontend_evaluation.honesty)."""

import numpy as np

from diacube.app import frontend_evaluation as evaluation
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import for_estimators

OUTLIER_SIGMA = 10.0
"""A measurement moved this many of its own sigmas along its first axis must count as a tail."""


def test_counts_of_a_rendered_run_and_one_injected_tail(textured_sequence):
    run = textured_sequence
    rot, err = run.rotations, run.errors_rad
    handed = for_estimators(rot, FrontendConfig())
    got = evaluation.honesty(rot, handed, err)
    acc = rot.accepted
    assert got["fe_frames"] == len(rot)
    assert got["fe_accepted"] == acc.sum() > 0.9 * len(rot)
    assert got["fe_two_view_tested"] == 0 and got["fe_two_view_accepted"] == 0
    assert got["fe_beyond_tail"] == 0
    assert 0.0 < got["fe_nees_mean"] < got["fe_nees_max"] <= evaluation.TAIL_NEES

    i = int(np.flatnonzero(acc)[len(acc) // 2])
    cov = handed.own_cov_c_rad2[i] + handed.shared_cov_c_rad2[i]
    moved = err.copy()
    moved[i] = OUTLIER_SIGMA * np.sqrt(cov[0, 0]) * np.array([1.0, 0.0, 0.0])
    bad = evaluation.honesty(rot, handed, moved)
    assert bad["fe_beyond_tail"] == 1
    assert bad["fe_nees_max"] >= OUTLIER_SIGMA**2 * 0.99
