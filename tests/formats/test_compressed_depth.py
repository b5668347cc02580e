"""``formats.compressed_depth``: the compressedDepth transport's PNG and RVL payloads, against
bytes worked out by hand from the codec's definition, against its own encoder, and read from
logs the real writers made (MCAP, ROS 1 and ROS 2 bags)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from formats import compressed_depth as cd
from formats import records as r
from formats.errors import DataError
from formats.logreader import open_log
from formats.logwriter import LogWriter
from tests.formats.conftest import CONTAINERS

H = r.Header(1_000, "camera_depth_optical_frame")


def _depth_mm(rng: np.random.Generator, shape=(48, 64), holes: float = 0.2) -> np.ndarray:
    """Millimetre depths 0.5–4.5 m as float32 metres, with scattered and blocked-out holes."""
    z = np.rint(rng.uniform(500, 4500, shape)).astype(np.float32) / np.float32(1000)
    z[rng.random(shape) < holes] = np.nan
    z[5:15, 10:30] = np.nan
    return z


# --- RVL, by hand -------------------------------------------------------------------------------
# Numbers are 3-bit groups, least significant first, with bit 8 set on every group but the last;
# eight 4-bit groups fill a 32-bit little-endian word from its top; the last word is padded.

def test_rvl_bytes_worked_out_by_hand() -> None:
    # [0, 0, 5, 5, 0]: zeros 2, non-zeros 2, deltas 5 -> zigzag 10 = 0o12 -> groups A 1, then 0
    # -> 0, then zeros 1, non-zeros 0: groups 2 2 A 1 0 1 0 (+ padding 0) = word 0x22A10100
    assert cd.rvl_encode(np.array([0, 0, 5, 5, 0], np.uint16)) == bytes.fromhex("0001a122")
    # [1000, 0]: zeros 0, non-zeros 1, delta 1000 -> zigzag 2000 = 0o3720 -> groups 8 A F 3,
    # then zeros 1, non-zeros 0: 0 1 8 A F 3 1 0 = word 0x018AF310
    assert cd.rvl_encode(np.array([1000, 0], np.uint16)) == bytes.fromhex("10f38a01")
    # a negative delta: [7, 3]: zeros 0, non-zeros 2, 7 -> 14 = 0o16 -> E 1; 3 - 7 = -4 -> 7
    # -> 7: 0 2 E 1 7 (+ 0 0 0) = 0x02E17000
    assert cd.rvl_encode(np.array([7, 3], np.uint16)) == bytes.fromhex("0070e102")
    for pixels, hexa in (([0, 0, 5, 5, 0], "0001a122"), ([1000, 0], "10f38a01"),
                         ([7, 3], "0070e102")):
        for compiled in (True, False):
            got = cd.rvl_decode(bytes.fromhex(hexa), len(pixels), compiled=compiled)
            assert got.tolist() == pixels


@pytest.mark.parametrize("holes", [0.0, 0.2, 0.9, 1.0])
def test_rvl_round_trip_and_the_compiled_decoder_equals_its_python(holes: float) -> None:
    rng = np.random.default_rng(int(holes * 10))
    q = rng.integers(1, 65536, (30, 40)).astype(np.uint16)  # deltas of every size and sign
    q[rng.random(q.shape) < holes] = 0
    stream = cd.rvl_encode(q)
    fast = cd.rvl_decode(stream, q.size)
    assert np.array_equal(fast.reshape(q.shape), q)
    assert np.array_equal(cd.rvl_decode(stream, q.size, compiled=False), fast)


def test_a_damaged_rvl_stream_is_an_error_never_garbage() -> None:
    q = np.arange(1, 200, dtype=np.uint16)
    stream = cd.rvl_encode(q)
    with pytest.raises(cd.CompressedDepthError, match="ends before the image is full"):
        cd.rvl_decode(stream[:8], q.size)
    with pytest.raises(cd.CompressedDepthError, match="past the image"):
        cd.rvl_decode(stream, q.size - 50)
    with pytest.raises(cd.CompressedDepthError, match="longer than 30 bits"):
        cd.rvl_decode(b"\xff" * 16, 10)
    body = struct.pack("<II", 1 << 20, 1 << 20) + stream  # 10^12 pixels: refused, not allocated
    with pytest.raises(cd.CompressedDepthError, match="larger than"):
        cd.rvl_decode_image(body)


# --- whole messages -----------------------------------------------------------------------------

@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_16uc1_is_lossless(codec: str) -> None:
    z = _depth_mm(np.random.default_rng(3))
    msg = cd.encode(r.DepthImage(H, "16UC1", z), codec)
    assert msg.format == f"16UC1; compressedDepth {codec}"
    back = cd.decode(msg.header, msg.format, msg.data)
    assert back.encoding == "16UC1" and back.depth_m.dtype == np.float32
    assert np.array_equal(back.depth_m, z, equal_nan=True)


@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_32fc1_inverse_depth_within_its_quantisation_step(codec: str) -> None:
    rng = np.random.default_rng(4)
    z = rng.uniform(0.3, 12.0, (40, 50)).astype(np.float32)
    z[rng.random(z.shape) < 0.1] = np.nan
    msg = cd.encode(r.DepthImage(H, "32FC1", z), codec)  # depth_max 10 m, quantisation 100
    back = cd.decode(msg.header, msg.format, msg.data).depth_m
    kept = np.isfinite(z) & (z < 10.0)
    assert np.array_equal(np.isfinite(back), kept)  # beyond depth_max the transport drops it
    a = 100.0 * 101.0
    step = z[kept].astype(float) ** 2 / a  # dz = z^2 / A per unit of the inverse depth
    assert np.all(np.abs(back[kept] - z[kept]) <= step * (1 + 1e-3) + 1e-6)


def test_32fc1_header_and_value_worked_out_by_hand() -> None:
    # A = 100 * 101 = 10100, B = 1 - A / 10 = -1009; 2 m -> q = 10100 / 2 - 1009 = 4041,
    # decoded 10100 / (4041 + 1009) = 2 m exactly
    msg = cd.encode(r.DepthImage(H, "32FC1", np.full((2, 3), 2.0, np.float32)), "rvl")
    assert msg.data[:12] == struct.pack("<iff", 0, 10100.0, -1009.0)
    assert cd.rvl_decode_image(msg.data[12:]).tolist() == [[4041] * 3] * 2
    assert np.all(cd.decode(msg.header, msg.format, msg.data).depth_m == 2.0)


def test_the_first_releases_headerless_png_and_the_format_without_a_codec() -> None:
    import cv2

    q = np.array([[0, 1500], [2500, 0]], np.uint16)
    png = cv2.imencode(".png", q)[1].tobytes()
    for data in (png, struct.pack("<iff", 0, 0.0, 0.0) + png):
        back = cd.decode(H, "16UC1; compressedDepth", data).depth_m
        assert np.array_equal(back, np.array([[np.nan, 1.5], [2.5, np.nan]], np.float32),
                              equal_nan=True)


@pytest.mark.parametrize("fmt, data, match", [
    ("mono8; compressedDepth", bytes(20), "encoding 'mono8'"),
    ("16UC1; compressedDepth png", bytes(5), "shorter than its 12-byte header"),
    ("16UC1; compressedDepth png", bytes(40), "cannot be decoded"),
    ("32FC1; compressedDepth png", None, "without the header"),
    ("16UC1; compressedDepth png", "8bit", "not one 16-bit channel"),
])
def test_bad_payloads_say_what_is_wrong(fmt: str, data, match: str) -> None:
    import cv2

    if data is None:
        data = cv2.imencode(".png", np.ones((2, 2), np.uint16))[1].tobytes()
    elif data == "8bit":
        data = bytes(12) + cv2.imencode(".png", np.ones((2, 2), np.uint8))[1].tobytes()
    with pytest.raises(cd.CompressedDepthError, match=match):
        cd.decode(H, fmt, data)


# --- through the readers ------------------------------------------------------------------------

@pytest.mark.parametrize("container", CONTAINERS)
def test_a_compressed_depth_topic_reads_as_its_depth_image(tmp_path, container) -> None:
    """Written by the real writers (mcap, rosbags) as ``sensor_msgs/CompressedImage``; read back
    it is the depth image, and the depth role takes it over a colour camera's JPEG stream."""
    import cv2

    fmt, kw, name = container
    rng = np.random.default_rng(5)
    frames = [_depth_mm(rng) for _ in range(3)]
    jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))[1].tobytes()
    K = np.array([[52.5, 0, 32.0], [0, 52.5, 24.0], [0, 0, 1]])
    info = r.CameraInfo(H, 48, 64, "plumb_bob", np.zeros(5), K, np.eye(3),
                        np.hstack([K, np.zeros((3, 1))]))
    path = tmp_path / name
    with LogWriter(path, fmt, **kw) as w:
        for k, z in enumerate(frames):
            t = 1_000_000_000 * (k + 1)
            w.write("/camera/depth/image_raw/compressedDepth",
                    cd.encode(r.DepthImage(r.Header(t, H.frame_id), "16UC1", z),
                              ("png", "rvl")[k % 2]), t)
            w.write("/camera/depth/camera_info", info, t)
            w.write("/camera/rgb/image_raw/compressed", r.CompressedImage(
                r.Header(t, "rgb"), "jpeg", jpeg), t)
    with open_log(path) as log:
        roles = log.resolve_roles(["depth_image", "camera_info", "image"])
        assert roles == {"depth_image": "/camera/depth/image_raw/compressedDepth",
                         "camera_info": "/camera/depth/camera_info",
                         "image": "/camera/rgb/image_raw/compressed"}
        got = [m.record for m in log.messages({"d": roles["depth_image"]})]
    assert all(isinstance(g, r.DepthImage) and g.encoding == "16UC1" for g in got)
    for g, z in zip(got, frames, strict=True):
        assert np.array_equal(g.depth_m, z, equal_nan=True)


