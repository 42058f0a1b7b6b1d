"""Process noise of the sensor errors, one description for the smoothers and the EKF
(section ``[noise]`` of a run config; docs/design.md §3).

Drift: a random walk ``b(t + dT) - b(t) ~ N(0, q^2 dT)``. The data sheet gives the bias
instability B with correlation time T_c and a rate random walk K; unless overridden, the
density is ``q = K``: only the rate random walk wanders without bound. The bias instability
is stationary, flicker up to T_c and averaging out beyond it (its Allan deviation falls as
``sqrt(T_c / tau)``), and a drift estimate averages over minutes, longer than T_c (100 s on
the default data sheet): a random walk of its short-term density ``sqrt(2 B^2 / T_c)`` (the
former default) claimed about twice the wander the drift has over that time, and every
end-of-log drift sigma was about 1.3x its error (docs/estimator_consistency.md §22). Scale factors:
constant, or a random walk of ``scale_factor_rw_ppm_per_rth`` ppm/sqrt(h).
"""

import math
from dataclasses import dataclass

from diacube.sensors import GyroSpec
from diacube.units import DPH_PER_RTH, HOUR, PPM
from diacube.validation import bounded, check_fields


@dataclass(frozen=True)
class ProcessNoise:
    """Random walks of the estimated sensor errors.

    Attributes:
        drift_rw_dph_per_rth: primary drift random walk, deg/h/sqrt(h); negative: from the
            data sheet (its rate random walk K, module doc); 0: constant drifts.
        scale_factor_rw_ppm_per_rth: primary scale-factor random walk, ppm/sqrt(h)
            (0: constant).
    """

    drift_rw_dph_per_rth: float = bounded(-1.0, None, None)
    scale_factor_rw_ppm_per_rth: float = bounded(0.0, 0.0, None)

    def __post_init__(self) -> None:
        check_fields(self)

    def drift_density(self, spec: GyroSpec) -> float:
        """Primary drift density q, rad/s/sqrt(s): the override, else the data sheet's."""
        if self.drift_rw_dph_per_rth >= 0.0:
            return self.drift_rw_dph_per_rth * DPH_PER_RTH
        return data_sheet_drift_density(spec)

    @property
    def scale_factor_density(self) -> float:
        """Scale-factor random-walk density, 1/sqrt(s)."""
        return self.scale_factor_rw_ppm_per_rth * PPM / math.sqrt(HOUR)


def data_sheet_drift_density(spec: GyroSpec) -> float:
    """``q = K``, the data sheet's rate random walk, rad/s/sqrt(s) (module doc: the bias
    instability is stationary and enters no random walk)."""
    return spec.rate_rw_dph_per_rth * DPH_PER_RTH
