"""``diacube inspect``: what a log holds, as text.

Every topic of the file (mapped or not) with its type, message count, median rate,
duration and gaps (from the MCAP log times); then the diacube streams read through the
topic map (samples kept, skipped samples per reason, reader warnings), then the metadata
records. Works on diacube logs, third-party ROS 2 MCAP files and rosbag2 folders.
"""

from pathlib import Path

import numpy as np

from diacube.logs.reader import GAP_FACTOR, read_log_scan, stream_stats
from diacube.logs.topics import TopicMap

METADATA_VALUE_CHARS = 160
"""Longer metadata values are shortened in the report."""


def _stream_counts(log) -> dict[str, int]:
    counts = {}
    for role, stream in (
        ("primary", log.primary),
        ("secondary", log.secondary),
        ("camera_image", log.camera),
        ("truth_attitude", log.truth),
        ("truth_angular_velocity", log.truth),
    ):
        counts[role] = 0 if stream is None else len(stream.t_s)
    counts["camera_info"] = 1 if log.camera is not None else 0
    counts["truth_gyro_bias"] = (
        len(log.truth.t_s) if log.truth is not None and log.truth.b_g_radps is not None else 0
    )
    return counts


def inspect_report(path: str | Path, topics: TopicMap | None = None) -> str:
    """Text report of the log at ``path`` (see the module docstring).

    Raises:
        LogFormatError: as :func:`diacube.logs.reader.read_log`.
    """
    log, sc = read_log_scan(path, topics)
    tm = topics or TopicMap()
    role_of = {getattr(tm, r): r for r in TopicMap.roles() if getattr(tm, r)}
    lines = [
        (
            f"log: {path}  ({len(sc.files)} file{'s' * (len(sc.files) != 1)}, "
            f"profile {sc.profile or '-'}, t0 = {log.t0_ns} ns)"
        ),
        "",
        f"topics (rates and gaps from log times; gap = dt > {GAP_FACTOR:g}x median dt):",
    ]
    rows = [("topic", "type", "count", "rate_hz", "duration_s", "gaps", "max_gap_s", "role")]
    for name in sorted(sc.topics):
        data = sc.topics[name]
        st = stream_stats(np.sort(data.log_time_ns()))
        rows.append(
            (
                name,
                data.schema_name or "-",
                str(st.count),
                f"{st.rate_hz:.3f}",
                f"{st.duration_s:.3f}",
                str(st.gaps),
                f"{st.largest_gap_s:.3f}" if st.gaps else "-",
                role_of.get(name, ""),
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    counts = _stream_counts(log)
    lines += ["", "diacube streams (topic map):"]
    for role in TopicMap.roles():
        name = getattr(tm, role)
        if not name:
            lines.append(f"  {role:<24} (not read)")
            continue
        state = f"{counts[role]} samples" if name in sc.topics else "absent"
        lines.append(f"  {role:<24} {name:<32} {state}")
    if log.duration_s:
        lines.append(f"  duration {log.duration_s:.3f} s")
    lines += ["", "skipped samples:"]
    lines += [f"  {k}: {v}" for k, v in sorted(log.skipped.items())] or ["  none"]
    lines += ["", "warnings:"]
    lines += [f"  {w}" for w in log.warnings] or ["  none"]
    lines += ["", "metadata:"]
    if not sc.metadata:
        lines.append("  none")
    for rec, values in sc.metadata.items():
        lines.append(f"  {rec}:")
        for key, value in values.items():
            text = " ".join(str(value).split())
            if len(text) > METADATA_VALUE_CHARS:
                text = text[: METADATA_VALUE_CHARS - 3] + "..."
            lines.append(f"    {key} = {text}")
    return "\n".join(lines)
