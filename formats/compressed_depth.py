"""Depth images of ``image_transport``'s ``compressedDepth`` transport (PNG and RVL).

Most ROS recordings of a Kinect or RealSense do not hold raw ``sensor_msgs/Image`` depth but
``sensor_msgs/CompressedImage`` on ``…/image_raw/compressedDepth``, written by
``compressed_depth_image_transport`` (ROS 1 and ROS 2). Its ``format`` names the raw encoding
and the codec: ``"16UC1; compressedDepth"`` (older releases: PNG implied),
``"16UC1; compressedDepth png"``, ``"32FC1; compressedDepth rvl"``. Its ``data`` is

============ ==================================================================================
bytes        content
============ ==================================================================================
0–11         ``ConfigHeader``: int32 format, float32 ``depthParam[2]`` = (A, B), little-endian
12–          PNG of a 16-bit image; or, for RVL, uint32 cols, uint32 rows, then the RVL words
============ ==================================================================================

The 16-bit image is the depth in millimetres for ``16UC1``. For ``32FC1`` it is the quantised
inverse depth ``q = A / z + B`` (A = d(d + 1) with the publisher's ``depth_quantization`` d,
B = 1 − A / ``depth_max``), decoded as ``z = A / (q − B)`` in float32 as the transport's own
decoder does; ``q = 0`` is no depth. RVL is Wilson's run-length / variable-length code (A. D.
Wilson, "Fast lossless depth image compression", ISS 2017): pairs of (zero-run, non-zero-run)
lengths, the non-zero pixels as zigzag deltas from the previous non-zero pixel, every number
in 3-bit groups with a continuation bit, eight 4-bit groups to a little-endian 32-bit word,
most significant first. A stream that begins with the PNG signature has no header (the
transport's first releases).

:func:`decode` returns a :class:`~formats.records.DepthImage` (metres, NaN for no depth), so a
compressed depth stream is read like a raw one. The encoders are the transport's, for tests and
for writing such logs.
"""

from __future__ import annotations

import struct

import numpy as np

from formats import records as r
from formats.depth_units import metres_from_millimetres, nan_where_no_depth
from formats.errors import DataError

HEADER = struct.Struct("<iff")
"""``ConfigHeader``: compression format (int32 enum), depthParam[0], depthParam[1]."""
INV_DEPTH = 0
"""``ConfigHeader.format`` the transport writes (its enum's only value besides -1)."""
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_ENCODINGS = ("16UC1", "32FC1")
MAX_PIXELS = 1 << 26
"""An RVL size above 67 M pixels (8192 × 8192) is refused as damaged before anything is allocated."""


class CompressedDepthError(DataError):
    """A compressedDepth payload that cannot be decoded (the reader adds file, topic, index)."""


def is_compressed_depth(fmt: str) -> bool:
    """Whether a ``CompressedImage.format`` names the compressedDepth transport."""
    return "compresseddepth" in fmt.lower()


def parse_format(fmt: str) -> tuple[str, str]:
    """``(encoding, codec)`` of a compressedDepth ``format``; codec ``png`` unless it says ``rvl``.

    Raises:
        CompressedDepthError: the encoding before ``;`` is not 16UC1 or 32FC1.
    """
    encoding, _, rest = fmt.partition(";")
    encoding = encoding.strip()
    if encoding not in _ENCODINGS:
        raise CompressedDepthError(f"compressedDepth format {fmt!r}: encoding {encoding!r} "
                                   f"(expected {' or '.join(_ENCODINGS)})")
    return encoding, "rvl" if "rvl" in rest.lower().split() else "png"


