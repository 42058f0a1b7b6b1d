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
axis) with its window inside the image (:meth:`WindowMosaic.covers`); when a kept track
does not, the frame is tracked on the whole images instead. The positions agree with the
whole image's to KLT's convergence tolerance: a position in the mosaic is a smaller
number, so its float32 rounding differs, which can change the iteration at which KLT
stops (docs/frontend.md, "Tracked windows").
"""

import math

import numpy as np

MAX_SHIFT_PX = 5
"""Farthest a track may end from its start (px, per axis) and still be on its own tile."""


def _reflect101(i: np.ndarray, n: int) -> np.ndarray:
    """Indices ``i`` reflected into ``[0, n)`` without repeating the edge (OpenCV's
    ``BORDER_REFLECT_101``; ``|i| < n``)."""
    i = np.abs(i)
    return np.where(i > n - 1, 2 * (n - 1) - i, i)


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
        self._size = (width, height)
        self._margin_px = window_px // 2 + 1
        r = window_px // 2 + 2 + MAX_SHIFT_PX
        side = 2 * r + 1
        n = len(pts_ref_px)
        ncols = max(1, math.ceil(math.sqrt(n)))
        nrows = max(1, math.ceil(n / ncols))
        k = np.arange(n)
        slot = np.stack([(k % ncols) * side, (k // ncols) * side], axis=1)
        o_ref = np.floor(pts_ref_px).astype(int) - r
        o_reg = np.floor(start_px).astype(int) - r
        offsets = np.arange(side)
        ref_index = np.zeros((nrows * side, ncols * side), np.intp)
        reg_index = np.zeros_like(ref_index)
        for i in range(n):
            x0, y0 = slot[i]
            for o, index in ((o_ref[i], ref_index), (o_reg[i], reg_index)):
                rows = _reflect101(o[1] + offsets, height)
                cols = _reflect101(o[0] + offsets, width)
                index[y0 : y0 + side, x0 : x0 + side] = rows[:, None] * width + cols[None, :]
        self.ref_mosaic = np.take(ref_image, ref_index)
        self._reg_index = reg_index
        # Integer shifts of float32 positions (below 2^23 px) are exact.
        self.ref_pts_px = (pts_ref_px - (o_ref - slot)).astype(np.float32)
        self.start_px = (start_px - (o_reg - slot)).astype(np.float32)
        self._to_registered = (o_reg - slot).astype(np.float32)
        self._start_reg = np.asarray(start_px, np.float32)

    def gather(self, registered: np.ndarray) -> np.ndarray:
        """The mosaic of the registered test image (same size as the reference)."""
        return np.take(registered, self._reg_index)

    def to_registered(self, pts_mosaic_px: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Mosaic positions (M, 2) of the tracks of corners ``index`` to registered pixels."""
        return pts_mosaic_px + self._to_registered[index]

    def covers(self, pts_reg_px: np.ndarray, index: np.ndarray, kept: np.ndarray) -> bool:
        """Whether every kept track (mask ``kept``) of corners ``index``, ending at
        ``pts_reg_px`` (registered pixels), stayed on its tile with its window inside the
        image (module docstring)."""
        p = pts_reg_px[kept]
        shift = np.abs(p - self._start_reg[index][kept])
        width, height = self._size
        m = self._margin_px
        return bool(
            np.all(shift <= MAX_SHIFT_PX)
            and np.all(p >= m)
            and np.all(p[:, 0] <= width - 1 - m)
            and np.all(p[:, 1] <= height - 1 - m)
        )
