"""Smoother configuration (section ``[smoother]`` of a run config TOML)."""

from dataclasses import dataclass, field

from diacube.noise import ProcessNoise
from diacube.validation import bounded, check_fields


@dataclass(frozen=True)
class SmootherConfig:
    """Options of the factor-graph smoothers (iSAM2, fixed-lag, batch).

    Attributes:
        keyframe_interval_s: keyframe spacing where there is no camera frame, s.
        robust_loss: camera-factor loss, 'huber', 'cauchy' or 'none'.
        robust_threshold: loss threshold on the whitened residual norm (sigmas).
        robust_warmup_measurements: iSAM2 / fixed-lag weigh a camera factor once, when it is
            added, at the estimate of that moment; the first this many measurements get unit
            weight, since before them the drifts are still at their priors and every residual
            looks like an outlier (batch re-weighs at every iteration and needs no warm-up).
        estimate_secondary_errors: estimate the secondary gyro's s_h and b_h (patent fig. 5);
            off: they are held at zero.
        estimate_misalignment: estimate the primaries' 6 off-diagonal misalignments.
        estimate_camera_time_offset: estimate the camera latency behind the primaries
            (prior ``camera.time_offset_sigma_ms``; docs/design.md §3).
        estimate_secondary_time_offset: estimate the secondary gyro's latency behind the
            primaries (prior ``secondary.time_offset_sigma_ms``), observed by the delta
            factor through changes of the rate about the secondary axis.
        model_shared_reference: where the camera rows carry an error shared per reference
            image, the batch smoother models it as one attitude variable per reference with
            the rows' own covariances (:mod:`diacube.factors.shared_reference`): exact for
            white own errors, but the frontend's own errors on a stare are correlated over
            seconds, and with them it moves f_e three times further than the default
            (docs/estimator_consistency.md §20). Off, and in iSAM2, fixed-lag and the
            segment-wise batch, the rows are used as independent with the shared error
            added to each.
        focal_min_information_fraction: the focal error is estimated only where the data
            carry at least this fraction of its prior's information (from the solution's
            variance, :func:`diacube.graph.run.focal_information_fraction`); below it the
            log is solved again with the focal error held at its prior, with a warning (a
            staring carrier: 0.6 % in 120 s, 2.5 % in 10 min through the frontend, where
            the estimate moved by +5 of the sigmas those data allow,
            docs/estimator_consistency.md §20).
        misalignment_prior_urad: misalignment prior when the data sheet gives none, urad.
        unknown_attitude_sigma_deg: initial-attitude prior sigma when the log gives none
            (the initial attitude is then taken as identity; a warning says so).
        const_block_s: length of the blocks sharing one constants key, s.
        const_link_sigma_rel: 1-sigma of the link between consecutive constants blocks,
            relative to the prior sigmas (1e-5 over 360 one-hour blocks: 2e-4 prior sigma).
        batch_max_iterations: Gauss-Newton iterations of the batch smoother at most (and
            relinearisation passes of iSAM2 at the end of the log, of each fixed-lag group).
        batch_tolerance: stop when the largest increment, relative to the prior sigmas,
            falls below this.
        batch_segment_s: the batch smoother holds one segment of about this length in
            memory at a time: a log of ``n = round(duration / batch_segment_s) >= 2``
            segments is solved segment by segment (:mod:`diacube.graph.segments`, the same
            steps and covariances to rounding), a shorter one in one graph.
        batch_jobs: processes of the segment-wise batch solve: 2 runs the later half of
            the segments of each pass in a forked second process
            (:mod:`diacube.graph.segment_pair`, the same numbers); 1 runs all in this one.
        fixed_lag_s: window of the fixed-lag smoother, s: a keyframe leaves between this and
            twice this after its last use (groups of this length, :mod:`diacube.graph.fixed_lag`;
            camera references that left are rejected and counted).
        isam2_update_keyframes: keyframes added per iSAM2 update (1: the causal estimate of
            each keyframe uses data up to it; n: up to the end of its batch; the fixed-lag
            smoother's causal estimate is its group's).
        isam2_wildfire_threshold: iSAM2 partial back-substitution threshold, in prior-sigma
            units (the final estimate is always fully back-substituted).
        relinearize_threshold: iSAM2 relinearises the factors of a keyframe or a constants
            block when its attitude or constants estimate moved more than this from their
            linearisation point, prior-sigma units (any component; GTSAM's
            ``relinearizeThreshold``; the fixed-lag smoother converges each group at
            ``fixed_lag.WINDOW_THRESHOLD``).
        causal_covariances: compute the causal marginal covariances at every keyframe.
        noise: drift and scale-factor random walks, shared with the EKF (``[noise]``).
    """

    keyframe_interval_s: float = bounded(0.1, 0.001, 3600.0)
    robust_loss: str = bounded("huber", choices=("huber", "cauchy", "none"))
    robust_threshold: float = bounded(3.0, 0.0, None, lo_open=True)
    robust_warmup_measurements: int = bounded(20, 0, None)
    estimate_secondary_errors: bool = True
    estimate_misalignment: bool = False
    estimate_camera_time_offset: bool = True
    estimate_secondary_time_offset: bool = False
    model_shared_reference: bool = False
    focal_min_information_fraction: float = bounded(0.1, 0.0, None)
    misalignment_prior_urad: float = bounded(1000.0, 0.0, None, lo_open=True)
    unknown_attitude_sigma_deg: float = bounded(10.0, 0.0, 180.0, lo_open=True)
    const_block_s: float = bounded(10.0, 0.0, None, lo_open=True)
    const_link_sigma_rel: float = bounded(1e-5, 0.0, None, lo_open=True)
    batch_max_iterations: int = bounded(8, 1, 1000)
    batch_tolerance: float = bounded(1e-5, 0.0, None, lo_open=True)
    batch_segment_s: float = bounded(600.0, 0.0, None, lo_open=True)
    batch_jobs: int = bounded(2, 1, 2)
    fixed_lag_s: float = bounded(40.0, 0.0, None, lo_open=True)
    isam2_update_keyframes: int = bounded(10, 1, 100000)
    isam2_wildfire_threshold: float = bounded(0.1, 0.0, None)
    relinearize_threshold: float = bounded(0.3, 0.0, None, lo_open=True)
    causal_covariances: bool = True
    noise: ProcessNoise = field(default_factory=ProcessNoise)

    def __post_init__(self) -> None:
        check_fields(self)
