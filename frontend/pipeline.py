"""The image frontend: camera frames -> relative rotations with confidence.

Per test image (every frame after the first):

1. decode, measure texture (:mod:`.confidence`);
2. predict ``R_cref_ctest`` from the last estimate at the last angular rate; match the test
   image's grey levels to the reference's on the region both see (:mod:`.photometry`); KLT-track the
   reference corners from their predicted positions, forward-backward checked
   (:mod:`.tracking`), in the raw test image for small rotations from the reference, else in
   the test image registered onto the reference with the prediction (:mod:`.warp`, tracks
   mapped back); tracks to bearings (:mod:`.bearings`);
3. RANSAC + Gauss-Newton rotation (:mod:`.rotation`); one more pass when the prediction
   was off by more than ``refine_angle_deg``;
4. model test: pure rotation vs two-view geometry (:mod:`.parallax`: chi-square screen,
   coherence screen, F-test);
5. confidence index and gate (:mod:`.confidence`), covariance inflated by 1 / confidence;
6. reference policy (:mod:`.reference`).

Output rows carry ``theta_meas_c = Log R_cref_ctest`` through the nominal K
(diacube/relative_rotations.py), components ``texture``, ``residual``, ``inliers`` (confidence
parts), ``n_tracked``, ``n_inliers``, ``sigma_px`` (fit residual 1-sigma), ``parallax_px``,
``two_view`` (1 when the two-view rotation was used), ``two_view_tested`` (1 when the
two-view fit and F-test ran, :mod:`.parallax`), ``focal_ratio`` (the nuisance
``kappa = f_nom / f_true`` of the focal-consistent fit, :mod:`.rotation` step 3).

Reasons: ``decode_error``, ``no_reference`` (no usable reference image yet), ``few_tracks``,
``few_inliers``, ``parallax`` (rotation model rejected, and the two-view fit unusable or
below the confidence gate), ``low_confidence``.
"""

import contextlib
import math
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields, replace

import cv2
import numpy as np

from diacube import so3
from diacube.frontend import confidence as conf
from diacube.frontend.bearings import CameraModel
from diacube.frontend.config import FrontendConfig
from diacube.frontend.parallax import chi2_screen, residual_coherence, test_two_view
from diacube.frontend.photometry import PhotometricGrid
from diacube.frontend.reference import Reference, keep_after_accepted, make_reference
from diacube.frontend.rotation import (
    RotationFit,
    fit_rotation,
    focal_model_residuals,
    refine_rotation_focal,
)
from diacube.frontend.tracking import track
from diacube.frontend.warp import InfiniteWarp, within_image
from diacube.frontend.windows import WindowMosaic
from diacube.progress import Progress
from diacube.relative_rotations import RelativeRotations
from diacube.streams import CameraFrames

COMPONENTS = (
    "texture",
    "residual",
    "inliers",
    "n_tracked",
    "n_inliers",
    "sigma_px",
    "parallax_px",
    "two_view",
    "two_view_tested",
    "focal_ratio",
)
"""Names of the per-measurement components written by :func:`run_frontend`."""

_REJECTED_SIGMA_RAD = 1.0
"""Covariance 1-sigma of rows without a rotation estimate (never used: not accepted)."""
_MAX_PREDICTION_S = 1.0
"""The angular rate is extrapolated at most this long."""
_OVERLAP_MARGIN_PX = 6.0
"""Residual blocks must map this far inside the test image (half-resolution px): the
high-pass of the zero border of the registered image (5-tap pyramid kernels at half and
quarter resolution) reaches about 6 px in."""
RESIDUAL_NCC_MARGIN = 0.1
"""The residual component is taken from the last check only when that check's correlation
was at least this far above ``ncc_full`` (its score then had a margin at full)."""
RESIDUAL_SIGMA_GROWTH = 1.5
"""A fit residual 1-sigma beyond this multiple of the last check's triggers a check."""
RESIDUAL_INLIER_DROP = 0.9
"""Fewer inliers than this fraction of the last check's trigger a check. On the zoomed grid
an occluder entering the view shows only as lost tracks (the fit's residual stays at the
tracking noise): at 0.8 a 40 % band was first checked two frames late."""


