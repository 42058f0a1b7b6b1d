"""Import a gyro CSV / whitespace text file as a diacube log (primaries only).

Columns are chosen by header name or 0-based index; a file whose first non-comment line is
not numeric has a header. Conversions (:class:`CsvFormat`):

- time: unit s, ms, us or ns -> integer ns stamps ``rint(t * unit_ns)`` (an all-integer ns
  column is parsed as integers, exactly); the log's ``t0_ns`` follows
  :func:`diacube.logs.reader.choose_t0_ns` (0 unless the stamps are epoch times);
- gyro: rad/s, deg/s, or raw counts with ``omega = (counts - offset) * scale`` rad/s;
- irregular sampling is kept as recorded (no resampling).

Unit checks: a gyro column whose header names a unit (``(deg/s)``, ``[rad/s]``, ``dps``, ...)
other than ``gyro_unit`` is an error naming the column; rates in rad/s whose quietest second
is far noisier than any gyro (:data:`SUSPICIOUS_STATIC_STD_RADPS`) or far above Earth rate
(:data:`SUSPICIOUS_STATIC_RATE_RADPS`) give a warning that the file may be in deg/s.

Rows with a non-numeric or non-finite value are skipped and counted in
``Log.skipped["<file name>: non-numeric or non-finite value"]``; rows whose time does not increase are
skipped and counted too. The sensor record is the default one with the measured median rate
(a CSV carries no data sheet; ``diacube allan`` estimates the noise terms) and the sample
convention the caller states (default ``hold``).
"""

import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from diacube.errors import LogFormatError
from diacube.frames import OMEGA_E_RADPS
from diacube.logs.reader import choose_t0_ns, stream_stats
from diacube.sensors import SAMPLE_CONVENTIONS, SensorSpec
from diacube.streams import Log, PrimaryGyro
from diacube.units import DEG, seconds_from_ns

TIME_UNITS_NS = {"s": 1e9, "ms": 1e6, "us": 1e3, "ns": 1.0}
GYRO_UNITS = ("rad/s", "deg/s", "counts")

HEADER_UNITS = {
    "deg/s": re.compile(r"(?i)deg(ree)?s?\s*/\s*s(ec)?\b|(?<![a-z])dps(?![a-z])|°\s*/\s*s"),
    "rad/s": re.compile(r"(?i)rad(ian)?s?\s*/\s*s(ec)?\b|(?<![a-z])rps(?![a-z])"),
}
"""Unit names recognised in a gyro column's header."""

QUIET_WINDOW_S = 1.0
"""Window of the magnitude check: the quietest (lowest-variance) second of the file."""
SUSPICIOUS_STATIC_STD_RADPS = 0.02
"""Rate standard deviation (rad/s, about 1.1 deg/s) of the quietest second above which
rad/s is suspicious: a MEMS gyro's sample noise is ~0.003 rad/s, a deg/s file read as
rad/s shows 57x its noise."""
SUSPICIOUS_STATIC_RATE_RADPS = 0.3
"""Mean rate (rad/s, about 17 deg/s, 4000x Earth rate) of the quietest second above which
rad/s is suspicious (uncalibrated MEMS biases reach ~0.08 rad/s)."""


