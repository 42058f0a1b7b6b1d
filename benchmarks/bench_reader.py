"""Log reader and writer throughput, and log file size per hour.

Measured in one process on the same simulated ``survey`` logs (seed 0):

- reader: Imu messages/s of :func:`diacube.logs.reader.read_log` reading only the primary
  topic (target >= 100,000/s), all messages/s reading every topic, and, side by side on the
  same file, mcap-ros2-support's generic decoding of the Imu topic
  (``iter_decoded_messages``, the alternative the fast path replaces);
- camera frames decoded per second with ``cv2.imdecode`` (the frontend's cost to get pixels);
- writer: messages/s of :func:`diacube.logs.writer.write_log`, and of the mcap-ros2-support
  ``Writer`` on a slice of the same Imu stream;
- file size per hour without images (from a ``NO_IMAGES_LOG_S`` log) and with images (from a
  shorter ``IMAGES_LOG_S`` log); both are extrapolated linearly to one hour (the content is
  stationary in time, so size is linear in duration), and the note says from how long.
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from diacube.benchmarks.rows import BenchRow
from diacube.frontend.pipeline import decode
from diacube.logs import ros2_schemas
from diacube.logs.reader import read_log
from diacube.logs.topics import TopicMap
from diacube.logs.writer import imu_values, write_log
from diacube.sim.simulate import simulate_log
from diacube.units import HOUR, stamps_ns

READ_IMU_TARGET_MSG_PER_S = 100_000.0
"""Target: reading >= 100,000 Imu messages/s."""
SCENARIO = "survey"
SEED = 0
NO_IMAGES_LOG_S = {True: 120.0, False: 900.0}
"""Length of the image-free log (quick, full)."""
IMAGES_LOG_S = {True: 10.0, False: 60.0}
"""Length of the log with images (quick, full)."""
GENERIC_WRITE_SLICE = {True: 5_000, False: 30_000}
"""Imu messages encoded by the generic mcap-ros2 writer for the side-by-side ratio (the
generic decoder reads the whole Imu topic: cutting it short would charge it the whole
first chunk)."""
MIB = 1024.0 * 1024.0
PRIMARY_ONLY = TopicMap(
    secondary="",
    camera_image="",
    camera_info="",
    truth_attitude="",
    truth_angular_velocity="",
    truth_gyro_bias="",
)


def _best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _message_count(log) -> int:
    n = 0
    for stream in (log.primary, log.secondary, log.camera):
        n += 0 if stream is None else len(stream.t_s)
    if log.truth is not None:
        n += 2 * len(log.truth.t_s)
    return n + (1 if log.camera is not None else 0)


def _generic_decode_rate(path: Path) -> float:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        t0 = time.perf_counter()
        n = 0
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/imu/primary"]):
            _ = (msg.header.stamp.sec, msg.angular_velocity.x)
            n += 1
        return n / (time.perf_counter() - t0)


def _generic_write_rate(log, folder: Path, limit: int) -> float:
    from mcap_ros2.writer import Writer

    t_ns = stamps_ns(log.primary.t_s[:limit]).tolist()
    values = imu_values(log.primary.omega_b_radps[:limit])
    t0 = time.perf_counter()
    with open(folder / "generic.mcap", "wb") as f, Writer(f) as w:
        schema = w.register_msgdef(ros2_schemas.IMU, ros2_schemas.msgdef(ros2_schemas.IMU))
        for t, v in zip(t_ns, values.tolist(), strict=True):
            msg = {
                "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "body"},
                "orientation": dict(zip("xyzw", v[0:4], strict=True)),
                "orientation_covariance": v[4:13],
                "angular_velocity": dict(zip("xyz", v[13:16], strict=True)),
                "angular_velocity_covariance": v[16:25],
                "linear_acceleration": dict(zip("xyz", v[25:28], strict=True)),
                "linear_acceleration_covariance": v[28:37],
            }
            w.write_message("/imu/primary", schema, msg, log_time=t)
    return limit / (time.perf_counter() - t0)


def run(quick: bool = False) -> list[BenchRow]:
    rows: list[BenchRow] = []
    repeats = 2 if quick else 3
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        dur = NO_IMAGES_LOG_S[quick]
        log = simulate_log(SCENARIO, dur, SEED, images=False, progress=False)
        path = folder / "no_images.mcap"
        n_msgs = _message_count(log)
        write_s = _best_of(lambda: write_log(path, log), repeats)
        n_imu = len(log.primary.t_s)
        imu_s = _best_of(lambda: read_log(path, PRIMARY_ONLY), repeats)
        all_s = _best_of(lambda: read_log(path), repeats)
        note = f"{SCENARIO} {dur:g} s, {n_imu} Imu of {n_msgs} messages"
        rows += [
            BenchRow(
                "reader",
                "read_imu_msg_per_s",
                n_imu / imu_s,
                "msg/s",
                target=READ_IMU_TARGET_MSG_PER_S,
                comparison=">=",
                note=f"{note}; primary topic only (whole file scanned)",
            ),
            BenchRow("reader", "read_all_msg_per_s", n_msgs / all_s, "msg/s", note=note),
            BenchRow(
                "reader",
                "generic_decode_imu_msg_per_s",
                _generic_decode_rate(path),
                "msg/s",
                note=f"mcap-ros2 iter_decoded_messages, all {n_imu} Imu",
            ),
            BenchRow("reader", "write_msg_per_s", n_msgs / write_s, "msg/s", note=note),
            BenchRow(
                "reader",
                "generic_write_imu_msg_per_s",
                _generic_write_rate(log, folder, GENERIC_WRITE_SLICE[quick]),
                "msg/s",
                note=f"mcap-ros2 Writer, {GENERIC_WRITE_SLICE[quick]} Imu",
            ),
            BenchRow(
                "reader",
                "file_mib_per_hour_no_images",
                path.stat().st_size / MIB * HOUR / dur,
                "MiB",
                kind="memory",
                note=f"extrapolated from {dur:g} s (primary, secondary, truth)",
            ),
        ]
        dur_img = IMAGES_LOG_S[quick]
        log_img = simulate_log(SCENARIO, dur_img, SEED, images=True, progress=False)
        path_img = folder / "images.mcap"
        write_log(path_img, log_img)
        frames = read_log(path_img).camera
        decode_s = _best_of(lambda: [decode(d) for d in frames.data], repeats)
        rows += [
            BenchRow(
                "reader",
                "images_decoded_per_s",
                len(frames.data) / decode_s,
                "frame/s",
                note=f"cv2.imdecode, {frames.info.width_px}x{frames.info.height_px} "
                f"{frames.format[0]}, {len(frames.data)} frames",
            ),
            BenchRow(
                "reader",
                "file_mib_per_hour_with_images",
                path_img.stat().st_size / MIB * HOUR / dur_img,
                "MiB",
                kind="memory",
                note=f"extrapolated from {dur_img:g} s at {log_img.sensors.camera.rate_hz:g} Hz",
            ),
        ]
    for row in rows:
        target = "" if row.target is None else f" (target {row.comparison} {row.target:g})"
        print(f"{row.name}: {row.value:,.1f} {row.unit}{target}  [{row.note}]")
    return rows


if __name__ == "__main__":
    import argparse

    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    run(quick=False)
