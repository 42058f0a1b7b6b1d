"""Reference images and the policy that replaces them (patent section C).

The patent measures between a "reference" image and the current "test" image; the
reference "changes only when necessary, and typically stays fixed during an observation
phase with small motions (below a quarter of the field of view)". Here the reference is
replaced by the current image when, after an ACCEPTED measurement, the rotation from the
reference exceeds ``max_rotation_fov_fraction`` of the horizontal field of view, fewer than
``min_tracked_fraction`` of its corners are still tracked, or it is older than
``max_reference_age_s`` (when > 0). After a REJECTED measurement it is replaced only if the
current image is itself usable (textured, enough corners): the failure then lies in the
relation to the reference (lost overlap, parallax), whereas after a lens cap or fog the old
reference is kept and measures across the outage. Measurements across a change chain in the
graph: each carries its own ``t_ref_s``, and the new reference is a test image measured
against the old one.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from diacube.frontend.bearings import CameraModel
from diacube.frontend.confidence import block_means, highpass
from diacube.frontend.config import FrontendConfig
from diacube.frontend.photometry import PhotometricGrid, normalize_image
from diacube.frontend.tracking import detect_corners, window_moments


@dataclass(frozen=True, eq=False)
class Reference:
    """A reference image with what the measurements against it need.

    Attributes:
        index: frame index in the log.
        t_s: its time, s.
        image: grey image normalised by its own moments (uint8).
        pts_px: corners (N, 2) float32.
        bearings: their unit bearings (N, 3).
        highpass_half: float32 high-pass of the half-resolution image (residual score).
        highpass_energy: its block means of squares (:func:`.confidence.block_means`).
        texture_fraction: its exploitable-pixel fraction.
        grid_values: grey levels of ``image`` on the photometric grid (:mod:`.photometry`).
        window_moments_px: the corners' KLT-window moments (N, 2) px
            (:func:`.tracking.window_moments`) when the registration grid is zoomed, else
            None.
    """

    index: int
    t_s: float
    image: np.ndarray
    pts_px: np.ndarray
    bearings: np.ndarray
    highpass_half: np.ndarray
    highpass_energy: np.ndarray
    texture_fraction: float
    grid_values: np.ndarray
    window_moments_px: np.ndarray | None


def make_reference(
    index: int,
    t_s: float,
    image: np.ndarray,
    image_half: np.ndarray,
    texture_fraction: float,
    camera: CameraModel,
    config: FrontendConfig,
    grid: PhotometricGrid,
) -> Reference | None:
    """The image (raw, and at half resolution) as a reference, or None when it has too few
    corners or too little texture."""
    if texture_fraction < 0.5 * config.texture_full_fraction:
        return None
    pts = detect_corners(image_half, config)
    if len(pts) < config.min_reference_corners:
        return None
    norm = normalize_image(image)
    hp = highpass(image_half)
    return Reference(
        index=index,
        t_s=t_s,
        image=norm,
        pts_px=pts,
        bearings=camera.bearings(pts),
        highpass_half=hp,
        highpass_energy=block_means(cv2.multiply(hp, hp)),
        texture_fraction=texture_fraction,
        grid_values=grid.reference_values(norm),
        window_moments_px=(
            window_moments(norm, pts, config.klt_window_px) if config.register_zoom > 0 else None
        ),
    )


def keep_after_accepted(
    angle_rad: float,
    n_tracked: int,
    reference: Reference,
    t_s: float,
    camera: CameraModel,
    config: FrontendConfig,
) -> bool:
    """Whether the reference stays after an accepted measurement (module docstring)."""
    if angle_rad > config.max_rotation_fov_fraction * camera.hfov_rad:
        return False
    if n_tracked < config.min_tracked_fraction * len(reference.pts_px):
        return False
    age = t_s - reference.t_s
    return not (config.max_reference_age_s > 0 and age >= config.max_reference_age_s)