@dataclass
class _Row:
    t_ref: float
    theta: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cov: np.ndarray = field(default_factory=lambda: _REJECTED_SIGMA_RAD**2 * np.eye(3))
    confidence: float = 0.0
    accepted: bool = False
    reason: str = ""
    comp: dict = field(default_factory=lambda: dict.fromkeys(COMPONENTS, 0.0))


class _FrameRng:
    """The RANSAC generator of one frame, ``np.random.default_rng(seed)``, created on the
    first draw (seeding costs about 15 us, and most frames need no RANSAC: the predicted
    rotation explains their tracks, :func:`.rotation.fit_rotation`)."""

    def __init__(self, seed: tuple[int, int]):
        self._seed = seed
        self._rng: np.random.Generator | None = None

    def integers(self, *args, **kwargs) -> np.ndarray:
        if self._rng is None:
            self._rng = np.random.default_rng(self._seed)
        return self._rng.integers(*args, **kwargs)


@dataclass(frozen=True)
class _FitStats:
    """What the residual check of :meth:`Frontend._residual_needed` compares between frames:
    the frame index, the fit's residual 1-sigma (px) and its inlier count."""

    index: int
    sigma_px: float
    n_inliers: int


@dataclass(frozen=True, eq=False)
class _Frame:
    """One decoded image as the frontend uses it.

    Attributes:
        image: decoded grey image (KLT, after :mod:`.photometry` matching).
        half: raw half-resolution image (``cv2.pyrDown``; texture and residual, whose
            measures are gain-free).
        texture_fraction: its exploitable-pixel fraction.
    """

    image: np.ndarray
    half: np.ndarray
    texture_fraction: float


def _angle_rad(R: np.ndarray) -> float:
    """Rotation angle ``|Log R|`` of one rotation matrix, rad (``np.linalg.norm``'s
    arithmetic, without its overhead)."""
    phi = so3.log_one(R)
    return math.sqrt(float(phi @ phi))


def decode(data: bytes) -> np.ndarray | None:
    """Grey uint8 image of one encoded frame, or None when it cannot be decoded."""
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)