@dataclass(frozen=True)
class CsvFormat:
    """How to read a gyro text file.

    Attributes:
        time_column: header name or 0-based index of the time column.
        time_unit: 's', 'ms', 'us' or 'ns'.
        gyro_columns: three names or indices (x, y, z in body axes).
        gyro_unit: 'rad/s', 'deg/s' or 'counts'.
        scale: rad/s per count (gyro_unit 'counts' only).
        offset: zero-rate count (gyro_unit 'counts' only).
        delimiter: field separator; 'whitespace' (or ' ') splits on runs of blanks.
        sample_convention: what a rate stamped ``t[k]`` stands for, ``hold``, ``instant`` or
            ``previous`` (:mod:`diacube.sensors`); written into the log's sensor record.
    """

    time_column: str | int = 0
    time_unit: str = "s"
    gyro_columns: tuple[str | int, str | int, str | int] = (1, 2, 3)
    gyro_unit: str = "rad/s"
    scale: float | None = None
    offset: float = 0.0
    delimiter: str = ","
    sample_convention: str = "hold"

    def __post_init__(self) -> None:
        if self.sample_convention not in SAMPLE_CONVENTIONS:
            raise LogFormatError(
                f"unknown sample convention {self.sample_convention!r} "
                f"(one of {', '.join(SAMPLE_CONVENTIONS)})",
                field="--sample-convention",
            )
        if self.time_unit not in TIME_UNITS_NS:
            raise LogFormatError(
                f"unknown time unit {self.time_unit!r} (one of {', '.join(TIME_UNITS_NS)})",
                field="--time-unit",
            )
        if self.gyro_unit not in GYRO_UNITS:
            raise LogFormatError(
                f"unknown gyro unit {self.gyro_unit!r} (one of {', '.join(GYRO_UNITS)})",
                field="--gyro-unit",
            )
        if len(self.gyro_columns) != 3:
            raise LogFormatError("expected three gyro columns (x, y, z)", field="--gyro")
        if self.gyro_unit == "counts" and self.scale is None:
            raise LogFormatError("raw counts need --scale (rad/s per count)", field="--scale")


def parse_column(text: str) -> str | int:
    """A CLI column spec: an integer is an index, anything else a header name."""
    text = text.strip()
    return int(text) if text.lstrip("-").isdigit() else text


def _split(line: str, delimiter: str) -> list[str]:
    if delimiter in ("whitespace", " ", ""):
        return line.split()
    return [p.strip() for p in line.split(delimiter)]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _index(col: str | int, names: list[str] | None, where: str, n_cols: int) -> int:
    if isinstance(col, int):
        if not 0 <= col < n_cols:
            raise LogFormatError(f"column index {col} out of range (0..{n_cols - 1})", where)
        return col
    if names is None:
        raise LogFormatError(f"column {col!r} named but the file has no header", where)
    if col not in names:
        raise LogFormatError(f"no column {col!r} (columns: {', '.join(names)})", where)
    return names.index(col)


