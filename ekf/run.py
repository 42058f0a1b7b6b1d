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
instants. Input checks, initial attitude, camera selection, timing, warnings and the
unobservable terms are the shared ones of :mod:`diacube.estimator_base`; a measurement whose
reference could not be cloned is counted as ``reference_not_cloned``.
"""

from diacube.ekf.config import EkfConfig
from diacube.ekf.filter import FilterOptions, run_filter
from diacube.estimator_base import Estimator, Inputs, Solved
from diacube.relative_rotations import RelativeRotations
from diacube.results import EstimationResult
from diacube.streams import Log


class Filter(Estimator):
    """One member of the filter family: the fig. 4 filter with the parts of ``options``."""

    def __init__(self, name: str, options: FilterOptions) -> None:
        self.name = name
        self.options = options
        self.uses_secondary = options.use_secondary
        self.uses_camera = options.use_camera

    def solve(self, inputs: Inputs, config: EkfConfig) -> Solved:
        secondary = inputs.secondary
        warnings = []
        if self.options.recompose and secondary is None:
            warnings.append(
                "fig. 6 recomposition needs the secondary gyro: integrating the primaries"
            )
        out = run_filter(
            inputs.primary.t_s,
            inputs.primary.omega_b_radps,
            None if secondary is None else (secondary.t_s, secondary.omega_h_radps),
            inputs.camera.rotations,
            inputs.sensors,
            inputs.R_nb0,
            config,
            self.options,
        )
        return Solved(
            keyframes=out.keyframes,
            causal=out.keyframes,
            omega_corrected_b_radps=out.omega_corrected_b_radps,
            omega_fused_b_radps=out.omega_fused_b_radps,
            R_nb_gyro=out.R_nb_gyro,
            camera_used=out.camera_used,
            delta_used=out.delta_updates > 0,
            camera_rejected=out.camera_rejected,
            warnings=tuple(warnings) + out.warnings,
            estimated=(
                "s",
                "b_g",
                *(("s_h", "b_h", "f_e") if self.options.estimate_secondary_and_focal else ()),
            ),
        )


EKF = Filter("ekf", FilterOptions())
EKF_FIG5 = Filter("ekf-fig5", FilterOptions(estimate_secondary_and_focal=True))
EKF_FIG6 = Filter("ekf-fig6", FilterOptions(estimate_secondary_and_focal=True, recompose=True))
PRIMARIES_ONLY = Filter("primaries-only", FilterOptions(use_secondary=False, use_camera=False))
DIACUBE_ONLY = Filter("diacube-only", FilterOptions(use_camera=False))
CAMERA_PRIMARIES = Filter("camera-primaries", FilterOptions(use_secondary=False))


def run_ekf(log: Log, rotations: RelativeRotations | None, config: EkfConfig) -> EstimationResult:
    """The patent's fig. 4 filter: attitude, primary scale factors and drifts (claims 8-17)."""
    return EKF.run(log, rotations, config)


def run_ekf_fig5(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Fig. 5: the state also holds the secondary scale factor, drift and camera focal error."""
    return EKF_FIG5.run(log, rotations, config)


def run_ekf_fig6(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Fig. 6: fig. 5 integrating the recomposed triad (corrected secondary axis + 2 primaries)."""
    return EKF_FIG6.run(log, rotations, config)


def run_primaries_only(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Raw primaries integrated, no correction (the fig. 4 filter without observations)."""
    return PRIMARIES_ONLY.run(log, rotations, config)


def run_diacube_only(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Primaries + secondary gyro ("diacubo"), no camera: the fig. 4 filter without camera."""
    return DIACUBE_ONLY.run(log, rotations, config)


def run_camera_primaries(
    log: Log, rotations: RelativeRotations | None, config: EkfConfig
) -> EstimationResult:
    """Primaries + camera, no secondary gyro: the fig. 4 filter without delta."""
    return CAMERA_PRIMARIES.run(log, rotations, config)
