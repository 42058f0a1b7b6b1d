"""Registry of estimators: every name the CLI accepts, all with the same signature.

``run(log, rotations, config) -> EstimationResult`` where ``rotations`` are the camera
relative rotations (None when the log has no camera) and ``config`` a RunConfig.
Entries are imported lazily so ``diacube --help`` stays fast.
"""

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from diacube.errors import ConfigError


@dataclass(frozen=True)
class EstimatorEntry:
    """Where an estimator lives and what it is, for ``--help`` and reports."""

    target: str
    kind: str
    description: str


ESTIMATORS: dict[str, EstimatorEntry] = {
    "isam2": EstimatorEntry(
        "diacube.graph.run:run_isam2",
        "smoother",
        "incremental iSAM2 smoother (causal and smoothed estimates)",
    ),
    "fixed-lag": EstimatorEntry(
        "diacube.graph.run:run_fixed_lag", "smoother", "fixed-lag smoother, bounded window"
    ),
    "batch": EstimatorEntry(
        "diacube.graph.run:run_batch", "smoother", "fixed-interval batch smoothing of the whole log"
    ),
    "ekf": EstimatorEntry(
        "diacube.ekf.run:run_ekf", "filter", "the patent's EKF: attitude, scale factors, drifts"
    ),
    "ekf-fig5": EstimatorEntry(
        "diacube.ekf.run:run_ekf_fig5",
        "filter",
        "EKF plus secondary scale factor/drift and focal error (fig. 5)",
    ),
    "ekf-fig6": EstimatorEntry(
        "diacube.ekf.run:run_ekf_fig6", "filter", "EKF on the recomposed triad (fig. 6)"
    ),
    "primaries-only": EstimatorEntry(
        "diacube.ekf.run:run_primaries_only",
        "reference",
        "integrate the raw primaries, no correction",
    ),
    "diacube-only": EstimatorEntry(
        "diacube.ekf.run:run_diacube_only", "reference", "primaries + secondary gyro, no camera"
    ),
    "camera-primaries": EstimatorEntry(
        "diacube.ekf.run:run_camera_primaries", "reference", "primaries + camera, no secondary gyro"
    ),
}


def get_estimator(name: str) -> Callable:
    """The ``run`` function of estimator ``name``; ConfigError naming the choices otherwise."""
    if name not in ESTIMATORS:
        raise ConfigError(
            f"unknown estimator {name!r} (choose from {', '.join(ESTIMATORS)})", field="--estimator"
        )
    module, func = ESTIMATORS[name].target.split(":")
    return getattr(importlib.import_module(module), func)