class Frontend:
    """Stateful frontend over one camera stream (:func:`run_frontend` drives it).

    Args:
        camera: nominal camera model of the stream.
        config: options.
        windows: track on the tracked windows' mosaics when they suffice
            (:mod:`.windows`); False: always on the whole images.
    """

    def __init__(self, camera: CameraModel, config: FrontendConfig, windows: bool = True):
        self.camera = camera
        self.windows = windows
        self._mosaic: tuple[Reference, WindowMosaic] | None = None
        self.window_fallbacks = 0  # frames tracked on the whole images instead
        self.config = config
        self.warp = InfiniteWarp(camera, config.register_zoom)
        self.warp_half = InfiniteWarp(camera.scaled(0.5))
        self.grid = PhotometricGrid(camera)
        corners = conf.block_corners_px(
            (self.warp_half.camera.height_px, self.warp_half.camera.width_px)
        )
        # Bearings of the residual blocks' corners (fixed per camera).
        self._block_bearings = self.warp_half.camera.bearings(corners.reshape(-1, 2)).reshape(
            (*corners.shape[:-1], 3)
        )
        self.reference: Reference | None = None
        self._last: tuple[float, np.ndarray] | None = None  # (t, R_cref_ctest) accepted
        self._omega_c = np.zeros(3)  # last angular rate in c, rad/s
        # Last residual check: (reference index, correlation, fit statistics).
        self._checked: tuple[int, float, _FitStats] | None = None

    # ----------------------------------------------------------------------------------
    def process(self, index: int, t_s: float, img: np.ndarray | None) -> _Row | None:
        """One frame; returns its measurement row (None for the very first reference).

        The RANSAC draws of frame ``index`` come from its own generator, seeded with
        ``(config.seed, index)``: a frame's result does not depend on how many frames were
        processed before it (the segments of :mod:`.segments` rely on it)."""
        self.rng = _FrameRng((self.config.seed, index))
        if img is None:
            return _Row(t_ref=self._t_ref(t_s), reason="decode_error")
        if img.shape != (self.camera.height_px, self.camera.width_px):
            return _Row(t_ref=self._t_ref(t_s), reason="decode_error")
        half = cv2.pyrDown(img)
        frame = _Frame(
            img,
            half,
            conf.exploitable_fraction(half, self.config.texture_gradient_dn),
        )
        if self.reference is None:
            first = index == 0
            self._set_reference(index, t_s, frame)
            return None if first else _Row(t_ref=t_s, reason="no_reference")
        row = self._measure(index, t_s, frame)
        self._update_reference(index, t_s, frame, row)
        every = self.config.segment_frames
        if every and index % every == 0 and self.reference.index != index:
            self._set_reference(index, t_s, frame)  # segment boundary (config.segment_frames)
        return row

    def _t_ref(self, t_s: float) -> float:
        return self.reference.t_s if self.reference is not None else t_s

    def _set_reference(self, index: int, t_s: float, frame: _Frame) -> bool:
        ref = make_reference(
            index,
            t_s,
            frame.image,
            frame.half,
            frame.texture_fraction,
            self.camera,
            self.config,
            self.grid,
        )
        if ref is None:
            return False
        self.reference = ref
        self._last = (t_s, np.eye(3))
        return True

    def _predict(self, t_s: float) -> np.ndarray:
        t_last, R_last = self._last
        dt = min(t_s - t_last, _MAX_PREDICTION_S)
        return R_last @ so3.exp_one(self._omega_c * dt)

    # ----------------------------------------------------------------------------------
    def _track_and_fit(self, norm: np.ndarray, R_pred: np.ndarray, levels: int | None = None):
        """Register the grey-level matched test image ``norm`` with ``R_pred``, track
        (``levels`` pyramid levels, default the config's), fit. Returns (fit or None, b_ref,
        b_test, n)."""
        ref, cam = self.reference, self.camera
        cfg = self.config if levels is None else replace(self.config, klt_levels=levels)
        q = cam.project(ref.bearings @ R_pred)  # predicted positions in the test image
        inside = within_image(q, cam, cfg.klt_window_px / 2 + 1)
        if _angle_rad(R_pred) < np.radians(cfg.register_angle_deg):
            # Small rotation from the reference: track on the raw test image from the
            # predicted positions (resampling it would bias KLT towards the prediction).
            pts_t, ok = track(ref.image, norm, ref.pts_px[inside], cfg, pts_init=q[inside])
            b_ref = ref.bearings[inside][ok]
            b_test = cam.bearings(pts_t[ok])
        else:
            pts_w, ok = self._track_registered(self.warp.warp(norm, R_pred), inside, cfg)
            b_ref = ref.bearings[inside][ok]
            # W(q) = I_test(h(z(q))): a point q of the registered image has the bearing
            # R^T b(z(q)). On a zoomed grid KLT's window sees the reference's pattern scaled
            # by 1 + zoom, which moves z(q) by -zoom m (tracking.window_moments).
            p_test = self.warp.to_reference(pts_w[ok])
            if ref.window_moments_px is not None:
                p_test = p_test + cfg.register_zoom * ref.window_moments_px[inside][ok]
            b_test = cam.bearings(p_test) @ R_pred
        n = len(b_ref)
        if n < cfg.min_inliers:
            return None, b_ref, b_test, n
        return self._fit(b_ref, b_test, R_pred), b_ref, b_test, n

    def _track_registered(
        self, warped: np.ndarray, inside: np.ndarray, cfg: FrontendConfig
    ) -> tuple[np.ndarray, np.ndarray]:
        """KLT of the reference corners ``inside`` into the registered test image
        ``warped``: on the tracked windows' mosaics (:mod:`.windows`) when they hold every
        kept track, else on the whole images. Returns registered-image positions and the
        kept mask."""
        ref = self.reference
        mosaic = self._window_mosaic(cfg)
        if mosaic is not None:
            tracked = mosaic.track(warped, inside, cfg)
            if tracked is not None:
                return tracked
            self.window_fallbacks += 1
        pts_ref = ref.pts_px[inside]
        return track(ref.image, warped, pts_ref, cfg, pts_init=self.warp.to_registered(pts_ref))

    def _window_mosaic(self, cfg: FrontendConfig) -> WindowMosaic | None:
        """The current reference's :class:`.windows.WindowMosaic` (built on first use), or
        None when KLT reads more than the windows (pyramid levels) or the frontend was
        built without it."""
        if not self.windows or cfg.klt_levels > 0:
            return None
        ref = self.reference
        if self._mosaic is None or self._mosaic[0] is not ref:
            start = self.warp.to_registered(ref.pts_px)
            self._mosaic = (ref, WindowMosaic(ref.image, ref.pts_px, start, cfg.klt_window_px))
        return self._mosaic[1]

    def _fit(self, b_ref: np.ndarray, b_test: np.ndarray, R_pred: np.ndarray):
        """The rotation fit of the bearing pairs (RANSAC seeded with ``R_pred``)."""
        cfg = self.config
        return fit_rotation(
            b_ref,
            b_test,
            self.camera.focal_px,
            cfg.ransac_threshold_px,
            cfg.ransac_iterations,
            self.rng,
            R_prior=R_pred,
        )

    def _measure(self, index: int, t_s: float, frame: _Frame) -> _Row:
        cfg, ref, image = self.config, self.reference, frame.image
        row = _Row(t_ref=ref.t_s)
        texture = conf.texture_score(min(frame.texture_fraction, ref.texture_fraction), cfg)
        if texture < cfg.confidence_threshold:
            # The other components are at most 1: the index cannot reach the gate, so the
            # frame (lens cap, fog) is rejected without tracking.
            row.comp["texture"] = texture
            row.reason = "low_confidence"
            return row
        R_pred = self._predict(t_s)
        # Grey levels matched once, on the region the prediction says both images see.
        norm = self.grid.match(ref.grid_values, image, R_pred)
        fit, b_ref, b_test, n = self._track_and_fit(norm, R_pred)
        R_used = R_pred  # the rotation the final tracks started from
        if fit is None and n < cfg.min_inliers:
            # Lost track (a poor prediction after an outage): retry with a deeper pyramid.
            fit, b_ref, b_test, n = self._track_and_fit(norm, R_pred, cfg.klt_recovery_levels)
        if fit is not None:
            off = _angle_rad(R_pred.T @ fit.R_cref_ctest)
            if off > np.radians(cfg.refine_angle_deg):
                fit2, b2r, b2t, n2 = self._track_and_fit(norm, fit.R_cref_ctest)
                if fit2 is not None:
                    R_used = fit.R_cref_ctest
                    fit, b_ref, b_test, n = fit2, b2r, b2t, n2
        row.comp["n_tracked"] = float(n)
        if fit is None:
            row.reason = "few_tracks"
            return row
        R, theta, cov_ls, kappa, inliers, two_view, parallax_px, tested = self._select_model(
            fit, b_ref, b_test
        )
        row.comp["two_view_tested"] = float(tested)
        if R is None:
            row.reason = "parallax"
            row.comp["parallax_px"] = parallax_px
            return row
        n_inl = int(inliers.sum())
        inl_score = conf.inlier_score(n_inl, n, cfg)
        stats = _FitStats(index, fit.sigma_px, n_inl)
        if self._residual_needed(stats, texture, inl_score, two_view):
            residual = self._residual(frame, R, stats)
        else:
            residual = 1.0
        c = conf.combine(texture, residual, inl_score)
        row.theta = theta
        if not two_view:
            cov_ls = self._registered_covariance(cov_ls, R_used, R)
        row.cov = conf.inflate_covariance(cov_ls, c, cfg)
        row.confidence = c
        row.comp.update(
            texture=texture,
            residual=residual,
            inliers=inl_score,
            n_inliers=float(n_inl),
            sigma_px=fit.sigma_px,
            parallax_px=parallax_px,
            two_view=float(two_view),
            focal_ratio=kappa,
        )
        if n_inl < cfg.min_inliers:
            row.reason = "few_inliers"
        elif c < cfg.confidence_threshold:
            # With parallax the infinite-homography registration cannot hold.
            row.reason = "parallax" if two_view else "low_confidence"
        else:
            row.accepted = True
        return row

    def _residual(self, frame: _Frame, R: np.ndarray, stats: "_FitStats") -> float:
        """The residual component: the registered correlation of the half-resolution images
        (:mod:`.confidence`), remembered with ``stats`` as the reference's last check."""
        ref = self.reference
        warped_half = self.warp_half.warp(frame.half, R)
        inside = self.warp_half.inside(self._block_bearings, R, _OVERLAP_MARGIN_PX)
        ncc = conf.registered_correlation(
            ref.highpass_half, conf.highpass(warped_half), inside, ref.highpass_energy
        )
        self._checked = (ref.index, ncc, stats)
        return conf.residual_score(ncc, self.config)

    def _residual_needed(
        self, stats: "_FitStats", texture: float, inl_score: float, two_view: bool
    ) -> bool:
        """Whether the residual component must be measured on this frame, or can be taken
        as full (1) from the reference's last check (docs/frontend.md, "Residual on demand").

        It is measured on the first measurement against each reference, at least every
        ``residual_check_frames`` frames, and whenever anything suggests it could be below
        full: the last check's correlation within ``RESIDUAL_NCC_MARGIN`` of ``ncc_full``,
        a texture or inlier component below full, the two-view model, or fit statistics
        that moved since the last check (residual 1-sigma beyond ``RESIDUAL_SIGMA_GROWTH``
        times, inliers below ``RESIDUAL_INLIER_DROP`` times the last check's).
        """
        every = self.config.residual_check_frames
        if every <= 1 or self._checked is None:
            return True
        ref_index, ncc, last = self._checked
        return (
            ref_index != self.reference.index
            or stats.index - last.index >= every
            or ncc < self.config.ncc_full + RESIDUAL_NCC_MARGIN
            or texture < 1.0
            or inl_score < 1.0
            or two_view
            or stats.sigma_px > RESIDUAL_SIGMA_GROWTH * last.sigma_px
            or stats.n_inliers < RESIDUAL_INLIER_DROP * last.n_inliers
        )

    def _registered_covariance(
        self, cov_ls_rad2: np.ndarray, R_used: np.ndarray, R: np.ndarray
    ) -> np.ndarray:
        """The rotation-model covariance (rad^2) given where the tracks ran.

        - On the raw test image: ``cov_ls``.
        - On the test image registered with ``R_used`` on the reference's own grid
          (``register_zoom = 0``): ``cov_ls + (registration_pull |Log(R_used^T R)|)^2 I``.
          The pull towards ``R_used`` moves all tracks together, so it is a rotation error
          that the residuals do not show (docs/frontend.md, "Registration pull").
        - On the zoomed grid (``register_zoom > 0``): ``zoom_covariance_scale cov_ls``. The
          zoom removes the pull, so the term would count an error that is not there; and
          there ``cov_ls`` exceeds the error (calibrated, cause not traced: docs/frontend.md,
          "Registration grid").
        """
        cfg = self.config
        if _angle_rad(R_used) < np.radians(cfg.register_angle_deg):
            return cov_ls_rad2
        if cfg.register_zoom > 0.0:
            return cfg.zoom_covariance_scale * cov_ls_rad2
        off = _angle_rad(R_used.T @ R)
        return cov_ls_rad2 + (cfg.registration_pull * off) ** 2 * np.eye(3)

    def _select_model(self, fit: RotationFit, b_ref: np.ndarray, b_test: np.ndarray):
        """Pure rotation (focal-consistent fit) unless the tests of :mod:`.parallax` reject it.

        Returns (R or None, theta_meas, covariance, kappa, inlier mask, two_view flag,
        parallax_px, whether the two-view test ran).
        """
        cfg, cam = self.config, self.camera
        inl = fit.inliers
        focal = refine_rotation_focal(
            fit.R_cref_ctest,
            b_ref[inl],
            b_test[inl],
            cam.focal_px,
            max(fit.sigma_px, 1e-3),
            cfg.focal_error_sigma,
        )
        e = focal.residuals_px
        rotation = (
            fit.R_cref_ctest,
            focal.theta_meas,
            focal.cov_theta_meas_rad2,
            focal.kappa,
            inl,
            False,
        )
        ratio = inl.sum() / len(inl)
        rms_px = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
        screen_ok = chi2_screen(e, cfg.tracking_sigma_px, cfg.model_test_alpha)
        if ratio >= conf.INLIER_RATIO_FULL and (screen_ok or rms_px <= cfg.min_parallax_px):
            # Most points fit a rotation, with residuals consistent with noise or too small
            # to be a parallax that matters: no two-view test needed.
            return (*rotation, 0.0, False)
        pts_px = cam.focal_px * b_ref[:, :2] / b_ref[:, 2:3]
        e_all = focal_model_residuals(focal, b_ref, b_test, cam.focal_px)
        if residual_coherence(pts_px, e_all) < cfg.parallax_coherence_min:
            # More than the nominal noise, but independent from track to track: noisy
            # tracks (motion blur), not parallax.
            return (*rotation, 0.0, False)
        test = test_two_view(
            b_ref,
            b_test,
            fit.R_cref_ctest,
            cam,
            cfg.ransac_threshold_px,
            cfg.model_test_alpha,
            cfg.seed,
            cfg.focal_error_sigma,
            cfg.min_parallax_px,
        )
        if test is None or test.pure_rotation:
            return (*rotation, 0.0 if test is None else test.parallax_px, True)
        if test.inliers.sum() < cfg.min_inliers:
            return None, None, None, 1.0, inl, True, test.parallax_px, True
        R2 = test.R_cref_ctest
        return (
            R2,
            so3.log_one(R2),
            test.cov_theta_rad2,
            1.0,
            test.inliers,
            True,
            test.parallax_px,
            True,
        )

    # ----------------------------------------------------------------------------------
    def _update_reference(self, index: int, t_s: float, frame: _Frame, row: _Row) -> None:
        if row.accepted:
            R = so3.exp_one(row.theta)
            t_last, R_last = self._last
            if t_s > t_last:
                self._omega_c = so3.log_one(R_last.T @ R) / (t_s - t_last)
            self._last = (t_s, R)
            angle = math.sqrt(float(row.theta @ row.theta))
            n_tracked = int(row.comp["n_tracked"])
            if not keep_after_accepted(
                angle, n_tracked, self.reference, t_s, self.camera, self.config
            ):
                self._set_reference(index, t_s, frame)
            return
        # Rejected: a usable current image means the relation to the reference failed.
        self._set_reference(index, t_s, frame)


