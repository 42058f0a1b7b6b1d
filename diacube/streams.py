"""Typed in-memory streams of one log: what the reader returns and the estimators consume.

Times are float64 seconds (converted from integer nanoseconds at the MCAP edge), values SI.
A sensor absent from the log is ``None`` in :class:`Log`.

Sample-time convention for rates: ``omega[k]`` stamped ``t_s[k]`` is the (constant) rate over
``[t_s[k], t_s[k+1])``, so attitude integrates as
``R_nb(t[k+1]) = Exp(-omega_ie_n dt) R_nb(t[k]) Exp(omega_b[k] dt)``, ``dt = t[k+1] - t[k]``.
Simulated gyros output exactly that equivalent rate (the delta angle over the interval
divided by dt), so integrating noise-free rates reproduces the truth attitude.

Other writers stamp rates differently (``GyroSpec.sample_convention``, docs/design.md §6);
:func:`to_hold_convention` converts a log's gyro streams to the convention above, and every
estimator calls it first:

- ``instant`` (rate at ``t[k]``): ``omega_hold[k] = (omega[k] + omega[k+1]) / 2``, the
  trapezoid mean over the interval (second order in dt); the last sample is kept as is;
- ``previous`` (mean over ``(t[k-1], t[k]]``): the same values restamped one sample
  earlier, ``t_hold[k] = t[k-1]`` (``t_hold[0] = t[0] - (t[1] - t[0])``): exact.

Gaps: a sample interval longer than :data:`GAP_FACTOR` times the stream's median interval
(:func:`gap_mask`). The reader reports them, and the EKF and the smoothers apply no delta
over a secondary gap: all three use this one rule, so they see the same inputs.
"""

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from diacube.sensors import SensorErrors, SensorSpec

GAP_FACTOR = 3.0
"""A sample interval longer than this many times the median interval is a gap."""


def gap_mask(t: np.ndarray) -> np.ndarray:
    """Per sample interval ``[t[k], t[k+1])``: ``dt_k > GAP_FACTOR median(dt)``, (N-1,) bool.

    ``t`` sorted, in any unit (float seconds or integer ns); no gaps when the median is 0.
    """
    dt = np.diff(np.asarray(t))
    med = float(np.median(dt)) if len(dt) else 0.0
    if not med > 0.0:
        return np.zeros(len(dt), dtype=bool)
    return dt > GAP_FACTOR * med


STEP_BLOCK = 65536
"""Stamps per block of :func:`median_step` and :func:`gap_starts`."""

STEP_BINS = 1024
"""Bins per narrowing pass of :func:`median_step`."""


DropPages = Callable[..., None]
"""``drop_pages(array, start=0, stop=None)``: drop the resident pages of rows
``start:stop`` of a file-backed array once read (:func:`diacube.logs.spill.evict`); the
callers pass it where a long log keeps its full-rate arrays in files (docs/design.md §9)."""


def keep_pages(array: np.ndarray, start: int = 0, stop: int | None = None) -> None:
    """The default :data:`DropPages` of the block-wise passes: arrays in memory keep their
    pages (a file-backed one's are dropped with :func:`diacube.logs.spill.evict`)."""


def interp_bracketed(
    t_query_s: np.ndarray,
    t_s: np.ndarray,
    values: np.ndarray,
    drop_pages: DropPages = keep_pages,
) -> np.ndarray:
    """``np.interp(t_query_s, t_s, values)`` from the rows of ``t_s`` and ``values`` around
    the queries only: from the last stamp at or before the earliest query to the first one
    after the latest (``t_s`` increasing; the same interval and the same two values for every
    query, so the same numbers), the pages of a file-backed ``values`` dropped once read.
    ``np.interp`` copies a read-only (file-mapped) or strided ``t_s`` or ``values`` whole at
    every call: 46 MB per call at 4 hours of 200 Hz stamps (docs/design.md §9)."""
    if not len(t_query_s):
        return np.empty(0)
    lo = max(int(np.searchsorted(t_s, np.min(t_query_s), side="right")) - 1, 0)
    hi = int(np.searchsorted(t_s, np.max(t_query_s), side="right")) + 1
    out = np.interp(t_query_s, t_s[lo:hi], values[lo:hi])
    drop_pages(values, lo, hi)
    return out