def test_raw_and_compressed_of_one_camera_is_the_raw_stream(tmp_path) -> None:
    z = _depth_mm(np.random.default_rng(6))
    raw = r.DepthImage(H, "16UC1", z)
    path = tmp_path / "both.mcap"
    with LogWriter(path, "mcap") as w:
        w.write("/camera/depth/image_raw", raw, 1_000)
        w.write("/camera/depth/image_raw/compressedDepth", cd.encode(raw, "png"), 1_000)
        w.write("/camera/rgb/image_raw", r.Image(H, "rgb8", np.zeros((2, 2, 3), np.uint8)), 1_000)
        w.write("/camera/rgb/image_raw/compressed", r.CompressedImage(H, "jpeg", bytes(10)), 1_000)
    from formats.roles import assign_all

    with open_log(path) as log:
        got = assign_all(log, {}, ["depth_image", "image"])
    assert got["depth_image"].topic == "/camera/depth/image_raw"
    assert got["image"].topic == "/camera/rgb/image_raw"
    assert "raw stream" in got["depth_image"].note


def test_a_damaged_compressed_depth_message_names_its_topic_and_index(tmp_path) -> None:
    z = _depth_mm(np.random.default_rng(7))
    good = cd.encode(r.DepthImage(H, "16UC1", z), "rvl")
    bad = r.CompressedImage(H, good.format, good.data[:40])  # cut short
    path = tmp_path / "bad.mcap"
    topic = "/camera/depth/image_raw/compressedDepth"
    with LogWriter(path, "mcap") as w:
        for k, msg in enumerate((good, good, bad)):
            w.write(topic, msg, 1_000 + k)
    with open_log(path) as log, pytest.raises(DataError) as err:
        list(log.messages({"d": topic}))
    assert topic in str(err.value) and "ends before the image is full" in str(err.value)
