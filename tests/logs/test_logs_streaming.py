"""Streaming reads: images stay in the file until iterated, in bounded memory."""

import tracemalloc

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from numpy.testing import assert_array_equal

from diacube.logs import cdr_fast, ros2_schemas
from diacube.logs.encoded_frames import EncodedFrames
from diacube.logs.mcap_writer import CHUNK_SIZE_BYTES
from diacube.logs.reader import open_log, read_log
from diacube.logs.writer import write_log
from diacube.sensors import SensorSpec
from diacube.streams import CameraFrames, CameraInfo, Log, PrimaryGyro

FRAME_BYTES = 200_000
"""Size of one synthetic encoded frame (a 640x480 JPEG is about 80 kB)."""
N_FRAMES = 300
PEAK_CHUNKS = 4
"""Traced allocations while opening and iterating: at most this many chunks' worth
(compressed body, decompressed records, the current frame), whatever the log's length."""


def _log(rng: np.random.Generator, n_frames: int, frame_bytes: int) -> Log:
    t = np.arange(20 * n_frames) / 200.0
    blobs = tuple(
        rng.integers(0, 256, frame_bytes, dtype=np.uint8).tobytes() for _ in range(n_frames)
    )
    info = CameraInfo(64, 48, np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]]))
    camera = CameraFrames(np.arange(n_frames) / 10.0, blobs, ("jpeg",) * n_frames, info)
    return Log(
        sensors=SensorSpec(),
        primary=PrimaryGyro(t, rng.normal(size=(len(t), 3))),
        camera=camera,
    )


def test_open_log_streams_the_same_frames_as_read_log(tmp_path):
    log = _log(np.random.default_rng(1), 30, 30_000)
    path = tmp_path / "a.mcap"
    write_log(path, log)
    lazy, whole = open_log(path), read_log(path)
    assert isinstance(lazy.camera.data, EncodedFrames)
    assert isinstance(whole.camera.data, tuple)
    assert tuple(lazy.camera.data) == whole.camera.data == log.camera.data
    assert lazy.camera.data[7] == log.camera.data[7]
    assert lazy.camera.data[-1] == log.camera.data[-1]
    assert tuple(lazy.camera.data[5:12]) == log.camera.data[5:12]
    assert_array_equal(lazy.camera.t_s, whole.camera.t_s)
    assert_array_equal(lazy.primary.omega_b_radps, log.primary.omega_b_radps)


def test_memory_holds_a_few_chunks_not_the_images(tmp_path):
    log = _log(np.random.default_rng(2), N_FRAMES, FRAME_BYTES)
    path = tmp_path / "big.mcap"
    write_log(path, log)
    del log
    tracemalloc.start()
    try:
        opened = open_log(path)
        total = 0
        for blob in opened.camera.data:
            total += len(blob)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert total == N_FRAMES * FRAME_BYTES
    print(f"traced peak {peak / 1e6:.1f} MB for {total / 1e6:.0f} MB of images")
    assert peak < PEAK_CHUNKS * CHUNK_SIZE_BYTES < total / 3


def test_unchunked_third_party_images_are_located(tmp_path):
    """Message records outside chunks (mcap's writer without chunking) are read in place."""
    from mcap.writer import Writer

    schema = ros2_schemas.COMPRESSED_IMAGE
    encode = serialize_dynamic(schema, ros2_schemas.msgdef(schema))[schema]
    rng = np.random.default_rng(3)
    blobs = [rng.integers(0, 256, 1000 + 37 * k, dtype=np.uint8).tobytes() for k in range(6)]
    path = tmp_path / "plain.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start(profile="ros2")
        sid = w.register_schema(schema, "ros2msg", ros2_schemas.msgdef(schema).encode())
        cid = w.register_channel("/camera/image/compressed", "cdr", sid)
        for k, blob in enumerate(blobs):
            t = (k + 1) * 100_000_000
            hdr = {"stamp": {"sec": 0, "nanosec": t}, "frame_id": "cam" * k}
            msg = {"header": hdr, "format": "jpeg", "data": blob}
            w.add_message(cid, log_time=t, data=encode(msg), publish_time=t)
        w.finish()
    log = open_log(path)
    assert list(log.camera.data) == blobs
    assert_array_equal(log.camera.t_s, (np.arange(6) + 1) * 100_000_000 / 1e9)


@pytest.mark.parametrize("frame_id", ["", "c", "camera", "camera_optical_frame_long"])
@pytest.mark.parametrize("fmt", ["jpeg", "png", "rgb8; jpeg compressed bgr8"])
def test_compressed_image_head_matches_generic_decoder(frame_id, fmt):
    schema = ros2_schemas.COMPRESSED_IMAGE
    encode = serialize_dynamic(schema, ros2_schemas.msgdef(schema))[schema]
    decode = generate_dynamic(schema, ros2_schemas.msgdef(schema))[schema]
    for n in (0, 1, 5, 1000):
        hdr = {"stamp": {"sec": 12, "nanosec": 345}, "frame_id": frame_id}
        raw = encode({"header": hdr, "format": fmt, "data": bytes(range(n % 256)) * (n // 256 + 1)})
        msg = decode(raw)
        stamp_ns, got_fmt, offset = cdr_fast.compressed_image_head(raw[:512], len(raw))
        assert stamp_ns == 12 * 10**9 + 345
        assert got_fmt == msg.format == fmt
        assert raw[offset:] == bytes(msg.data)
        assert cdr_fast.compressed_image_head(raw[:512], len(raw) + 1) is None


def test_open_log_leaves_no_reader_for_the_cycle_collector(tmp_path):
    """The reader's streams pointed back at it from the scan's sinks: that cycle kept the
    whole scan (every frame's payload prefix, docs/design.md §9) until a full collection."""
    import gc

    from diacube.logs import reader

    path = tmp_path / "log.mcap"
    write_log(path, _log(np.random.default_rng(3), 20, 2000))
    gc.collect()
    gc.disable()
    try:
        log = open_log(path)
        left = [o for o in gc.get_objects() if isinstance(o, reader._Reader | reader._Stream)]
    finally:
        gc.enable()
    assert len(log.camera.t_s) == 20
    assert left == []
