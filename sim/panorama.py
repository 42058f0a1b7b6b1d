"""Equirectangular panoramas of a scene at infinity, in the navigation frame n (NED).

A panorama is a ``(H, W)`` float32 grey image, ``W = 2 H``. Column ``u`` and row ``v``
(pixel centres at integer coordinates) map to the unit direction

``lon = (u + 0.5) / W * 2 pi - pi``, ``lat = pi / 2 - (v + 0.5) / H * pi``,
``d_n = [cos(lat) cos(lon), cos(lat) sin(lon), -sin(lat)]`` (north, east, down),

so ``lat`` is the elevation above the horizon and ``lon`` the azimuth from north towards
east. :func:`direction_to_pixel` is the inverse used by the renderer.

The default scene (:func:`procedural_panorama`) is a seeded multi-scale texture: octaves of
periodic band-limited noise, each sharpened by a ``tanh`` into edges and corners (what a
corner tracker needs). An equirectangular texture is stretched by
``1 / cos(lat)`` near the poles, so the texture is blended with a copy whose poles lie on the
horizon (north and south), weighted by ``sin^2(lat)``: the sky and the ground stay as
textured and as isotropic as the horizon.
"""

from functools import lru_cache

import cv2
import numpy as np
import scipy.fft

DEFAULT_PANORAMA_HEIGHT_PX = 2048
"""Default panorama height: 0.088 deg per pixel, finer than a 500 px focal (0.115 deg)."""

_FINEST_PERIOD_PX = 6.0
"""Shortest spatial period of the procedural texture, panorama pixels."""
_N_OCTAVES = 7
"""Octaves of the texture: periods 4 to 512 panorama pixels (0.35 to 45 deg)."""
_OCTAVE_GAIN = 1.15
"""Amplitude ratio between consecutive (coarser) octaves."""
_EDGE_SHARPNESS = 2.0
"""tanh gain applied to each unit-variance octave: sharp edges and corners."""


def direction_to_pixel(
    x_n: np.ndarray, y_n: np.ndarray, z_n: np.ndarray, width_px: int, height_px: int
) -> tuple[np.ndarray, np.ndarray]:
    """Panorama pixel coordinates ``(u, v)`` (float32) of unit directions with NED
    components ``(x_n, y_n, z_n)``: the inverse of the module's parametrisation."""
    lon = np.arctan2(y_n, x_n)
    lat = np.arcsin(np.clip(-z_n, -1.0, 1.0))
    u = (lon + np.float32(np.pi)) * np.float32(width_px / (2.0 * np.pi)) - np.float32(0.5)
    v = (np.float32(np.pi / 2) - lat) * np.float32(height_px / np.pi) - np.float32(0.5)
    return u.astype(np.float32, copy=False), v.astype(np.float32, copy=False)


def pixel_directions(width_px: int, height_px: int) -> np.ndarray:
    """Unit direction in n of every panorama pixel centre, (H, W, 3) float32."""
    lon = (np.arange(width_px, dtype=np.float32) + 0.5) / width_px * 2.0 * np.pi - np.pi
    lat = np.pi / 2 - (np.arange(height_px, dtype=np.float32) + 0.5) / height_px * np.pi
    cl = np.cos(lat)[:, None]
    return np.stack(
        [
            cl * np.cos(lon)[None, :],
            cl * np.sin(lon)[None, :],
            np.broadcast_to(-np.sin(lat)[:, None], (height_px, width_px)),
        ],
        axis=-1,
    ).astype(np.float32)


def _band_noise(rng: np.random.Generator, height_px: int, width_px: int) -> np.ndarray:
    """Zero-mean unit-variance noise, periodic in both axes, with spatial periods in the
    octave ``[_FINEST_PERIOD_PX, 2 _FINEST_PERIOD_PX)``."""
    white = rng.standard_normal((height_px, width_px)).astype(np.float32)
    fy = np.fft.fftfreq(height_px).astype(np.float32)[:, None]
    fx = np.fft.rfftfreq(width_px).astype(np.float32)[None, :]
    f = np.sqrt(fx**2 + fy**2)
    gain = ((f > 0.5 / _FINEST_PERIOD_PX) & (f <= 1.0 / _FINEST_PERIOD_PX)).astype(np.float32)
    field = scipy.fft.irfft2(scipy.fft.rfft2(white) * gain, s=white.shape)
    return ((field - field.mean()) / field.std()).astype(np.float32)


def _texture(rng: np.random.Generator, height_px: int, width_px: int) -> np.ndarray:
    """Octaves of band noise, each sharpened by ``tanh`` into edges and corners.

    Octave ``o`` (periods ``2^o`` times the finest) is drawn on a grid ``2^o`` times coarser
    and upsampled, with amplitude ``_OCTAVE_GAIN^o``; the sum has unit variance.
    """
    tex = np.zeros((height_px, width_px), np.float32)
    for octave in range(_N_OCTAVES):
        h, w = height_px >> octave, width_px >> octave
        band = np.tanh(_EDGE_SHARPNESS * _band_noise(rng, h, w))
        if octave:
            band = cv2.resize(band, (width_px, height_px), interpolation=cv2.INTER_CUBIC)
        tex += _OCTAVE_GAIN**octave * band
    return (tex / tex.std()).astype(np.float32)


@lru_cache(maxsize=4)
def procedural_panorama(seed: int = 0, height_px: int = DEFAULT_PANORAMA_HEIGHT_PX) -> np.ndarray:
    """Seeded multi-scale texture panorama, (H, 2H) float32 grey levels in about [20, 235].

    Cached per ``(seed, height_px)`` within the process (about 2 s to build at the default
    size); treat the returned array as read-only.

    Args:
        seed: texture seed (independent of the sensor-noise seed).
        height_px: panorama height H.
    """
    rng = np.random.default_rng([seed, 0x9A90])
    width_px = 2 * height_px
    tex_a = _texture(rng, height_px, width_px)
    tex_b = _texture(rng, height_px, width_px)
    d_n = pixel_directions(width_px, height_px)
    # Same directions in a frame whose "down" axis is north: its poles lie on the horizon.
    u, v = direction_to_pixel(d_n[..., 2], d_n[..., 1], -d_n[..., 0], width_px, height_px)
    tex_b_at = cv2.remap(tex_b, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    w_b = d_n[..., 2] ** 2  # sin^2(lat)
    w_a = 1.0 - w_b
    tex = (w_a * tex_a + w_b * tex_b_at) / np.sqrt(w_a**2 + w_b**2)
    return np.clip(128.0 + 38.0 * tex, 20.0, 235.0).astype(np.float32)


def panorama_from_image(image: np.ndarray, tiles_x: int = 8, tiles_y: int = 4) -> np.ndarray:
    """A panorama tiled from a photograph (grey or BGR uint8/float), mirrored tile to tile.

    Mirroring makes the tiling seamless (also across the 360 deg wrap when ``tiles_x`` is
    even), so a small photograph can texture the whole sphere at camera resolution.

    Returns:
        (tiles_y h, tiles_x w) float32 panorama; resize it to a 2:1 aspect if needed.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise ValueError(f"panorama_from_image: expected a 2-D or 3-channel image, got {img.shape}")
    img = img.astype(np.float32)
    row = [img if i % 2 == 0 else img[:, ::-1] for i in range(tiles_x)]
    strip = np.hstack(row)
    return np.vstack([strip if j % 2 == 0 else strip[::-1] for j in range(tiles_y)])