def read_gyro_csv(path: str | Path, fmt: CsvFormat) -> Log:
    """Read the file at ``path`` as primaries (see the module docstring).

    Raises:
        LogFormatError: missing file, unknown column, no data rows (naming the file).
    """
    path = Path(path)
    where = str(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise LogFormatError(f"cannot read ({exc})", where) from exc
    rows = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise LogFormatError("no data rows", where)
    first = _split(rows[0], fmt.delimiter)
    names = None
    if not all(_is_number(f) for f in first):
        names, rows = first, rows[1:]
    n_cols = len(names) if names is not None else len(first)
    i_t = _index(fmt.time_column, names, where, n_cols)
    i_g = [_index(c, names, where, n_cols) for c in fmt.gyro_columns]
    t_text, g_vals, bad = [], [], 0
    for ln in rows:
        parts = _split(ln, fmt.delimiter)
        try:
            g = [float(parts[i]) for i in i_g]
            t = parts[i_t]
            float(t)
        except (ValueError, IndexError):
            bad += 1
            continue
        t_text.append(t)
        g_vals.append(g)
    if not t_text:
        raise LogFormatError("no numeric data rows", where)
    if fmt.time_unit == "ns" and all(s.lstrip("-").isdigit() for s in t_text):
        t_ns = np.array([int(s) for s in t_text], np.int64)
    else:
        t_ns = np.rint(np.array(t_text, float) * TIME_UNITS_NS[fmt.time_unit]).astype(np.int64)
    if names is not None:
        _check_header_units([names[i] for i in i_g], fmt.gyro_unit, where)
    raw = np.array(g_vals, float)
    if fmt.gyro_unit == "deg/s":
        omega = raw * DEG
    elif fmt.gyro_unit == "counts":
        omega = (raw - fmt.offset) * fmt.scale
    else:
        omega = raw
    skipped: dict[str, int] = {}
    finite = np.isfinite(omega).all(axis=1)
    if bad or not finite.all():
        skipped[f"{path.name}: non-numeric or non-finite value"] = bad + int(
            np.count_nonzero(~finite)
        )
    t_ns, omega = t_ns[finite], omega[finite]
    prev = np.maximum.accumulate(np.concatenate([[np.iinfo(np.int64).min], t_ns[:-1]]))
    keep = t_ns > prev
    if not keep.all():
        skipped[f"{path.name}: time does not increase"] = int(np.count_nonzero(~keep))
    t_ns, omega = t_ns[keep], omega[keep]
    t0 = choose_t0_ns(int(t_ns[0]))
    stats = stream_stats(t_ns)
    spec = SensorSpec()
    primary_spec = replace(
        spec.primary, rate_hz=round(stats.rate_hz, 6), sample_convention=fmt.sample_convention
    )
    spec = replace(spec, primary=primary_spec)
    warnings = [
        (
            f"{path.name}: no sensor data sheet in a CSV; default sensor spec with the measured "
            f"median rate {stats.rate_hz:.3f} Hz"
        )
    ]
    if fmt.gyro_unit == "rad/s":
        warnings += _magnitude_warnings(path.name, t_ns, omega)
    dt = np.diff(t_ns)
    if len(dt) and dt.max() > 1.05 * dt.min():
        warnings.append(
            f"{path.name}: irregular sampling kept as recorded (dt {dt.min() / 1e6:.3f} .. "
            f"{dt.max() / 1e6:.3f} ms, median {np.median(dt) / 1e6:.3f} ms)"
        )
    return Log(
        sensors=spec,
        primary=PrimaryGyro(seconds_from_ns(t_ns, t0), omega),
        source=where,
        skipped=skipped,
        t0_ns=t0,
        warnings=tuple(warnings),
    )


def header_unit(column_name: str) -> str | None:
    """The gyro unit a column header names ('deg/s' or 'rad/s'), or None."""
    found = [unit for unit, pattern in HEADER_UNITS.items() if pattern.search(column_name)]
    return found[0] if len(found) == 1 else None


def _check_header_units(columns: list[str], gyro_unit: str, where: str) -> None:
    if gyro_unit == "counts":
        return
    for name in columns:
        unit = header_unit(name)
        if unit is not None and unit != gyro_unit:
            raise LogFormatError(
                f"column {name!r} says {unit} but the gyro unit is {gyro_unit}: "
                f"pass --gyro-unit {unit}",
                where,
                "--gyro-unit",
            )


def _magnitude_warnings(name: str, t_ns: np.ndarray, omega: np.ndarray) -> list[str]:
    """A warning when even the quietest second of rad/s rates looks like deg/s."""
    t_s = (t_ns - t_ns[0]) / 1e9
    window = np.floor(t_s / QUIET_WINDOW_S).astype(np.int64)
    starts = np.flatnonzero(np.diff(window, prepend=-1))
    counts = np.diff(np.append(starts, len(t_s)))
    full = counts >= max(10, int(np.median(counts)) // 2)
    if not full.any():
        return []
    best = None
    for start, count in zip(starts[full], counts[full], strict=True):
        chunk = omega[start : start + count]
        std = float(chunk.std(axis=0).max())
        if best is None or std < best[0]:
            best = (std, float(np.abs(chunk.mean(axis=0)).max()), t_s[start])
    std, mean, t_start = best
    if std <= SUSPICIOUS_STATIC_STD_RADPS and mean <= SUSPICIOUS_STATIC_RATE_RADPS:
        return []
    line = (
        f"{name}: the quietest second (t = {t_start:.1f} s) has rate std {std:.3g} rad/s and "
        f"mean {mean:.3g} rad/s, far above a gyro's noise and Earth rate "
        f"({OMEGA_E_RADPS:.3g} rad/s): if the file is in deg/s, pass --gyro-unit deg/s"
    )
    return [line]
