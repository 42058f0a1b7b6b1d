"""KLT on the tracked windows only: the two images' tiles around the tracks, as mosaics.

With no pyramid level above the base image (``FrontendConfig.klt_levels = 0``) KLT
(:mod:`.tracking`) reads the images only near each track: the window (``klt_window_px``,
half-width ``h``) around the positions it visits, one pixel more for the bilinear
interpolation and one for the Scharr derivative of each track's first image. Yet
``cv2.calcOpticalFlowPyrLK`` pads and differentiates its whole first image on every call
(the reference on the forward track, the registered test image on the backward one):
three quarters of its cost at 100 corners on a 640x480 frame.

Every track starts at ``z^-1(p_ref)`` in the registered image (:mod:`.warp`), fixed per
reference, so the tiles of side ``2 r + 1``, ``r = h + 2 + MAX_SHIFT_PX``, centred on the
corners in the reference and on the starts in the registered image are fixed per reference.
Laid side by side they make two mosaic images: the reference's once per reference, the
registered image's per frame by gathering its pixels (:meth:`WindowMosaic.gather`, the
same grey levels). KLT runs on the two mosaics, whose pixels are a quarter of the frame's.
A tile's pixels outside the image are those KLT's own border (reflect-101) takes there.

A track is the whole image's when it ends within ``MAX_SHIFT_PX`` of its start (per
axis) with its window inside the image (:meth:`WindowMosaic.track`); when a kept track
does not, the frame is tracked on the whole images instead. The positions agree with the
whole image's to KLT's convergence tolerance: a position in the mosaic is a smaller
number, so its float32 rounding differs, which can change the iteration at which KLT
stops (docs/frontend.md, "Tracked windows").
"""

import math

import numpy as np

from diacube.frontend.config import FrontendConfig
from diacube.frontend.tracking import track

MAX_SHIFT_PX = 5
"""Farthest a track may end from its start (px, per axis) and still be on its own tile."""


def _reflect101(i: np.ndarray, n: int) -> np.ndarray:
    """Indices ``i`` reflected into ``[0, n)`` without repeating the edge (OpenCV's
    ``BORDER_REFLECT_101``, as often as needed; ``n >= 2``)."""
    i = np.abs(i) % (2 * (n - 1))
    return np.where(i > n - 1, 2 * (n - 1) - i, i)


def _mosaic_index(
    origins: np.ndarray, side: int, layout: tuple[int, int], width: int, height: int
) -> np.ndarray:
    """Flat image index of every mosaic pixel: tile ``i`` (image pixels from
    ``origins[i]``, x y, reflected at the edges) at slot ``i`` of the ``layout`` (rows,
    columns) of ``side`` px tiles; empty slots index pixel 0."""
    nrows, ncols = layout
    offsets = np.arange(side)
    rows = _reflect101(origins[:, 1, None] + offsets, height)  # (N, side)
    cols = _reflect101(origins[:, 0, None] + offsets, width)
    tiles = np.zeros((nrows * ncols, side, side), np.intp)
    tiles[: len(origins)] = rows[:, :, None] * width + cols[:, None, :]
    return tiles.reshape(nrows, ncols, side, side).swapaxes(1, 2).reshape(nrows * side, -1)


class WindowMosaic:
    """The tiles of one reference (module docstring).

    Args:
        ref_image: the reference image KLT tracks from (uint8, H x W).
        pts_ref_px: its corners (N, 2) float32, reference pixels.
        start_px: where their tracks start in the registered image (N, 2) float32.
        window_px: KLT window side.
    """

    def __init__(
        self,
        ref_image: np.ndarray,
        pts_ref_px: np.ndarray,
        start_px: np.ndarray,
        window_px: int,
    ):
        height, width = ref_image.shape
        margin = window_px // 2 + 1
        r = window_px // 2 + 2 + MAX_SHIFT_PX
        side = 2 * r + 1
        n = len(pts_ref_px)
        ncols = max(1, math.ceil(math.sqrt(n)))
        nrows = max(1, math.ceil(n / ncols))
        k = np.arange(n)
        slot = np.stack([(k % ncols) * side, (k // ncols) * side], axis=1)
        o_ref = np.floor(pts_ref_px).astype(int) - r
        o_reg = np.floor(start_px).astype(int) - r
        self.ref_mosaic = np.take(
            ref_image, _mosaic_index(o_ref, side, (nrows, ncols), width, height)
        )
        self._reg_index = _mosaic_index(o_reg, side, (nrows, ncols), width, height)
        # Integer shifts of float32 positions (below 2^23 px) are exact.
        self._ref_px = (pts_ref_px - (o_ref - slot)).astype(np.float32)
        start = np.asarray(start_px, np.float64) - (o_reg - slot)
        self._start_px = start.astype(np.float32)
        self._to_registered = (o_reg - slot).astype(np.float32)
        # Where a track may end on the mosaic: within MAX_SHIFT_PX of its start, its window
        # inside the image (lower x, y, upper x, y).
        image_lo = margin - (o_reg - slot)
        image_hi = np.array([width - 1 - margin, height - 1 - margin]) - (o_reg - slot)
        self._bounds_px = np.concatenate(
            [
                np.maximum(start - MAX_SHIFT_PX, image_lo),
                np.minimum(start + MAX_SHIFT_PX, image_hi),
            ],
            axis=1,
        ).astype(np.float32)

    def gather(self, registered: np.ndarray) -> np.ndarray:
        """The mosaic of the registered test image (the reference's size)."""
        return np.take(registered, self._reg_index)

    def track(
        self, registered: np.ndarray, inside: np.ndarray, config: FrontendConfig
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """:func:`.tracking.track` of the corners ``inside`` (mask) from the reference into
        the ``registered`` test image, on the mosaics: positions (registered pixels) and the
        kept mask, or None when a kept track left its tile or its window the image (the
        frame is then tracked on the whole images; module docstring)."""
        pts, ok = track(
            self.ref_mosaic,
            self.gather(registered),
            self._ref_px[inside],
            config,
            pts_init=self._start_px[inside],
        )
        bounds = self._bounds_px[inside]
        on_tile = (pts >= bounds[:, :2]) & (pts <= bounds[:, 2:])
        if not on_tile[ok].all():
            return None
        return pts + self._to_registered[inside], ok
