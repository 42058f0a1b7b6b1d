"""Trajectories in the TUM format, for evo and the other tools researchers use.

One pose per line, ``timestamp tx ty tz qx qy qz qw`` (space-separated; TUM RGB-D benchmark
format). diacube estimates attitude only: the position is written as zero and the
orientation is ``R_nb`` (body to NED, docs/design.md §2) as a Hamilton quaternion, scalar
last. The timestamp is the absolute time in seconds, ``t0_ns + rint(t_s * 1e9)`` printed
exactly from the integer nanoseconds, so an estimate and the truth of the same log share
stamps. ``evo_ape tum truth.txt est.txt --pose_relation angle_deg`` then reports, per
pose, ``|Log(R_true^T R_est)|``: the angle of :func:`diacube.metrics.attitude_error_n`.
Rotation about the Earth's spin axis is observable only through the initial-attitude
prior (docs/design.md §6): so is that part of the exported attitude.
"""

import os

import numpy as np

from diacube.atomic import atomic_path
from diacube.errors import LogFormatError
from diacube.frames import quat_wxyz_from_matrix
from diacube.results import EstimationResult
from diacube.streams import Log


def tum_lines(t0_ns: int, t_s: np.ndarray, R_nb: np.ndarray) -> list[str]:
    """TUM lines of attitudes ``R_nb`` (N, 3, 3) at ``t_s`` (N,) seconds after ``t0_ns``."""
    stamps = int(t0_ns) + np.rint(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
    q = quat_wxyz_from_matrix(np.asarray(R_nb, dtype=float))
    return [
        f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} 0 0 0 {x:.17g} {y:.17g} {z:.17g} {w:.17g}"
        for ns, (w, x, y, z) in zip(stamps.tolist(), q.tolist(), strict=True)
    ]


def write_tum(path: str | os.PathLike, lines: list[str]) -> None:
    """Write TUM lines with a header comment, atomically."""
    text = "# timestamp tx ty tz qx qy qz qw (diacube: attitude R_nb, zero position)\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text + "\n".join(lines) + "\n")


def estimate_tum(result: EstimationResult, t0_ns: int) -> list[str]:
    """The estimate's attitude at every primary sample."""
    return tum_lines(t0_ns, result.t_gyro_s, result.R_nb_gyro)


def truth_tum(log: Log) -> list[str]:
    """The truth attitude of ``log``; LogFormatError when it has none."""
    if log.truth is None or len(log.truth.t_s) == 0:
        raise LogFormatError("log has no truth attitude", log.source or None, "/truth/attitude")
    return tum_lines(log.t0_ns, log.truth.t_s, log.truth.R_nb)
