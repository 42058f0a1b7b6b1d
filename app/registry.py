"""Registry of estimators: every name the CLI accepts, all with the same signature.

:func:`get_estimator` returns ``run(log, rotations, config) -> EstimationResult`` where
``rotations`` are the camera relative rotations (None when the log has no camera) and
``config`` a :class:`~diacube.app.config.RunConfig`, of which the estimator gets its own
section (``smoother`` or ``ekf``). The log's sensor record must already carry the config's
sensor overrides: :func:`diacube.app.pipeline.prepare_log` applies them, once, when it reads
the log. Entries are imported lazily so ``diacube --help`` stays fast.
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

    @property
    def section(self) -> str:
        """The RunConfig section this estimator reads: ``smoother`` or ``ekf``."""
        return "smoother" if self.kind == "smoother" else "ekf"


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
    """The ``run(log, rotations, run_config)`` of estimator ``name``; ConfigError naming the
    choices otherwise."""
    if name not in ESTIMATORS:
        raise ConfigError(
            f"unknown estimator {name!r} (choose from {', '.join(ESTIMATORS)})", field="--estimator"
        )
    entry = ESTIMATORS[name]
    module, func = entry.target.split(":")
    solve = getattr(importlib.import_module(module), func)

    def run(log, rotations, config):
        return solve(log, rotations, getattr(config, entry.section))

    run.__name__ = run.__qualname__ = func
    run.__doc__ = solve.__doc__
    return run
