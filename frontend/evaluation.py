"""Frontend measurements against truth (tests, benchmarks, the ``frontend`` command's plot).

The frontend measures through the NOMINAL focal, so the expected measurement is
(diacube.sensors, DESIGN §2)
``theta_expected_c = diag(1 + f_e, 1 + f_e, 1)^-1 Log(R_bc^T R_nb(t_ref)^T R_nb(t_test) R_bc)``.
Errors are ``theta_meas_c - theta_expected_c`` (the quantity whose covariance the frontend
reports), split into the two components perpendicular to the optical axis (x, y) and the
one about it (z).
"""

from collections.abc import Callable

import numpy as np
from scipy import stats

from diacube.frames import so3_log
from diacube.frontend.measurements import RelativeRotations


def expected_theta_meas(
    rotations: RelativeRotations,
    attitude_at: Callable[[np.ndarray], np.ndarray],
    R_bc: np.ndarray,
    focal_error: float,
) -> np.ndarray:
    """``theta_expected_c`` (M, 3), rad, from the truth attitude ``R_nb`` at any times."""
    R_nc_ref = np.asarray(attitude_at(rotations.t_ref_s)) @ R_bc
    R_nc_test = np.asarray(attitude_at(rotations.t_test_s)) @ R_bc
    theta_true = so3_log(np.swapaxes(R_nc_ref, -1, -2) @ R_nc_test)
    return theta_true / np.array([1.0 + focal_error, 1.0 + focal_error, 1.0])


def rotation_errors(rotations: RelativeRotations, expected: np.ndarray) -> np.ndarray:
    """``theta_meas_c - theta_expected_c`` (M, 3), rad."""
    return rotations.theta_meas_c - expected


def nees(rotations: RelativeRotations, errors: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``e^T C^-1 e`` per measurement (M,)."""
    return np.einsum("mi,mij,mj->m", errors, np.linalg.inv(rotations.cov_c_rad2), errors)


def nees_interval(m: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` interval of the SUM of ``m`` NEES values, chi2(3 m)."""
    a = (1.0 - level) / 2.0
    return float(stats.chi2.ppf(a, 3 * m)), float(stats.chi2.ppf(1.0 - a, 3 * m))