def decode(header: r.Header, fmt: str, data: bytes) -> r.DepthImage:
    """A compressedDepth message's depth image, in metres (see the module's table).

    Raises:
        CompressedDepthError: unknown encoding, a payload shorter than its header, a PNG that
            OpenCV cannot read or that is not one 16-bit channel, or a damaged RVL stream.
    """
    encoding, codec = parse_format(fmt)
    if data[:8] == _PNG_MAGIC:  # the first releases wrote no header (16UC1 PNG only)
        quant, body, codec = None, data, "png"
    else:
        if len(data) < HEADER.size:
            raise CompressedDepthError(f"compressedDepth {fmt!r}: {len(data)} bytes, shorter "
                                       f"than its {HEADER.size}-byte header")
        _, a, b = HEADER.unpack_from(data)
        quant, body = (a, b), memoryview(data)[HEADER.size:]
    q = _png16(body, fmt) if codec == "png" else rvl_decode_image(body, fmt)
    if encoding == "16UC1":
        depth = metres_from_millimetres(q)
    else:
        if quant is None:
            raise CompressedDepthError(f"compressedDepth {fmt!r}: 32FC1 without the header "
                                       "that holds its quantisation")
        a, b = np.float32(quant[0]), np.float32(quant[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = nan_where_no_depth(a / (q.astype(np.float32) - b))
        depth[q == 0] = np.nan  # no return (A / −B would read as depth_max)
    return r.DepthImage(header, encoding, depth)


def _png16(body: bytes | memoryview, fmt: str) -> np.ndarray:
    import cv2  # heavy import kept local

    buf = np.frombuffer(body, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise CompressedDepthError(f"compressedDepth {fmt!r}: the PNG ({buf.size} bytes) "
                                   "cannot be decoded")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise CompressedDepthError(f"compressedDepth {fmt!r}: the PNG is {img.dtype} with "
                                   f"shape {img.shape}, not one 16-bit channel")
    return img


def rvl_decode_image(body: bytes | memoryview, fmt: str = "rvl") -> np.ndarray:
    """``uint32 cols, uint32 rows`` then RVL words -> ``(rows, cols)`` uint16."""
    if len(body) < 8:
        raise CompressedDepthError(f"compressedDepth {fmt!r}: {len(body)} bytes after the "
                                   "header, too short for the RVL image size")
    cols, rows = struct.unpack_from("<II", body)
    if cols * rows > MAX_PIXELS:
        raise CompressedDepthError(f"compressedDepth {fmt!r}: RVL image {cols}x{rows} is "
                                   f"larger than {MAX_PIXELS} pixels (damaged size)")
    return rvl_decode(memoryview(body)[8:], cols * rows, fmt).reshape(rows, cols)


_RVL_FAULTS = {-1: "the stream ends before the image is full", -2: "a number longer than 30 bits",
               -3: "a run ends past the image", -4: "a pixel outside 0–65535"}


def rvl_decode(stream: bytes | memoryview, n_pixels: int, fmt: str = "rvl",
               compiled: bool = True) -> np.ndarray:
    """``n_pixels`` uint16 values from an RVL stream (:mod:`formats._rvl_kernel`;
    ``compiled=False`` runs its Python code uncompiled, the tests' reference)."""
    if len(stream) % 4:
        stream = memoryview(stream)[:len(stream) - len(stream) % 4]  # a torn last word
    words = np.frombuffer(stream, dtype="<u4").astype(np.uint32)
    out = np.zeros(n_pixels, dtype=np.uint16)
    from formats import _rvl_kernel  # numba: imported when an RVL image is first read

    into = _rvl_kernel.rvl_into if compiled else _rvl_kernel.rvl_into.py_func
    status = into(words, out)
    if status:
        raise CompressedDepthError(f"compressedDepth {fmt!r}: damaged RVL stream "
                                   f"({_RVL_FAULTS[status]})")
    return out


def rvl_encode(pixels: np.ndarray) -> bytes:
    """The RVL stream of a uint16 image's pixels in row order (the transport's ``CompressRVL``)."""
    flat = np.ascontiguousarray(pixels, dtype=np.uint16).ravel().tolist()
    words: list[int] = []
    word = nibbles = 0

    def vle(value: int) -> None:
        nonlocal word, nibbles
        while True:
            nibble = value & 7
            value >>= 3
            if value:
                nibble |= 8
            word = ((word << 4) | nibble) & 0xFFFFFFFF
            nibbles += 1
            if nibbles == 8:
                words.append(word)
                word = nibbles = 0
            if not value:
                return

    k, n, previous = 0, len(flat), 0
    while k < n:
        start = k
        while k < n and flat[k] == 0:
            k += 1
        vle(k - start)
        start = k
        while k < n and flat[k] != 0:
            k += 1
        vle(k - start)
        for current in flat[start:k]:
            delta = current - previous
            vle((delta << 1) ^ (delta >> 31))
            previous = current
    if nibbles:
        words.append((word << (4 * (8 - nibbles))) & 0xFFFFFFFF)
    return np.asarray(words, dtype="<u4").tobytes()


def encode(depth: r.DepthImage, codec: str = "png", depth_max_m: float = 10.0,
           depth_quantization: float = 100.0) -> r.CompressedImage:
    """The compressedDepth message the transport publishes for ``depth`` (``codec`` png or rvl;
    for 32FC1 its defaults ``depth_max`` 10 m and ``depth_quantization`` 100)."""
    import cv2  # heavy import kept local

    z = depth.depth_m
    valid = np.isfinite(z) & (z > 0)
    if depth.encoding == "16UC1":
        q = np.rint(np.where(valid, z, 0.0) * 1000.0).astype(np.uint16)  # 0: no return
        a = b = 0.0
    elif depth.encoding == "32FC1":
        a = depth_quantization * (depth_quantization + 1.0)
        b = 1.0 - a / depth_max_m
        inside = valid & (z < depth_max_m)
        q = np.zeros(z.shape, dtype=np.uint16)
        q[inside] = (np.float32(a) / z[inside] + np.float32(b)).astype(np.uint16)
    else:
        raise ValueError(f"compressedDepth encodes 16UC1 or 32FC1, not {depth.encoding!r}")
    if codec == "png":
        ok, png = cv2.imencode(".png", q)
        assert ok
        body = png.tobytes()
    elif codec == "rvl":
        body = struct.pack("<II", q.shape[1], q.shape[0]) + rvl_encode(q)
    else:
        raise ValueError(f"codec {codec!r} (expected png or rvl)")
    return r.CompressedImage(depth.header, f"{depth.encoding}; compressedDepth {codec}",
                             HEADER.pack(INV_DEPTH, a, b) + body)