def _step_blocks(t: np.ndarray, drop_pages: DropPages):
    """``np.diff(t)`` in blocks of :data:`STEP_BLOCK` steps, each block's pages dropped."""
    for a in range(0, len(t) - 1, STEP_BLOCK):
        b = min(a + STEP_BLOCK, len(t) - 1)
        yield a, np.diff(t[a : b + 1])
        drop_pages(t, a, b + 1)
    drop_pages(t)  # and the pages the kernel mapped around each block's reads


def median_step(t: np.ndarray, drop_pages: DropPages = keep_pages) -> float:
    """``np.median(np.diff(t))``, to the bit, without whole-stream temporaries
    (docs/design.md §9). The steps are read :data:`STEP_BLOCK` at a time. Each pass over
    them counts the steps below a range known to hold the middle ones, bins those inside it
    (:data:`STEP_BINS` bins) and counts their distinct values while there are at most
    :data:`STEP_BLOCK` of them; the range is narrowed to the bins of the middle ranks until
    its distinct values fit. The median is then taken of the one or two middle steps, as
    ``np.median`` takes it. ``drop_pages(array, start, stop)`` drops a file-backed ``t``'s
    pages once read."""
    n = len(t) - 1
    lo, hi = _step_range(t, drop_pages)
    if n <= STEP_BLOCK or not (np.isfinite(lo) and np.isfinite(hi)):
        return float(np.median(np.diff(t)))
    ranks = np.array(sorted({(n - 1) // 2, n // 2}))
    while True:
        edges = np.linspace(lo, hi, STEP_BINS + 1)
        below, counts, kept, n_kept = 0, np.zeros(STEP_BINS, dtype=np.int64), [], 0
        for _, d in _step_blocks(t, drop_pages):
            below += int(np.count_nonzero(d < lo))
            c = d[(d >= lo) & (d <= hi)]
            counts += np.histogram(c, edges)[0]
            if kept is not None:
                kept.append(np.unique(c, return_counts=True))
                n_kept += len(kept[-1][0])
                kept = kept if n_kept <= STEP_BLOCK else None
        if kept is not None:
            break
        i, j = np.searchsorted(np.cumsum(counts), ranks - below, side="right")[[0, -1]]
        narrowed = float(edges[i]), float(edges[j + 1])
        if narrowed == (lo, hi):  # more distinct values than bins can split: not met in logs
            return float(np.median(np.diff(t)))
        lo, hi = narrowed
    distinct, where = np.unique(np.concatenate([v for v, _ in kept]), return_inverse=True)
    total = np.bincount(where, weights=np.concatenate([w for _, w in kept]))
    middle = distinct[np.searchsorted(np.cumsum(total), ranks - below, side="right")]
    return float(np.median(middle))


def _step_range(t: np.ndarray, drop_pages: DropPages) -> tuple[float, float]:
    """Smallest and largest step of ``t`` in one pass over its blocks (NaN without steps,
    or where a step is NaN)."""
    if len(t) < 2:
        return np.nan, np.nan
    lo, hi = np.inf, -np.inf
    for _, d in _step_blocks(t, drop_pages):
        lo, hi = float(np.minimum(lo, d.min())), float(np.maximum(hi, d.max()))
    return lo, hi


def min_step(t: np.ndarray, drop_pages: DropPages = keep_pages) -> float:
    """``np.min(np.diff(t))``, the steps read :data:`STEP_BLOCK` at a time (``drop_pages``
    as in :func:`median_step`)."""
    return min(float(d.min()) for _, d in _step_blocks(t, drop_pages))


def strictly_increasing(t: np.ndarray, drop_pages: DropPages = keep_pages) -> bool:
    """``not np.any(np.diff(t) <= 0)`` (a NaN step passes, as there), the steps read
    :data:`STEP_BLOCK` at a time (``drop_pages`` as in :func:`median_step`)."""
    return not any(bool(np.any(d <= 0.0)) for _, d in _step_blocks(t, drop_pages))


def gap_starts(t: np.ndarray, drop_pages: DropPages = keep_pages) -> np.ndarray:
    """``np.flatnonzero(gap_mask(t))``, the steps read :data:`STEP_BLOCK` at a time
    (:func:`median_step`; ``drop_pages`` as there)."""
    med = median_step(t, drop_pages) if len(t) > 1 else 0.0
    if not med > 0.0:
        return np.zeros(0, dtype=np.intp)
    starts = [a + np.flatnonzero(d > GAP_FACTOR * med) for a, d in _step_blocks(t, drop_pages)]
    return np.concatenate(starts) if starts else np.zeros(0, dtype=np.intp)


def _check(name: str, value: np.ndarray, shape: tuple) -> np.ndarray:
    """Cast to float64 and check the shape; ``-1`` in ``shape`` matches any length."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim != len(shape) or any(
        s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True)
    ):
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class PrimaryGyro:
    """Raw primary triad rates: ``t_s`` (N,), ``omega_b_radps`` (N, 3) in body axes."""

    t_s: np.ndarray
    omega_b_radps: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _check("t_s", self.t_s, (-1,)))
        n = len(self.t_s)
        object.__setattr__(
            self, "omega_b_radps", _check("omega_b_radps", self.omega_b_radps, (n, 3))
        )


@dataclass(frozen=True, eq=False)
class SecondaryGyro:
    """Raw secondary rate about its sensing axis: ``t_s`` (N,), ``omega_h_radps`` (N,)."""

    t_s: np.ndarray
    omega_h_radps: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _check("t_s", self.t_s, (-1,)))
        n = len(self.t_s)
        object.__setattr__(self, "omega_h_radps", _check("omega_h_radps", self.omega_h_radps, (n,)))


@dataclass(frozen=True, eq=False)
class CameraInfo:
    """Pinhole intrinsics as in sensor_msgs/CameraInfo: K (3, 3) px, D plumb_bob (k1 k2 p1 p2 k3)."""

    width_px: int
    height_px: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _check("K", self.K, (3, 3)))
        object.__setattr__(self, "D", _check("D", self.D, (-1,)))


@dataclass(frozen=True, eq=False)
class CameraFrames:
    """Encoded camera frames: ``t_s`` (M,), ``data`` M encoded images, ``format`` per frame
    ('jpeg' or 'png'), and the intrinsics ``info``. Decode with ``cv2.imdecode``.

    ``data`` is any sequence of ``bytes``: a tuple in memory, or frames read from the log
    file as they are iterated (``diacube.logs.reader.open_log``)."""

    t_s: np.ndarray
    data: Sequence[bytes]
    format: tuple[str, ...]
    info: CameraInfo

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _check("t_s", self.t_s, (-1,)))
        if not (len(self.data) == len(self.format) == len(self.t_s)):
            raise ValueError("CameraFrames: t_s, data and format lengths differ")


@dataclass(frozen=True, eq=False)
class Truth:
    """Truth of a simulated log: ``t_s`` (N,), ``R_nb`` (N, 3, 3) NED attitude,
    ``omega_b_radps`` (N, 3) true inertial body rate (what ideal gyros measure), ``errors``.

    ``b_g_radps`` (N, 3), optional: a time-varying true primary drift (correction
    convention ``omega_true_b = omega_meas_b - b_g``), e.g. EuRoC ground-truth gyro bias.
    """

    t_s: np.ndarray
    R_nb: np.ndarray
    omega_b_radps: np.ndarray
    errors: SensorErrors | None = None
    b_g_radps: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", _check("t_s", self.t_s, (-1,)))
        n = len(self.t_s)
        object.__setattr__(self, "R_nb", _check("R_nb", self.R_nb, (n, 3, 3)))
        object.__setattr__(
            self, "omega_b_radps", _check("omega_b_radps", self.omega_b_radps, (n, 3))
        )
        if self.b_g_radps is not None:
            object.__setattr__(self, "b_g_radps", _check("b_g_radps", self.b_g_radps, (n, 3)))


@dataclass(frozen=True, eq=False)
class Log:
    """One log, in memory.

    Attributes:
        sensors: the ``diacube.sensors`` record (defaults when the log has none).
        primary: primary triad, or None when the log has none.
        secondary: secondary gyro, or None.
        camera: camera frames, or None.
        truth: truth streams (simulated logs), or None.
        source: file the log came from ('' for in-memory logs).
        skipped: per 'topic: reason', how many samples the reader skipped (never silent).
        t0_ns: absolute time of ``t_s = 0`` in integer ns (0 for simulated logs; the first
            stamp for recordings with epoch stamps): stamp_ns = t0_ns + round(t_s * 1e9).
        warnings: one-line reader warnings (missing metadata, gaps, salvaged file, ...).
        drop_pages: drops the resident pages of rows of the streams' arrays once read
            (:data:`DropPages`): :func:`diacube.logs.spill.evict` for a log read from a
            file, whose long streams are file-backed (docs/design.md §9); whole-stream
            checks pass it on.
    """

    sensors: SensorSpec
    primary: PrimaryGyro | None = None
    secondary: SecondaryGyro | None = None
    camera: CameraFrames | None = None
    truth: Truth | None = None
    source: str = ""
    skipped: dict[str, int] = field(default_factory=dict)
    t0_ns: int = 0
    warnings: tuple[str, ...] = ()
    drop_pages: DropPages = keep_pages

    @property
    def duration_s(self) -> float:
        """Span of the primary stream (or of the first stream present)."""
        for stream in (self.primary, self.secondary, self.camera, self.truth):
            if stream is not None and len(stream.t_s) > 1:
                return float(stream.t_s[-1] - stream.t_s[0])
        return 0.0


def hold_rates(
    t_s: np.ndarray, omega: np.ndarray, convention: str
) -> tuple[np.ndarray, np.ndarray]:
    """``(t_s, omega)`` of one gyro stream in the ``hold`` convention (module docstring).

    Args:
        t_s: stamps (N,); omega: rates (N,) or (N, axes).
        convention: ``hold``, ``instant`` or ``previous`` (``GyroSpec.sample_convention``).
    """
    t_s, omega = np.asarray(t_s, dtype=float), np.asarray(omega, dtype=float)
    if convention == "hold" or len(t_s) < 2:
        return t_s, omega
    if convention == "instant":
        out = omega.copy()
        out[:-1] = 0.5 * (omega[:-1] + omega[1:])
        return t_s, out
    if convention == "previous":
        return np.concatenate([[2.0 * t_s[0] - t_s[1]], t_s[:-1]]), omega
    raise ValueError(f"unknown sample convention {convention!r}")


def to_hold_convention(log: Log) -> Log:
    """``log`` with its primary and secondary streams in the ``hold`` convention, and the
    sensor record saying so (unchanged when both already are)."""
    spec = log.sensors
    p_conv, s_conv = spec.primary.sample_convention, spec.secondary.sample_convention
    if p_conv == "hold" and s_conv == "hold":
        return log
    primary, secondary = log.primary, log.secondary
    if primary is not None:
        primary = PrimaryGyro(*hold_rates(primary.t_s, primary.omega_b_radps, p_conv))
    if secondary is not None:
        secondary = SecondaryGyro(*hold_rates(secondary.t_s, secondary.omega_h_radps, s_conv))
    sensors = dataclasses.replace(
        spec,
        primary=dataclasses.replace(spec.primary, sample_convention="hold"),
        secondary=dataclasses.replace(spec.secondary, sample_convention="hold"),
    )
    return dataclasses.replace(log, sensors=sensors, primary=primary, secondary=secondary)