@dataclass
class FrontendTiming:
    """Where the frontend spent its time, measured frame by frame.

    Decoding runs in a thread ahead of the tracking (:func:`decoded_frames`), so the two
    overlap; the CPU seconds are per thread.

    Attributes:
        frames: frames processed.
        decode_s, decode_cpu_s: reading and JPEG decoding, wall and thread CPU seconds.
        process_s, process_cpu_s: everything else (the frontend proper).
    """

    frames: int = 0
    decode_s: float = 0.0
    decode_cpu_s: float = 0.0
    process_s: float = 0.0
    process_cpu_s: float = 0.0

    def add(self, other: "FrontendTiming") -> None:
        """Accumulate ``other`` (e.g. a worker's timing) into this one."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


PREFETCH_FRAMES = 8
"""Frames read and decoded ahead of the tracking."""


def decoded_frames(data: Iterable[bytes], timing: FrontendTiming) -> Iterator[np.ndarray | None]:
    """``decode`` of each frame of ``data``, in order, computed by a thread up to
    :data:`PREFETCH_FRAMES` ahead (reading the file and ``cv2.imdecode`` release the GIL, so
    decoding overlaps the tracking of the previous frames)."""
    out: queue.Queue = queue.Queue(maxsize=PREFETCH_FRAMES)
    stop = threading.Event()
    end = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                out.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            clock, cpu = time.perf_counter, time.thread_time
            blobs = iter(data)
            while True:
                t0, c0 = clock(), cpu()
                blob = next(blobs, end)
                if blob is end:
                    break
                img = decode(blob)
                if not put((img, clock() - t0, cpu() - c0)):
                    return
            put(end)
        except Exception as exc:  # noqa: BLE001 (handed to the consumer, raised there)
            put(exc)

    worker = threading.Thread(target=produce, name="frontend-decode", daemon=True)
    worker.start()
    try:
        while True:
            item = out.get()
            if item is end:
                return
            if isinstance(item, Exception):
                raise item
            img, wall_s, cpu_s = item
            timing.decode_s += wall_s
            timing.decode_cpu_s += cpu_s
            yield img
    finally:
        stop.set()
        worker.join()


def frontend_rows(
    camera: CameraFrames,
    config: FrontendConfig,
    start_index: int = 0,
    timing: FrontendTiming | None = None,
    on_frame=None,
) -> list[tuple[int, float, _Row]]:
    """``(frame index, t_test, row)`` of every frame of ``camera`` that yields a row.

    Args:
        camera: the frames (all of a log, or a segment of it).
        config: frontend options.
        start_index: log index of ``camera``'s first frame; a segment starting after the
            log's first frame takes its first usable frame as reference and gives its first
            frame a ``no_reference`` row.
        timing: accumulates the decode and processing times.
        on_frame: called after each frame (progress).
    """
    fe = Frontend(CameraModel.from_info(camera.info), config)
    timing = FrontendTiming() if timing is None else timing
    rows: list[tuple[int, float, _Row]] = []
    clock, cpu = time.perf_counter, time.thread_time
    images = decoded_frames(camera.data, timing)
    for k, (t, img) in enumerate(zip(camera.t_s, images, strict=True)):
        t1, c1 = clock(), cpu()
        row = fe.process(start_index + k, float(t), img)
        timing.frames += 1
        timing.process_s += clock() - t1
        timing.process_cpu_s += cpu() - c1
        if row is not None:
            rows.append((start_index + k, float(t), row))
        if on_frame is not None:
            on_frame()
    return rows


def to_rotations(rows: list[tuple[int, float, _Row]]) -> RelativeRotations:
    """The :class:`RelativeRotations` of :func:`frontend_rows` rows."""
    m = len(rows)
    return RelativeRotations(
        t_ref_s=np.array([r.t_ref for _, _, r in rows]),
        t_test_s=np.array([t for _, t, _ in rows]),
        theta_meas_c=np.array([r.theta for _, _, r in rows]).reshape(m, 3),
        cov_c_rad2=np.array([r.cov for _, _, r in rows]).reshape(m, 3, 3),
        confidence=np.array([r.confidence for _, _, r in rows]),
        accepted=np.array([r.accepted for _, _, r in rows], dtype=bool),
        reason=tuple(r.reason for _, _, r in rows),
        components={k: np.array([r.comp[k] for _, _, r in rows]) for k in COMPONENTS},
    )


def concatenate_rotations(parts: Sequence[RelativeRotations]) -> RelativeRotations:
    """The :func:`to_rotations` rows of consecutive segments as one stream: the same arrays
    as :func:`to_rotations` of all their rows, without holding the rows' Python objects
    (about 1.2 kB per frame, docs/design.md §9) until the last segment is done."""
    return RelativeRotations(
        t_ref_s=np.concatenate([p.t_ref_s for p in parts]),
        t_test_s=np.concatenate([p.t_test_s for p in parts]),
        theta_meas_c=np.concatenate([p.theta_meas_c for p in parts]),
        cov_c_rad2=np.concatenate([p.cov_c_rad2 for p in parts]),
        confidence=np.concatenate([p.confidence for p in parts]),
        accepted=np.concatenate([p.accepted for p in parts]),
        reason=tuple(r for p in parts for r in p.reason),
        components={k: np.concatenate([p.components[k] for p in parts]) for k in COMPONENTS},
    )


def run_frontend(
    camera: CameraFrames,
    config: FrontendConfig,
    progress: bool = True,
    timing: FrontendTiming | None = None,
) -> RelativeRotations:
    """Relative rotations of every test image of a camera stream, one reference chain
    over the whole stream, in this process (module docstring; :func:`.segments.run_segmented`
    is the parallel equivalent).

    Args:
        camera: encoded frames and CameraInfo (nominal K, plumb_bob D).
        config: frontend options.
        progress: show a progress bar (on a terminal, unless --quiet).
        timing: if given, accumulates the decode and processing times.

    Returns:
        One row per frame after the first; rejected rows have ``accepted`` False, a reason,
        and a zero rotation with a 1 rad^2 covariance.
    """
    n = len(camera.t_s)
    bar = Progress("frontend", total=n) if progress else contextlib.nullcontext()
    with bar:
        on_frame = bar.advance if progress else None
        return to_rotations(frontend_rows(camera, config, timing=timing, on_frame=on_frame))


ROW_BLOCK = 4096
"""Measurements per block of :func:`for_estimators` (its temporaries, whatever the log)."""


def for_estimators(
    rotations: RelativeRotations,
    config: FrontendConfig,
    empty: Callable[[tuple[int, ...]], np.ndarray] = np.empty,
) -> RelativeRotations:
    """``rotations`` with the error shared by one reference added to the covariances: what
    every estimator that treats measurements as independent is handed.

    The ``n`` accepted measurements against one reference share that reference's error
    ``s ~ N(0, S)``, ``S = diag(shared_sigma_perp^2, shared_sigma_perp^2,
    shared_sigma_axial^2)`` (docs/frontend.md, "Shared reference error"), besides their own
    errors ``C_k``. Adding ``n S`` to each covariance gives the ``n`` measurements, used as
    independent, the information ``n (C + n S)^-1 = (S + C / n)^-1`` (equal ``C_k = C``):
    exactly that of their mean, so a reference measured a thousand times at rest counts as
    one shared error, not a thousand. Rejected rows are left as they are. The covariances
    without the term and ``S`` itself go along (``own_cov_c_rad2``, ``shared_cov_c_rad2``)
    for the smoothers, which model the shared error as a variable
    (:mod:`diacube.factors.shared_reference`).

    The covariances ``C + n S`` are written into ``empty(shape)`` (a file-backed array
    from the caller, docs/design.md §9) :data:`ROW_BLOCK` rows at a time; ``S`` is one
    matrix seen by every row (a read-only broadcast view), not a copy per row.
    """
    acc = np.asarray(rotations.accepted, bool)
    _, index, counts = np.unique(rotations.t_ref_s[acc], return_inverse=True, return_counts=True)
    n = np.zeros(len(rotations))
    n[acc] = counts[index]
    perp, axial = (
        np.radians(config.shared_sigma_perp_deg),
        np.radians(config.shared_sigma_axial_deg),
    )
    S = np.diag([perp**2, perp**2, axial**2])
    cov = empty(np.shape(rotations.cov_c_rad2))
    for a in range(0, len(rotations), ROW_BLOCK):
        b = a + ROW_BLOCK
        cov[a:b] = rotations.cov_c_rad2[a:b] + n[a:b, None, None] * S
    return replace(
        rotations,
        cov_c_rad2=cov,
        own_cov_c_rad2=rotations.cov_c_rad2,
        shared_cov_c_rad2=np.broadcast_to(S, (len(rotations), 3, 3)),
    )
