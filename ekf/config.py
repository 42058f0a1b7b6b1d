"""EKF configuration (section ``[ekf]`` of a run config TOML)."""

from dataclasses import dataclass, field

from diacube.noise import ProcessNoise
from diacube.validation import bounded, check_fields

MAX_CLONES = 32
"""Upper bound of ``EkfConfig.max_clones`` (the filter's state sizes are preallocated up to it)."""


@dataclass(frozen=True)
class EkfConfig:
    """Options of the patent's filter (EP 3403054 section D).

    Attributes:
        loop_rate_hz: rate of the closed loop (patent: "a una frecuencia más lenta que la
            frecuencia de integración"): at each loop instant the delta observation of the
            elapsed interval is applied, the estimated errors are fed back into the
            corrected rates and the attitude, and the error state is reset.
        loop_at_camera_frames: close the loop at every accepted camera test time as well.
        camera_reference_share: fraction of each camera measurement's covariance that is the
            reference image's own error, common to all measurements from that reference; it
            is carried by the reference clone (so those measurements are correlated) and the
            rest is each measurement's own. 0 takes the measurements as independent.
        unknown_attitude_sigma_deg: initial-attitude sigma when the log gives no initial
            attitude (the filter then starts from identity and warns), deg.
        max_clones: largest number of simultaneous camera reference clones; a reference
            beyond it is not cloned and its measurements are rejected (counted).
        noise: drift and scale-factor random walks, shared with the smoothers (``[noise]``);
            the secondary drift's random walk is its data sheet's.
        estimate_camera_time_offset: a state for the camera latency behind the primaries
            (prior ``camera.time_offset_sigma_ms``; docs/design.md §3), when the camera is used.
        estimate_secondary_time_offset: a state for the secondary gyro's latency (prior
            ``secondary.time_offset_sigma_ms``), in the delta observation only.
        focal_hold_sigma: a camera measurement updates the focal error only when the
            predicted rotation perpendicular to the optical axis is beyond this many of its
            own sigmas (:func:`diacube.ekf.updates.focal_observed`); below, ``f_e`` is a
            consider state for that update. 0: every measurement updates it.
        latency_hold_sigma: the same for the camera latency ``tau_c``: its column (the gyro
            rates at exposure) must be beyond this many sigmas of the rates' white noise
            (:func:`diacube.ekf.updates.latency_observed`).
    """

    loop_rate_hz: float = bounded(10.0, 0.0, 10000.0, lo_open=True)
    loop_at_camera_frames: bool = False
    camera_reference_share: float = bounded(0.0, 0.0, 1.0, hi_open=True)
    unknown_attitude_sigma_deg: float = bounded(10.0, 0.0, 180.0, lo_open=True)
    max_clones: int = bounded(4, 1, MAX_CLONES)
    noise: ProcessNoise = field(default_factory=ProcessNoise)
    estimate_camera_time_offset: bool = True
    estimate_secondary_time_offset: bool = False
    focal_hold_sigma: float = bounded(10.0, 0.0, None)
    latency_hold_sigma: float = bounded(3.0, 0.0, None)

    def __post_init__(self) -> None:
        check_fields(self)
