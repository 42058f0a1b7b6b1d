"""Camera renderer: pinhole views of a scene at infinity, with sensor effects and degradations.

Each frame at time ``t`` is a pinhole view of an equirectangular panorama in n
(:mod:`diacube.sim.panorama`) with camera attitude ``R_nc(t) = R_nb(t) R_bc`` (docs/design.md §2).
A pixel ``p`` (distorted, OpenCV convention, pixel centres at integers) sees the direction

``d_n = R_nc normalize(undistort(K_true^-1 [p, 1], D))``,
``K_true = [[f_true, 0, c_x], [0, f_true, c_y], [0, 0, 1]]``, ``f_true = f_nom / (1 + f_e)``,

so with the NOMINAL ``K`` carried by :class:`~diacube.streams.CameraInfo`, rotations
perpendicular to the optical axis look ``1 / (1 + f_e)`` times their true size:
``theta_true_c = diag(1 + f_e, 1 + f_e, 1) theta_meas_c`` (diacube.sensors). Two frames of a
scene at infinity are related by the infinite homography ``K R_cref_ctest^T K^-1`` (no
distortion).

The image is sampled from the panorama with ``cv2.remap`` (bilinear), averaged over
sub-exposure instants when the camera turns by more than half a pixel during the exposure
(motion blur), then degraded by the active :class:`~diacube.sim.camera_effects.CameraEffect`
s, given Gaussian sensor noise, quantised to 8 bits and JPEG-encoded.
"""

import dataclasses
import itertools
import os
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from diacube.progress import track
from diacube.sensors import SensorSpec
from diacube.sim.camera_effects import CameraEffect
from diacube.sim.panorama import direction_to_pixel, procedural_panorama
from diacube.streams import CameraFrames, CameraInfo

DEFAULT_EXPOSURE_S = 0.004
"""Exposure time of a normal frame, s (its motion blur is rendered from the true motion)."""
DEFAULT_IMAGE_NOISE_DN = 2.0
"""Sensor noise 1-sigma, grey levels (8-bit digital numbers)."""
DEFAULT_JPEG_QUALITY = 90
"""JPEG quality of the encoded frames."""

_BLUR_STEP_PX = 0.5
"""Sub-exposure renders are spaced at most this far apart (image motion, px)."""
_MAX_SUB_EXPOSURES = 16
"""Upper bound on the number of sub-exposure renders of one frame."""
_BLUR_KERNEL_MAX_PX = 25.0
"""Length of the directional blur kernel of a 'motion_blur' effect of strength 1, px."""
_FOG_LEVEL_DN = 200.0
"""Grey level of the fog veil."""
_LENS_CAP_LEVEL_DN = 3.0
"""Grey level behind a lens cap (sensor offset)."""
_LOW_TEXTURE_SIGMA_PX = 30.0
"""Scale above which a 'low_texture' scene keeps its shading, px."""
_OCCLUDER_SPEED_PXPS = 120.0
"""Horizontal speed of the moving occluder band, px/s."""
_EXPOSURE_PERIOD_S = 4.0
"""Period of the gain oscillation of an 'exposure' effect, s."""
_EXPOSURE_MAX_LOG_GAIN = np.log(3.0)
"""Peak log-gain of an 'exposure' effect of strength 1 (gain from 1/3 to 3)."""
MAX_RENDER_JOBS = 2
"""Render processes by default (this machine has 2 cores)."""
RENDER_BATCH = 100
"""Frames per render task."""
PARALLEL_MIN_FRAMES = 300
"""Fewer frames are rendered in this process (starting workers costs about a second)."""
_PAD_PX = 2
"""Panorama padding: wrapped columns (360 deg) and replicated rows (poles)."""


