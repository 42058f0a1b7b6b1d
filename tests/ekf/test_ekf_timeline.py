"""Time grid of the EKF: running integrals of piecewise-constant rates and split substeps."""

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal

from diacube.ekf.timeline import SNAP_TOL_S, build_timeline, running_integral

INT_TOL = 1e-12
"""Running-integral agreement, rad."""


def test_running_integral_of_piecewise_constant_rates_is_exact():
    t = np.array([0.0, 0.1, 0.25, 0.3])
    v = np.array([[1.0, 2.0], [3.0, -1.0], [5.0, 0.5], [7.0, 9.0]])
    tau = np.array([0.0, 0.05, 0.1, 0.2, 0.3])
    expected = np.array(
        [
            [0.0, 0.0],
            [0.05, 0.1],
            [0.1, 0.2],
            [0.1 + 0.3, 0.2 - 0.1],
            [0.1 + 0.45 + 0.25, 0.2 - 0.15 + 0.025],
        ]
    )
    assert_allclose(running_integral(t, v, tau), expected, rtol=0, atol=INT_TOL)
    assert_allclose(running_integral(t, v[:, 0], tau), expected[:, 0], rtol=0, atol=INT_TOL)


def test_events_between_samples_split_the_step_and_keep_the_rate():
    t = np.arange(6) * 0.005
    events = np.array([0.0075, 0.01 + SNAP_TOL_S / 2, 0.02, 0.5, -1.0])
    tl = build_timeline(t, events)
    # 0.0075 splits sample 1; the near-coincident event snaps onto 0.01; 0.5 and -1 are outside
    assert_allclose(tl.tau_s, [0.0, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.025], rtol=0, atol=1e-15)
    assert_array_equal(tl.sample_of_substep, [0, 1, 1, 2, 3, 4])
    assert_array_equal(tl.boundary_of_sample, [0, 1, 3, 4, 5, 6])
    assert_array_equal(tl.boundary_index(np.array([0.0075, 0.01 + 1e-9])), [2, 3])
    assert_allclose(tl.dt_s.sum(), t[-1] - t[0], rtol=0, atol=1e-15)
