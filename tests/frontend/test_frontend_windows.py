"""KLT on the tracked windows' mosaics (frontend/windows.py) against KLT on the whole images.

Real rendered frames (the 12 s textured sequence, JPEG, sensor noise), real OpenCV: the
frontend with the mosaics and without them, frame by frame on the same frames. The mosaics
hold the same grey levels as the whole images; a track's position differs only through its
float32 rounding (a smaller number in the mosaic), within KLT's convergence tolerance.
"""

import cv2
import numpy as np
import pytest

from diacube import so3
from diacube.frontend import windows
from diacube.frontend.bearings import CameraModel
from diacube.frontend.config import FrontendConfig
from diacube.frontend.pipeline import Frontend, decode
from diacube.frontend.windows import WindowMosaic, _reflect101

ROTATION_TOL_ARCSEC = 1.5
"""Largest difference of a measured rotation between the two paths, arcsec (measured 0.62
over 1,500 frames of the 10-minute survey log, median 0.06)."""
SIGMA_TOL = 0.4
"""Largest difference of a measured rotation between the two paths in its own 1-sigma
(Mahalanobis distance with the row's covariance; measured 0.21, median 0.02)."""

MAX_FALLBACK_FRACTION = 0.05
"""Frames of the 12 s sequence (5-8 deg/s, 10 Hz) tracked on the whole images because a
track left its tile (1 of 120 measured; none in 1,500 frames of the survey)."""


def _rows(camera, windows_on: bool):
    fe = Frontend(CameraModel.from_info(camera.info), FrontendConfig(), windows=windows_on)
    rows = [
        fe.process(k, float(t), decode(b))
        for k, (t, b) in enumerate(zip(camera.t_s, camera.data, strict=True))
    ]
    return rows, fe.window_fallbacks


@pytest.fixture(scope="module")
def both_paths(textured_sequence):
    camera = textured_sequence.camera
    return _rows(camera, False), _rows(camera, True), len(camera.t_s)


def test_the_windows_give_the_whole_images_rows_within_klt_tolerance(both_paths):
    (whole, _), (mosaic, fallbacks), n = both_paths
    assert fallbacks <= MAX_FALLBACK_FRACTION * n  # nearly every frame on the mosaics
    d_arcsec, d_sigma = [], []
    for a, b in zip(whole, mosaic, strict=True):
        if a is None:
            assert b is None
            continue
        assert (a.accepted, a.reason) == (b.accepted, b.reason)
        assert a.comp["n_tracked"] == b.comp["n_tracked"]
        assert a.comp["n_inliers"] == b.comp["n_inliers"]
        if not a.accepted:
            continue
        d = so3.log_one(so3.exp_one(a.theta).T @ so3.exp_one(b.theta))
        d_arcsec.append(np.degrees(np.linalg.norm(d)) * 3600.0)
        L = np.linalg.cholesky(np.linalg.inv(a.cov))
        d_sigma.append(np.linalg.norm(L.T @ (b.theta - a.theta)))
    assert len(d_arcsec) > 0.9 * n
    assert max(d_arcsec) < ROTATION_TOL_ARCSEC
    assert max(d_sigma) < SIGMA_TOL


def test_tracks_that_leave_their_tiles_are_tracked_on_the_whole_images(
    textured_sequence, monkeypatch
):
    """No shift allowed: every frame falls back, and the rows are the whole images', bit
    for bit."""
    monkeypatch.setattr(windows, "MAX_SHIFT_PX", 0)
    camera = textured_sequence.camera
    n = 30
    head = type(camera)(
        t_s=camera.t_s[:n], data=camera.data[:n], format=camera.format[:n], info=camera.info
    )
    (whole, _), (mosaic, fallbacks) = _rows(head, False), _rows(head, True)
    assert fallbacks > 0
    for a, b in zip(whole, mosaic, strict=True):
        if a is None:
            continue
        assert np.array_equal(a.theta, b.theta) and np.array_equal(a.cov, b.cov)
        assert a.comp == b.comp


def test_the_tiles_hold_the_images_with_klt_border_and_shift_positions_exactly(
    textured_sequence,
):
    """Corners near the image's edges: a tile beyond the edge holds what KLT's reflect-101
    border puts there; a position moves to the mosaic by whole pixels (its fraction kept)
    and back exactly."""
    img = decode(textured_sequence.camera.data[0])
    h, w = img.shape
    window = 11
    pts = np.array([[3.5, 4.5], [w - 2.5, h - 3.5], [200.25, 100.75]], np.float32)
    start = pts + np.float32(0.625)
    mosaic = WindowMosaic(img, pts, start, window)
    r = window // 2 + 2 + windows.MAX_SHIFT_PX
    side = 2 * r + 1
    pad = cv2.copyMakeBorder(img, r, r, r, r, cv2.BORDER_REFLECT_101)
    registered = mosaic.gather(img)
    for i in range(len(pts)):
        for p, q, tiles in (
            (pts[i], mosaic._ref_px[i], mosaic.ref_mosaic),
            (start[i], mosaic._start_px[i], registered),
        ):
            x0, y0 = (int(np.floor(c)) - r for c in q)  # the tile's corner in the mosaic
            x, y = (int(np.floor(c)) for c in p)  # the image pixel of its centre
            tile = tiles[y0 : y0 + side, x0 : x0 + side]
            assert np.array_equal(tile, pad[y : y + side, x : x + side])
            assert np.array_equal(q - np.floor(q), p - np.floor(p))
        assert np.array_equal(mosaic._start_px[i] + mosaic._to_registered[i], start[i])
    edge = np.array([-2, -1, 0, w - 1, w, w + 1])
    assert np.array_equal(_reflect101(edge, w), [2, 1, 0, w - 1, w - 2, w - 3])
    small = np.arange(-12, 13)  # reflected more than once in a 5-px image
    assert np.array_equal(
        _reflect101(small, 5),
        [cv2.borderInterpolate(int(i), 5, cv2.BORDER_REFLECT_101) for i in small],
    )
