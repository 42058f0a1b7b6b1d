"""Estimator entry points of the filter family: the patent's EKF (figs. 4-6) and the references.

Every function is ``run(log, rotations, config) -> EstimationResult`` with an
:class:`~diacube.ekf.config.EkfConfig` (registry: :mod:`diacube.app.registry`).
The reference estimators of the patent's closing table are the fig. 4 filter with parts
switched off, not separate code:

- ``primaries-only``: no delta, no camera: the raw primaries are integrated, the sensor
  errors stay at their priors with the prior sigmas;
- ``diacube-only``: primaries + secondary (no camera);
- ``camera-primaries``: primaries + camera (no secondary).

The filter is causal: ``keyframes`` and ``causal`` both hold the filtered states at the loop
instants.
"""

import dataclasses
import time

import numpy as np

from diacube.ekf.config import EkfConfig
from diacube.ekf.filter import FilterOptions, run_filter
from diacube.errors import EstimationError
from diacube.frames import matrix_from_quat_wxyz
from diacube.relative_rotations import RelativeRotations
from diacube.results import EstimationResult, unobservable_terms
from diacube.streams import Log


def run_ekf(log: Log, rotations: RelativeRotations | None, config: EkfConfig) -> EstimationResult:
    """The patent's fig. 4 filter: attitude, primary scale factors and drifts (claims 8-17)."""
    return _run("ekf", log, rotations, config, FilterOptions())


def run_ekf_fig5(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Fig. 5: the state also holds the secondary scale factor, drift and camera focal error."""
    return _run(
        "ekf-fig5", log, rotations, config, FilterOptions(estimate_secondary_and_focal=True)
    )


def run_ekf_fig6(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Fig. 6: fig. 5 integrating the recomposed triad (corrected secondary axis + 2 primaries)."""
    options = FilterOptions(estimate_secondary_and_focal=True, recompose=True)
    return _run("ekf-fig6", log, rotations, config, options)


def run_primaries_only(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Raw primaries integrated, no correction (the fig. 4 filter without observations)."""
    options = FilterOptions(use_secondary=False, use_camera=False)
    return _run("primaries-only", log, rotations, config, options)


def run_diacube_only(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Primaries + secondary gyro ("diacubo"), no camera: the fig. 4 filter without camera."""
    return _run("diacube-only", log, rotations, config, FilterOptions(use_camera=False))


def run_camera_primaries(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Primaries + camera, no secondary gyro: the fig. 4 filter without delta."""
    return _run("camera-primaries", log, rotations, config, FilterOptions(use_secondary=False))


def _run(
    name: str,
    log: Log,
    rotations: RelativeRotations | None,
    config: EkfConfig,
    options: FilterOptions,
) -> EstimationResult:
    start = time.perf_counter()
    if log.primary is None or len(log.primary.t_s) < 2:
        raise EstimationError("log has no primary gyro samples", log.source or None, "primary")
    t = log.primary.t_s
    if np.any(np.diff(t) <= 0.0):
        raise EstimationError(
            "primary gyro times are not strictly increasing", log.source or None, "primary.t_s"
        )
    spec = log.sensors
    warnings: list[str] = []
    if spec.initial_q_nb_wxyz is None:
        R0 = np.eye(3)
        sigma_deg = config.unknown_attitude_sigma_deg
        spec = dataclasses.replace(spec, initial_attitude_sigma_deg=sigma_deg)
        warnings.append(
            f"log states no initial attitude: starting from identity with sigma {sigma_deg} deg"
            " (no levelling or gyrocompassing: absolute attitude unreliable)"
        )
    else:
        R0 = matrix_from_quat_wxyz(spec.initial_q_nb_wxyz)

    has_secondary = log.secondary is not None and len(log.secondary.t_s) >= 2
    if options.use_secondary and not has_secondary:
        warnings.append("log has no secondary gyro: running without the delta observation")
    if options.recompose and not has_secondary:
        warnings.append("fig. 6 recomposition needs the secondary gyro: integrating the primaries")
    has_camera = rotations is not None and bool(np.any(rotations.accepted))
    if options.use_camera and not has_camera:
        if rotations is None and log.camera is not None:
            warnings.append("log has camera frames but no relative rotations: camera not used")
        else:
            warnings.append("no accepted camera measurements: running without the camera")
    secondary = (log.secondary.t_s, log.secondary.omega_h_radps) if has_secondary else None

    out = run_filter(t, log.primary.omega_b_radps, secondary, rotations, spec, R0, config, options)
    warnings.extend(out.warnings)
    if out.camera.rejected:
        warnings.append(
            f"{out.camera.rejected} of {out.camera.measurements} camera measurements not used"
        )
    used_secondary = options.use_secondary and out.delta_updates > 0
    used_camera = options.use_camera and out.camera.accepted > 0
    estimated = (
        "s",
        "b_g",
        *(("s_h", "b_h", "f_e") if options.estimate_secondary_and_focal else ()),
    )
    return EstimationResult(
        estimator=name,
        keyframes=out.keyframes,
        causal=out.keyframes,
        t_gyro_s=t,
        omega_corrected_b_radps=out.omega_corrected_b_radps,
        omega_fused_b_radps=out.omega_fused_b_radps,
        R_nb_gyro=out.R_nb_gyro,
        camera=out.camera,
        unobservable=unobservable_terms(used_secondary, used_camera, estimated),
        warnings=tuple(warnings),
        runtime_s=time.perf_counter() - start,
        measurements=("delta",) * used_secondary + ("epsilon",) * used_camera,
    )