def camera_matrix(focal_px: float, width_px: int, height_px: int) -> np.ndarray:
    """Pinhole K with square pixels and the principal point at the image centre.

    The centre is ``((W - 1) / 2, (H - 1) / 2)`` in OpenCV pixel coordinates (pixel centres
    at integers).
    """
    return np.array(
        [
            [focal_px, 0.0, (width_px - 1) / 2.0],
            [0.0, focal_px, (height_px - 1) / 2.0],
            [0.0, 0.0, 1.0],
        ]
    )


def pixel_rays_c(K: np.ndarray, D: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """Unit ray in c of every (distorted) pixel centre, (H, W, 3) float32.

    ``ray = normalize([x, y, 1])``, ``(x, y) = undistort(K^-1 p, D)`` (iterated to 1e-10).
    """
    u, v = np.meshgrid(np.arange(width_px, dtype=np.float64), np.arange(height_px))
    pix = np.stack([u.ravel(), v.ravel()], axis=-1)[:, None, :]
    if np.any(np.asarray(D) != 0):
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        xy = cv2.undistortPoints(pix, K, np.asarray(D, float), criteria=criteria)[:, 0, :]
    else:
        xy = (pix[:, 0, :] - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return rays.reshape(height_px, width_px, 3).astype(np.float32)


def render_view(panorama_padded: np.ndarray, rays_c: np.ndarray, R_nc: np.ndarray) -> np.ndarray:
    """One pinhole view, (H, W) float32: bilinear samples of the padded panorama.

    Args:
        panorama_padded: panorama padded by ``_PAD_PX`` on every side (:func:`pad_panorama`).
        rays_c: pixel rays in c, (H, W, 3) float32 (:func:`pixel_rays_c`).
        R_nc: camera attitude, (3, 3).
    """
    height_px = panorama_padded.shape[0] - 2 * _PAD_PX
    width_px = panorama_padded.shape[1] - 2 * _PAD_PX
    # cv2.transform: single-pass SIMD d_n = R_nc ray_c (a BLAS matmul is erratic here).
    x_n, y_n, z_n = cv2.split(cv2.transform(rays_c, np.asarray(R_nc, dtype=np.float64)))
    u, v = direction_to_pixel(x_n, y_n, z_n, width_px, height_px)
    u += _PAD_PX
    v += _PAD_PX
    return cv2.remap(panorama_padded, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def pad_panorama(panorama: np.ndarray) -> np.ndarray:
    """Grey float32 panorama padded by ``_PAD_PX``: columns wrap around, rows replicate."""
    pano = np.asarray(panorama)
    if pano.ndim == 3:
        pano = cv2.cvtColor(pano.astype(np.uint8), cv2.COLOR_BGR2GRAY)
    if pano.ndim != 2 or min(pano.shape) < 8:
        raise ValueError(f"panorama: expected a grey or BGR image, got shape {pano.shape}")
    pano = pano.astype(np.float32)
    pano = np.concatenate([pano[:, -_PAD_PX:], pano, pano[:, :_PAD_PX]], axis=1)
    return np.concatenate([pano[:1].repeat(_PAD_PX, 0), pano, pano[-1:].repeat(_PAD_PX, 0)])


def render_camera(
    t_frames_s: np.ndarray,
    attitude_at: Callable[[np.ndarray], np.ndarray],
    sensors: SensorSpec,
    focal_error: float,
    effects: Sequence[CameraEffect],
    seed: int,
    panorama: np.ndarray | None = None,
    *,
    distortion: np.ndarray | None = None,
    exposure_s: float = DEFAULT_EXPOSURE_S,
    image_noise_dn: float = DEFAULT_IMAGE_NOISE_DN,
    jpeg_quality: int = DEFAULT_JPEG_QUALITY,
    jobs: int | None = None,
    lazy: bool = False,
) -> CameraFrames:
    """Render and JPEG-encode the camera frames of a log.

    Args:
        t_frames_s: mid-exposure frame times, s, (M,); the same clock as the effects.
        attitude_at: truth attitude ``R_nb`` at any times, ``(N,) -> (N, 3, 3)``.
        sensors: ``R_bc`` and the camera data sheet (size, nominal focal).
        focal_error: ``f_e`` as a fraction; the renderer uses ``f_true = f_nom / (1 + f_e)``.
        effects: degradations over time segments (``kind`` of
            :data:`~diacube.sim.camera_effects.EFFECT_KINDS`).
        seed: sensor-noise and effect seed (the default panorama has its own seed 0).
        panorama: grey or BGR equirectangular image in n (see :mod:`diacube.sim.panorama`);
            default the procedural texture.
        distortion: plumb_bob ``(k1, k2, p1, p2, k3)`` of the lens; default none. It is
            written to CameraInfo ``D``.
        exposure_s: exposure time of normal frames, s.
        image_noise_dn: sensor-noise 1-sigma, grey levels.
        jpeg_quality: JPEG quality.
        jobs: render processes; default ``min(MAX_RENDER_JOBS, cpu count)``; the frames are
            the same with any number (the random draws are made in frame order first).
            From :data:`PARALLEL_MIN_FRAMES` frames on, the workers are spawned: a script
            calling this needs the ``if __name__ == "__main__":`` guard.
        lazy: return the frames as a :class:`RenderedFrames` that renders them as they are
            iterated (memory: a few batches, whatever the log's length) instead of a tuple.

    Returns:
        Frames with CameraInfo carrying the NOMINAL K and the distortion.
    """
    t_frames_s = np.asarray(t_frames_s, dtype=float)
    cam = sensors.camera
    D = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=float)
    K_nom = camera_matrix(cam.focal_nominal_px, cam.width_px, cam.height_px)
    f_true = cam.focal_nominal_px / (1.0 + focal_error)
    rays_c = pixel_rays_c(
        camera_matrix(f_true, cam.width_px, cam.height_px), D, cam.width_px, cam.height_px
    )
    pano = pad_panorama(procedural_panorama(0) if panorama is None else panorama)
    effects = tuple(effects)
    frames = RenderedFrames(
        t_s=t_frames_s,
        frame_index=np.arange(len(t_frames_s)),
        draws=_frame_draws(t_frames_s, effects, seed, image_noise_dn),
        effects=effects,
        attitude_at=attitude_at,
        exposure_s=exposure_s,
        focal_px=f_true,
        shared=(pano, rays_c, np.asarray(sensors.R_bc), image_noise_dn, jpeg_quality),
        jobs=min(MAX_RENDER_JOBS, os.cpu_count() or 1) if jobs is None else jobs,
    )
    info = CameraInfo(width_px=cam.width_px, height_px=cam.height_px, K=K_nom, D=D)
    data = frames if lazy else tuple(frames)
    return CameraFrames(t_s=t_frames_s, data=data, format=("jpeg",) * len(data), info=info)


@dataclass(frozen=True, eq=False)
class _FrameDraws:
    """The random draws of every frame, made in frame order by the parent process.

    Attributes:
        active: (M, E) bool, effect ``j`` is active at frame ``k``.
        blur_angle_rad: (M, E) direction of an active 'motion_blur' effect, else 0.
        noise_seed: (M,) OpenCV RNG seed of the frame's sensor noise (-1: no noise).
    """

    active: np.ndarray
    blur_angle_rad: np.ndarray
    noise_seed: np.ndarray


def _frame_draws(t_frames_s, effects, seed, image_noise_dn) -> _FrameDraws:
    """Per frame, the random draws in the order of the one-process renderer (so the frames
    do not depend on how many processes render them, nor on the batches)."""
    rng = np.random.default_rng(seed)
    n, m = len(t_frames_s), len(effects)
    active = np.zeros((n, m), bool)
    angle = np.zeros((n, m))
    noise_seed = np.full(n, -1, np.int64)
    for k, t in enumerate(t_frames_s):
        for j, e in enumerate(effects):
            if e.active(float(t)):
                active[k, j] = True
                if e.kind == "motion_blur":
                    angle[k, j] = rng.uniform(0.0, np.pi)
        # Independent noise per frame (a shifted copy of one noise pattern would be
        # texture that moves, and pull the tracked motion). OpenCV's generator is
        # 3x faster than numpy's; it is seeded per frame from ``rng``, so reproducible.
        if image_noise_dn > 0:
            noise_seed[k] = rng.integers(2**31)
    return _FrameDraws(active, angle, noise_seed)


@dataclass(frozen=True, eq=False)
class _FramePlan:
    """What one frame's render needs (sent to a render worker).

    Attributes:
        t_s: mid-exposure time.
        R_nb: (n_sub, 3, 3) truth attitudes of the sub-exposures.
        effects: the active effects, each with its blur angle (motion_blur) or 0.
        noise_seed: OpenCV RNG seed of the frame's sensor noise (-1: no noise).
    """

    t_s: float
    R_nb: np.ndarray
    effects: tuple[tuple[CameraEffect, float], ...]
    noise_seed: int


_IN_FLIGHT_PER_JOB = 2
"""Render batches queued per worker process while the frames stream out."""


@dataclass(frozen=True, eq=False)
class RenderedFrames(Sequence[bytes]):
    """JPEG frames rendered when they are asked for, not held (``CameraFrames.data``).

    Iterating renders the frames in time order, :data:`RENDER_BATCH` at a time, in
    ``jobs`` worker processes with at most ``_IN_FLIGHT_PER_JOB`` batches per worker
    queued, so memory holds a few batches whatever the log's length; the bytes are the
    same as :func:`render_camera`'s tuple (the random draws are made up front, in frame
    order). An item or a slice renders only what it covers. Built by
    :func:`render_camera` with ``lazy=True``; it holds the truth interpolator, so it is
    written to a log and read back (not pickled) before worker processes see the frames.
    """

    t_s: np.ndarray
    frame_index: np.ndarray
    draws: _FrameDraws
    effects: tuple[CameraEffect, ...]
    attitude_at: Callable[[np.ndarray], np.ndarray]
    exposure_s: float
    focal_px: float
    shared: tuple
    jobs: int

    def __len__(self) -> int:
        return len(self.frame_index)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return dataclasses.replace(self, frame_index=self.frame_index[index])
        k = self.frame_index[range(len(self))[index]]
        return _render_batch(self.shared, [self._plan(int(k))])[0]

    def _plan(self, k: int) -> _FramePlan:
        t = float(self.t_s[k])
        effects = tuple(
            (e, float(self.draws.blur_angle_rad[k, j]))
            for j, e in enumerate(self.effects)
            if self.draws.active[k, j]
        )
        R_nb = _exposure_attitudes(self.attitude_at, t, self.exposure_s, self.focal_px)
        return _FramePlan(t, R_nb, effects, int(self.draws.noise_seed[k]))

    def _batches(self) -> Iterator[list[_FramePlan]]:
        for lo in range(0, len(self), RENDER_BATCH):
            yield [self._plan(int(k)) for k in self.frame_index[lo : lo + RENDER_BATCH]]

    def __iter__(self) -> Iterator[bytes]:
        total = -(-len(self) // RENDER_BATCH)
        if self.jobs <= 1 or len(self) < PARALLEL_MIN_FRAMES:
            for batch in track(self._batches(), "rendering camera frames", total=total):
                yield from _render_batch(self.shared, batch)
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(
            max_workers=self.jobs,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_render_worker,
            initargs=(self.shared,),
        ) as pool:
            pending: deque = deque()
            batches = self._batches()
            for batch in itertools.islice(batches, _IN_FLIGHT_PER_JOB * self.jobs):
                pending.append(pool.submit(_render_in_worker, batch))
            for _ in track(range(total), "rendering camera frames", total=total):
                encoded = pending.popleft().result()
                for batch in itertools.islice(batches, 1):
                    pending.append(pool.submit(_render_in_worker, batch))
                yield from encoded


def _render_batch(shared, plans: list[_FramePlan]) -> list[bytes]:
    """JPEG bytes of each planned frame."""
    pano, rays_c, R_bc, image_noise_dn, jpeg_quality = shared
    noise = np.empty(rays_c.shape[:2], np.float32)
    out = []
    for plan in plans:
        img = _expose_views(pano, rays_c, plan.R_nb, R_bc)
        for effect, angle in plan.effects:
            img = _apply_effect(img, effect, plan.t_s, angle, pano)
        if plan.noise_seed >= 0:
            cv2.setRNGSeed(plan.noise_seed)
            cv2.randn(noise, 0.0, float(image_noise_dn))
            img += noise
        img8 = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise RuntimeError("cv2.imencode failed on a rendered frame")
        out.append(buf.tobytes())
    return out


_worker_shared: tuple | None = None


def _init_render_worker(shared: tuple) -> None:
    global _worker_shared
    cv2.setNumThreads(1)  # one worker per core
    _worker_shared = shared


def _render_in_worker(plans: list[_FramePlan]) -> list[bytes]:
    return _render_batch(_worker_shared, plans)


def _exposure_attitudes(
    attitude_at: Callable[[np.ndarray], np.ndarray], t_s: float, exposure_s: float, focal_px: float
) -> np.ndarray:
    """Attitudes ``R_nb`` (n, 3, 3) of the views averaged over the exposure
    ``[t - T/2, t + T/2]``, spaced <= 0.5 px apart.

    The image motion over the exposure is bounded by ``f |Log(R_nc(t0)^T R_nc(t1))| (1 + r^2)``
    with ``r`` the corner's normalised radius (about 1.6 at 640x480, f = 500).
    """
    ends = np.asarray(attitude_at(np.array([t_s - exposure_s / 2, t_s + exposure_s / 2])))
    cos_angle = np.clip((np.trace(ends[0].T @ ends[1]) - 1.0) / 2.0, -1.0, 1.0)
    motion_px = focal_px * np.arccos(cos_angle) * 1.7
    n_sub = int(np.clip(np.ceil(motion_px / _BLUR_STEP_PX), 1, _MAX_SUB_EXPOSURES))
    if n_sub == 1:
        return np.asarray(attitude_at(np.array([t_s])))
    offsets = (np.arange(n_sub) + 0.5) / n_sub - 0.5
    return np.asarray(attitude_at(t_s + exposure_s * offsets))


def _expose_views(
    pano: np.ndarray, rays_c: np.ndarray, R_nb: np.ndarray, R_bc: np.ndarray
) -> np.ndarray:
    """Average of the views at the attitudes ``R_nb`` (:func:`_exposure_attitudes`)."""
    img = render_view(pano, rays_c, R_nb[0] @ R_bc)
    for R in R_nb[1:]:
        img += render_view(pano, rays_c, R @ R_bc)
    if len(R_nb) > 1:
        img *= np.float32(1.0 / len(R_nb))
    return img


def _apply_effect(
    img: np.ndarray, effect: CameraEffect, t_s: float, blur_angle_rad: float, pano: np.ndarray
) -> np.ndarray:
    """Apply one degradation to a noise-free float32 image (see :class:`CameraEffect`);
    ``blur_angle_rad`` is the direction of a 'motion_blur' effect."""
    s = float(np.clip(effect.strength, 0.0, 1.0))
    if effect.kind == "fog":
        return (1.0 - s) * img + s * np.float32(_FOG_LEVEL_DN)
    if effect.kind == "low_texture":
        shading = cv2.GaussianBlur(img, (0, 0), _LOW_TEXTURE_SIGMA_PX)
        return shading + (1.0 - s) * (img - shading)
    if effect.kind == "lens_cap":
        return (1.0 - s) * img + s * np.float32(_LENS_CAP_LEVEL_DN)
    if effect.kind == "exposure":
        phase = 2.0 * np.pi * (t_s - effect.t_start_s) / _EXPOSURE_PERIOD_S
        return img * np.float32(np.exp(s * _EXPOSURE_MAX_LOG_GAIN * np.sin(phase)))
    if effect.kind == "motion_blur":
        return _directional_blur(img, s * _BLUR_KERNEL_MAX_PX, blur_angle_rad)
    if effect.kind == "occluder":
        return _occlude(img, s, t_s - effect.t_start_s, pano)
    raise ValueError(f"unknown camera effect {effect.kind!r}")


def _directional_blur(img: np.ndarray, length_px: float, angle_rad: float) -> np.ndarray:
    """Blur along a line of ``length_px`` at ``angle_rad``, point-symmetric about the kernel
    centre (the image is smeared, not shifted)."""
    if length_px < 1.0:
        return img
    size = int(np.ceil(length_px)) | 1
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    half = length_px / 2.0
    dx, dy = half * np.cos(angle_rad), half * np.sin(angle_rad)
    cv2.line(
        kernel,
        (round(c - dx), round(c - dy)),
        (round(c + dx), round(c + dy)),
        1.0,
        1,
    )
    # Point-symmetric about the centre, so the blurred image is not shifted (a rasterised
    # line can be off-centre by half a pixel, which would bias the frame's rotation).
    kernel += kernel[::-1, ::-1]
    kernel /= kernel.sum()
    return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)


def _occlude(img: np.ndarray, fraction: float, age_s: float, pano: np.ndarray) -> np.ndarray:
    """Cover ``fraction`` of the image with a textured vertical band moving right.

    The band's texture moves with the band (a foreground object), so its tracked points
    move coherently and disagree with the camera rotation.
    """
    height_px, width_px = img.shape
    band_px = round(fraction * width_px)
    if band_px == 0:
        return img
    x0 = int(age_s * _OCCLUDER_SPEED_PXPS)
    cols = (x0 + np.arange(band_px)) % width_px
    patch = pano[_PAD_PX : _PAD_PX + height_px, _PAD_PX : _PAD_PX + band_px] * 0.6 + 40.0
    out = img.copy()
    out[:, cols] = patch
    return out


def render_plane_view(
    texture: np.ndarray,
    K: np.ndarray,
    width_px: int,
    height_px: int,
    R_wc: np.ndarray,
    c_w_m: np.ndarray,
    plane_depth_m: float,
    texel_m: float,
) -> np.ndarray:
    """Pinhole view of a textured plane ``z_w = plane_depth_m`` (a scene NOT at infinity).

    The camera at ``c_w_m`` with attitude ``R_wc`` sees along the ray ``d_w = R_wc K^-1 p``
    the plane point ``X = c + lambda d_w``, ``lambda = (depth - c_z) / d_wz``, whose
    texture pixel is ``(X_x, X_y) / texel_m`` from the texture centre. Translating the
    camera gives parallax; used to test the frontend's model selection.

    Returns:
        (H, W) float32 grey image; rays missing the plane are 0.
    """
    tex = np.asarray(texture, np.float32)
    u, v = np.meshgrid(np.arange(width_px, dtype=np.float64), np.arange(height_px))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T @ np.asarray(R_wc).T
    c = np.asarray(c_w_m, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (plane_depth_m - c[2]) / rays[..., 2]
    X = c[:2] + lam[..., None] * rays[..., :2]
    map_x = (X[..., 0] / texel_m + (tex.shape[1] - 1) / 2).astype(np.float32)
    map_y = (X[..., 1] / texel_m + (tex.shape[0] - 1) / 2).astype(np.float32)
    map_x[~(lam > 0)] = -1.0
    return cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
