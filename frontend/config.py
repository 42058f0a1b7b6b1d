"""Frontend configuration (section ``[frontend]`` of a run config TOML)."""

from dataclasses import dataclass

from diacube.validation import bounded, check_fields


@dataclass(frozen=True)
class FrontendConfig:
    """Options of the image frontend (docs/frontend.md).

    Attributes:
        max_corners: corners detected on a reference image (at half resolution; 100 keep
            the median error 10x below the targets, and the KLT time is proportional).
        corner_quality: Shi-Tomasi quality level, relative to the best corner.
        min_corner_distance_px: minimum distance between corners.
        min_reference_corners: an image with fewer corners cannot become the reference.
        klt_window_px: KLT window side.
        klt_levels: KLT pyramid levels above the base image (0: the base only; the
            predicted positions start KLT within a pixel or two, and a lost track retries
            with ``klt_recovery_levels``; one level cost 0.2 ms/frame more for the same
            accuracy, docs/frontend.md "Cost per frame").
        klt_recovery_levels: levels of the retry when tracking is lost (after an outage
            the predicted rotation can be off by several degrees).
        register_angle_deg: below this predicted rotation from the reference, KLT tracks
            on the raw test image from the predicted positions; above it, on the test image
            registered with the predicted rotation (the translation-only KLT window then
            holds under large rolls: at 10-20 deg from the reference it halves the error).
            0 (the default): every frame is registered. On the raw image KLT pulls every
            track towards a whole-pixel displacement together (sub-pixel rotations of a
            staring carrier read 3-5 % short); on the zoomed grid it does not, at about
            0.2 ms per frame (docs/frontend.md, "Registration grid").
        register_zoom: the registered image is sampled on a grid scaled by ``1 +
            register_zoom`` about the principal point (frontend/warp.py), so the features'
            sub-pixel phases spread over the image. On the reference's own grid (0) KLT
            pulls every track towards the prediction together, 2.5-3.5 % of the
            prediction's error (the vehicle s_x bias, docs/estimator_consistency.md §19);
            0.01 (the default) removes the pull.
        registration_pull: fraction of the offset between the registration rotation and the
            estimate by which registered tracks are pulled towards the registration rotation
            (measured on rendered sequences); its square times the offset squared is added
            to the covariance per axis (docs/frontend.md, "Registration pull"). Only on the
            reference's own grid (``register_zoom = 0``): the zoom removes the pull.
        zoom_covariance_scale: multiplies the least-squares covariance of the frames tracked
            on the zoomed registration grid (``register_zoom > 0``), which has no
            registration-pull term (calibrated on the rendered 12 s sequences: NEES mean
            2.95 over seeds 1-6; docs/frontend.md, "Registration grid").
        fb_max_px: largest forward-backward KLT disagreement of a kept track.
        ransac_threshold_px: inlier threshold of the rotation RANSAC (image distance).
        ransac_iterations: 2-point hypotheses drawn per image.
        min_inliers: fewer inliers reject the measurement.
        tracking_sigma_px: nominal KLT error 1-sigma; a rotation fit whose residuals exceed
            it significantly triggers the parallax test.
        model_test_alpha: significance level of the pure-rotation tests (chi-square, F).
        min_parallax_px: smallest excess residual of the rotation model over the
            two-view model that counts as parallax (with the F-test, frontend/parallax.py).
        parallax_coherence_min: rotation-model residuals beyond the noise count as
            parallax (and go to the two-view test) only when their spatial coherence (RMS
            over the neighbour-difference noise, frontend/parallax.py step 2) reaches this;
            independent track noise gives about 1.
        refine_angle_deg: re-warp and re-track when the estimate differs from the
            prediction by more than this.
        max_rotation_fov_fraction: reference kept while the rotation from it is below this
            fraction of the horizontal field of view (patent: a quarter).
        min_tracked_fraction: reference kept while at least this fraction of its corners
            is tracked.
        max_reference_age_s: reference kept at most this long (0: no limit).
        confidence_threshold: gate: measurements below it are rejected.
        texture_gradient_dn: a pixel is exploitable when its gradient magnitude (grey
            levels per pixel) exceeds this.
        texture_full_fraction: exploitable-pixel fraction giving texture score 1.
        ncc_zero: high-pass normalised cross-correlation of the registered images giving
            residual score 0 (unrelated images sit near 0).
        ncc_full: correlation giving residual score 1.
        residual_check_frames: the residual component is measured on the first frame
            against each reference, at least every this many frames, and on every frame whose
            other components or fit statistics say it could be below full; in between it is
            full (docs/frontend.md, "Residual on demand"). 1: measured on every frame.
        inliers_full: inlier count giving full inlier-count credit.
        sigma_floor_deg: covariance floor added per axis (unmodelled errors), deg.
        covariance_scale: multiplies the least-squares covariance (calibrated on
            rendered sequences, docs/frontend.md).
        focal_error_sigma: prior 1-sigma (fraction) of the focal error in the
            focal-consistent rotation fit (frontend/rotation.py, step 3).
        seed: RANSAC sampling seed.
        shared_sigma_perp_deg: 1-sigma of the error shared by all measurements against one
            reference, perpendicular to the optical axis, deg (measured, docs/frontend.md,
            "Shared reference error"); the covariances handed to the estimators get it
            times the number of measurements of the reference (pipeline.for_estimators).
        shared_sigma_axial_deg: the same about the optical axis, deg.
        segment_frames: the reference is renewed at every frame whose index is a multiple
            of this (when that image can be a reference), so the log is processed as
            independent segments in parallel (frontend/segments.py); 0: never (one chain).
    """

    max_corners: int = bounded(100, 8, 100000)
    corner_quality: float = bounded(0.01, 0.0, 1.0, lo_open=True)
    min_corner_distance_px: float = bounded(12.0, 0.0, None)
    min_reference_corners: int = bounded(40, 3, 100000)
    klt_window_px: int = bounded(11, 3, 255)
    klt_levels: int = bounded(0, 0, 10)
    klt_recovery_levels: int = bounded(4, 0, 10)
    register_angle_deg: float = bounded(0.0, 0.0, 180.0)
    register_zoom: float = bounded(0.01, 0.0, 0.1)
    registration_pull: float = bounded(0.005, 0.0, 1.0)
    zoom_covariance_scale: float = bounded(0.75, 0.0, 1.0, lo_open=True)
    fb_max_px: float = bounded(0.3, 0.0, None, lo_open=True)
    ransac_threshold_px: float = bounded(1.0, 0.0, None, lo_open=True)
    ransac_iterations: int = bounded(100, 1, 1000000)
    min_inliers: int = bounded(30, 2, 100000)
    tracking_sigma_px: float = bounded(0.15, 0.0, None, lo_open=True)
    model_test_alpha: float = bounded(1e-3, 0.0, 1.0, lo_open=True, hi_open=True)
    min_parallax_px: float = bounded(0.5, 0.0, None)
    parallax_coherence_min: float = bounded(2.0, 1.0, None)
    refine_angle_deg: float = bounded(0.5, 0.0, 180.0)
    max_rotation_fov_fraction: float = bounded(0.25, 0.0, 1.0, lo_open=True)
    min_tracked_fraction: float = bounded(0.3, 0.0, 1.0)
    max_reference_age_s: float = bounded(0.0, 0.0, None)
    confidence_threshold: float = bounded(0.5, 0.0, 1.0)
    texture_gradient_dn: float = bounded(3.0, 0.0, None)
    texture_full_fraction: float = bounded(0.3, 0.0, 1.0, lo_open=True)
    ncc_zero: float = bounded(0.2, -1.0, 1.0)
    ncc_full: float = bounded(0.7, -1.0, 1.0)
    residual_check_frames: int = bounded(10, 1, 100000)
    inliers_full: int = bounded(60, 1, 1000000)
    sigma_floor_deg: float = bounded(0.0003, 0.0, None)
    covariance_scale: float = bounded(1.0, 0.0, None, lo_open=True)
    focal_error_sigma: float = bounded(0.01, 0.0, 1.0, lo_open=True)
    seed: int = bounded(0, 0, 2**63 - 1)
    shared_sigma_perp_deg: float = bounded(0.0004, 0.0, None)
    shared_sigma_axial_deg: float = bounded(0.001, 0.0, None)
    segment_frames: int = bounded(3000, 0, None)

    def __post_init__(self) -> None:
        check_fields(self)
