"""Frontend measurements against truth (tests, benchmarks, the ``frontend`` command's plot).

The frontend measures through the NOMINAL focal, so the expected measurement is
(diacube.sensors, docs/design.md §2)
``theta_expected_c = diag(1 + f_e, 1 + f_e, 1)^-1 Log(R_bc^T R_nb(t_ref)^T R_nb(t_test) R_bc)``.
Errors are ``theta_meas_c - theta_expected_c`` (the quantity whose covariance the frontend
reports), split into the two components perpendicular to the optical axis (x, y) and the
one about it (z).
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from diacube import metrics, so3
from diacube.frontend.config import FrontendConfig
from diacube.relative_rotations import RelativeRotations
from diacube.sensors import SensorSpec
from diacube.streams import CameraFrames
from diacube.units import DEG

RENDER_FOCAL_ERROR = 0.005
"""Focal error of :func:`render_and_run` sequences (the simulator's default, 0.5 %)."""


def expected_theta_meas(
    rotations: RelativeRotations,
    attitude_at: Callable[[np.ndarray], np.ndarray],
    R_bc: np.ndarray,
    focal_error: float,
    camera_latency_s: float = 0.0,
) -> np.ndarray:
    """``theta_expected_c`` (M, 3), rad, from the truth attitude ``R_nb`` at any times, at
    the exposure times: the stamps minus the camera latency ``tau_c`` (docs/design.md §2)."""
    R_nc_ref = np.asarray(attitude_at(rotations.t_ref_s - camera_latency_s)) @ R_bc
    R_nc_test = np.asarray(attitude_at(rotations.t_test_s - camera_latency_s)) @ R_bc
    theta_true = so3.log(np.swapaxes(R_nc_ref, -1, -2) @ R_nc_test)
    return theta_true / np.array([1.0 + focal_error, 1.0 + focal_error, 1.0])


def expected_from_truth(rotations: RelativeRotations, log) -> np.ndarray:
    """:func:`expected_theta_meas` from a log's own truth streams: its attitude, ``R_bc``,
    focal error and camera latency (0 where the truth does not state them)."""
    from diacube.frames import rotation_interpolator
    from diacube.units import PPM

    truth = log.truth
    errors = truth.errors
    f_e = tau_c_s = 0.0
    if errors is not None and np.isfinite(errors.focal_error_ppm):
        f_e = errors.focal_error_ppm * PPM
    if errors is not None and np.isfinite(errors.camera_time_offset_ms):
        tau_c_s = errors.camera_time_offset_ms * 1e-3
    attitude_at = rotation_interpolator(truth.t_s, truth.R_nb)
    return expected_theta_meas(rotations, attitude_at, log.sensors.R_bc, f_e, tau_c_s)


def rotation_errors(rotations: RelativeRotations, expected: np.ndarray) -> np.ndarray:
    """``theta_meas_c - theta_expected_c`` (M, 3), rad."""
    return rotations.theta_meas_c - expected


def nees(rotations: RelativeRotations, errors: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``e^T C^-1 e`` per measurement (M,)."""
    return metrics.nees(errors, rotations.cov_c_rad2)


def nees_interval(m: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` interval of the SUM of ``m`` NEES values, chi2(3 m)."""
    lo, hi = metrics.average_nees_interval(m, 3, level)
    return lo * m, hi * m


TAIL_SIGMA = 4.0
"""An accepted measurement beyond this many sigma is a tail the model does not have: NEES
above the chi-square (3 dof) quantile of the two-sided normal tail at ``TAIL_SIGMA``."""
TAIL_NEES = float(stats.chi2.isf(2.0 * stats.norm.sf(TAIL_SIGMA), 3))
MAX_TWO_VIEW_FRACTION = 0.001
"""On pure rotation, at most this fraction of the frames goes to the two-view test."""


def honesty(
    measured: RelativeRotations, handed: RelativeRotations, errors: np.ndarray
) -> dict[str, float]:
    """The frontend's honesty on one log, against truth (docs/benchmarks.md).

    Args:
        measured: the frontend's rows (``run_frontend``), every frame.
        handed: the same rows as handed to the estimators
            (``frontend.pipeline.for_estimators``: own + shared covariance).
        errors: ``theta_meas - theta_expected`` of ``measured`` (M, 3), rad.

    Returns:
        ``fe_frames``, ``fe_accepted``, ``fe_two_view_tested`` (frames sent to the two-view
        test), ``fe_two_view_accepted``, ``fe_beyond_tail`` (accepted with NEES above
        :data:`TAIL_NEES`), ``fe_nees_max`` and ``fe_nees_mean`` of the accepted (3 dof).
    """
    acc = np.asarray(measured.accepted, bool)
    comp = measured.components
    cov = handed.own_cov_c_rad2 + handed.shared_cov_c_rad2
    values = metrics.nees(errors[acc], cov[acc])
    return {
        "fe_frames": float(len(measured)),
        "fe_accepted": float(acc.sum()),
        "fe_two_view_tested": float(np.sum(comp["two_view_tested"])),
        "fe_two_view_accepted": float(np.sum(comp["two_view"][acc])),
        "fe_beyond_tail": float(np.sum(values > TAIL_NEES)),
        "fe_nees_max": float(values.max()) if len(values) else float("nan"),
        "fe_nees_mean": float(values.mean()) if len(values) else float("nan"),
    }


def survey_attitude(
    amplitude_deg: Sequence[float] = (12.0, 9.0, 15.0),
    freq_hz: Sequence[float] = (0.16, 0.1, 0.075),
) -> Callable[[np.ndarray], np.ndarray]:
    """``R_nb(t) = R_0 Exp(a sin(2 pi f t))``: smooth rotations about all three body axes
    (rates up to about 12 deg/s with the defaults)."""
    R0 = so3.exp(np.array([0.2, -0.3, 0.7]))
    amp = np.asarray(amplitude_deg, float) * DEG
    fr = np.asarray(freq_hz, float)

    def attitude_at(t_s: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, float))
        return R0 @ so3.exp(amp * np.sin(2 * np.pi * fr * t[:, None]))

    return attitude_at


@dataclass(frozen=True, eq=False)
class RenderedRun:
    """A rendered sequence, the frontend's output on it and the errors against truth.

    Attributes:
        camera: the rendered frames.
        attitude_at: truth ``R_nb(t)``.
        rotations: frontend output.
        errors_rad: ``theta_meas - theta_expected`` (M, 3).
        seconds: frontend run time.
    """

    camera: CameraFrames
    attitude_at: Callable[[np.ndarray], np.ndarray]
    rotations: RelativeRotations
    errors_rad: np.ndarray
    seconds: float


def render_and_run(
    duration_s: float,
    effects: Sequence = (),
    panorama: np.ndarray | None = None,
    seed: int = 1,
    config: FrontendConfig | None = None,
    attitude_at: Callable[[np.ndarray], np.ndarray] | None = None,
    rate_hz: float = 10.0,
) -> RenderedRun:
    """Render a sequence (default sensors, focal error RENDER_FOCAL_ERROR) and run the
    frontend on it."""
    import time

    from diacube.frontend.pipeline import run_frontend
    from diacube.sim.camera import render_camera

    spec = SensorSpec()
    attitude_at = attitude_at or survey_attitude()
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    cam = render_camera(t, attitude_at, spec, RENDER_FOCAL_ERROR, list(effects), seed, panorama)
    start = time.perf_counter()
    rot = run_frontend(cam, config or FrontendConfig(), progress=False)
    seconds = time.perf_counter() - start
    expected = expected_theta_meas(rot, attitude_at, spec.R_bc, RENDER_FOCAL_ERROR)
    return RenderedRun(cam, attitude_at, rot, rotation_errors(rot, expected), seconds)
