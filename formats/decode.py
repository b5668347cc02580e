"""Decode ROS messages from any backend into :mod:`formats.records` values.

Three backends hand us differently shaped objects for the same message:
rosbags dataclasses (ROS 1 and ROS 2 bags: ``sec/nanosec`` stamps, numpy arrays,
upper-case ``K`` in ROS 1 ``CameraInfo``), ``mcap_ros2`` dynamic objects (lists,
``bytes`` for ``uint8[]``) and ``mcap_ros1`` genpy-like objects (``secs/nsecs``,
``bytes``). The small accessors below hide those differences.

Validation choices (see ``docs/formats.md``):

- NaN/inf is an error in poses, twists, IMU, joint states, transforms, camera
  intrinsics; it is legitimate in cloud points, depth pixels and laser ranges /
  intensities; ``NavSatFix`` may carry NaN altitude (unknown), NaN covariance
  when its type is 0 (unknown) and NaN latitude/longitude when status is -1 (no fix).
- ``PointCloud2`` / ``Image``: declared sizes are checked against the data
  length with integer arithmetic before any array is allocated.
- Depth: ``16UC1`` millimetres -> metres with 0 -> NaN; ``32FC1`` metres with
  0, negative and non-finite -> NaN. A ``CompressedImage`` of the ``compressedDepth``
  transport (PNG or RVL) becomes the same depth image (:mod:`formats.compressed_depth`).
- Field types are checked, not assumed: a log's own type definitions drive the
  deserialisers, so a damaged definition can hand us a string where a number
  belongs, an array for a scalar, a missing field. The accessors raise
  :class:`DecodeError` for all of those; any other exception from a decoder is a
  bug in it and propagates as such.
"""

from __future__ import annotations

import array
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from formats import compressed_depth
from formats import records as r
from formats.depth_units import metres_from_millimetres, nan_where_no_depth
from formats.encode import DEPTH_ENCODINGS, IMAGE_ENCODINGS, POINTFIELD_DTYPES
from formats.errors import DataError


class DecodeError(DataError):
    """A message is undecodable or holds invalid values (the reader adds file/topic/index)."""


def normalize_msgtype(name: str) -> str:
    """``sensor_msgs/PointCloud2`` or ``sensor_msgs/msg/PointCloud2`` -> the latter."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


# --- accessors -------------------------------------------------------------------------------


def _f(obj: Any, name: str) -> Any:
    """Field ``name`` of a message, whatever the backend's spelling (``k`` / ``K``)."""
    try:
        return getattr(obj, name)
    except AttributeError:
        pass
    try:
        return getattr(obj, name.upper())
    except AttributeError:
        raise DecodeError(f"message has no field {name!r}") from None


def _kind(v: Any) -> str:
    """What a value is, for messages about a field of the wrong type."""
    if isinstance(v, np.ndarray):
        return f"an array of {v.dtype}"
    return f"{type(v).__name__} {v!r}"[:60] if isinstance(v, (str, bytes)) else type(v).__name__


def _int(obj: Any, name: str) -> int:
    """An integer (or bool) field as a Python int."""
    v = _f(obj, name)
    if type(v) is int:  # the common case first
        return v
    if isinstance(v, (int, np.integer, np.bool_)):
        return int(v)
    raise DecodeError(f"field {name!r} is {_kind(v)}, expected an integer")


_NUMBER_TYPES = (int, float, np.integer, np.floating, np.bool_)


def _float(obj: Any, name: str) -> float:
    """A numeric field as a Python float (not checked for NaN/inf)."""
    v = _f(obj, name)
    if type(v) is float:  # the common case first (rosbags, mcap): no tuple of types to walk
        return v
    if isinstance(v, _NUMBER_TYPES):
        return float(v)
    raise DecodeError(f"field {name!r} is {_kind(v)}, expected a number")


def _bool(obj: Any, name: str) -> bool:
    return bool(_int(obj, name))


def _str(obj: Any, name: str) -> str:
    v = _f(obj, name)
    if isinstance(v, str):
        return v
    raise DecodeError(f"field {name!r} is {_kind(v)}, expected a string")


def _seq(obj: Any, name: str) -> list[Any] | tuple[Any, ...]:
    """A sequence field (``T[]`` of messages or strings) as the backend's list/tuple."""
    v = _f(obj, name)
    if isinstance(v, (list, tuple)):
        return v
    raise DecodeError(f"field {name!r} is {_kind(v)}, expected a sequence")


def stamp_ns(t: Any) -> int:
    """``builtin_interfaces/Time`` (``sec/nanosec``) or ROS 1 time (``secs/nsecs``) in ns."""
    if hasattr(t, "nanosec"):
        return _int(t, "sec") * 1_000_000_000 + _int(t, "nanosec")
    if hasattr(t, "nsecs"):
        return _int(t, "secs") * 1_000_000_000 + _int(t, "nsecs")
    raise DecodeError(f"stamp is {_kind(t)}, expected a time (sec/nanosec or secs/nsecs)")


def header_of(msg: Any) -> r.Header:
    h = _f(msg, "header")
    return r.Header(stamp_ns(_f(h, "stamp")), _str(h, "frame_id"))


def raw_bytes(data: Any, what: str = "data") -> memoryview:
    """A ``uint8[]`` field as a read-only byte view (uint8 ndarray, bytes, memoryview or a
    list of ints).

    Raises:
        DecodeError: anything else (a damaged type definition can make it a string,
            a float array, a number).
    """
    if isinstance(data, np.ndarray):
        if data.ndim == 1 and data.dtype.kind in "ui" and data.dtype.itemsize == 1:
            return memoryview(np.ascontiguousarray(data).view(np.uint8)).cast("B")
    elif isinstance(data, (bytes, bytearray)) or (isinstance(data, memoryview)
                                                  and data.c_contiguous):
        return memoryview(data).cast("B")
    elif isinstance(data, (list, tuple)) and all(
            isinstance(b, (int, np.integer)) and 0 <= b <= 255 for b in data):
        return memoryview(bytes(data))
    raise DecodeError(f"{what} is {_kind(data)}, expected bytes")


def _numbers(v: Any, what: str) -> np.ndarray:
    """A numeric array field (ndarray, list, tuple, array.array) as an ndarray.

    ROS has no nested arrays, so a backend's list holds scalars or messages; anything
    but numbers (strings, messages, bytes, a lone scalar) is a DecodeError.
    """
    if isinstance(v, np.ndarray):
        a = v
    elif isinstance(v, (list, tuple, array.array)) and all(
            isinstance(x, (int, float, np.integer, np.floating, np.bool_)) for x in v):
        a = np.asarray(v)
    else:
        raise DecodeError(f"{what} is {_kind(v)}, expected numbers")
    if a.dtype.kind not in "biuf":
        raise DecodeError(f"{what} is {_kind(a)}, expected numbers")
    return a.reshape(-1)


def _all_finite(a: np.ndarray) -> bool:
    """No NaN/inf in ``a``. A finite sum proves it (NaN and inf propagate through a sum); only a
    non-finite one, which an overflow of large finite values also gives, needs the exact test."""
    return math.isfinite(a.sum()) or bool(np.isfinite(a).all())


def floats(v: Any, n: int | None = None, *, what: str, finite: bool = True) -> np.ndarray:
    if type(v) is np.ndarray and v.dtype.kind in "biuf":  # the backends' arrays: _numbers' case
        out = v.reshape(-1).astype(np.float64)
    else:
        out = _numbers(v, what).astype(np.float64)
    if n is not None and out.shape[0] != n:
        raise DecodeError(f"{what}: expected {n} values, found {out.shape[0]}")
    if finite and not _all_finite(out):
        raise DecodeError(f"{what} holds NaN/inf")
    return out


def _finite_array(vals: tuple[float, ...], what: str) -> np.ndarray:
    """Python floats (from :func:`_float`) as a float64 array; NaN/inf is a DecodeError."""
    if not all(map(math.isfinite, vals)):
        raise DecodeError(f"{what} holds NaN/inf")
    return np.array(vals, dtype=np.float64)


def _vec3(v: Any, what: str) -> np.ndarray:
    return _finite_array((_float(v, "x"), _float(v, "y"), _float(v, "z")), what)


def _quat(q: Any, what: str) -> np.ndarray:
    return _finite_array((_float(q, "x"), _float(q, "y"), _float(q, "z"), _float(q, "w")), what)


def _mat(v: Any, n: int, what: str, *, finite: bool = True) -> np.ndarray:
    return floats(v, n * n, what=what, finite=finite).reshape(n, n)


# --- point clouds and images -----------------------------------------------------------------


def decode_pointcloud(msg: Any) -> r.PointCloud:
    """``sensor_msgs/PointCloud2`` -> :class:`PointCloud` (see module notes on validation)."""
    height, width = _int(msg, "height"), _int(msg, "width")
    point_step, row_step = _int(msg, "point_step"), _int(msg, "row_step")
    data = raw_bytes(_f(msg, "data"), "PointCloud2 data")
    # integer checks first: never allocate what the header claims before it matches the data
    if min(height, width, point_step, row_step) < 0:
        raise DecodeError(f"PointCloud2 has a negative size: height {height}, width {width}, "
                          f"point_step {point_step}, row_step {row_step}")
    if height * row_step != len(data):
        raise DecodeError(
            f"PointCloud2 declares height*row_step = {height}*{row_step} = {height * row_step} "
            f"bytes, data has {len(data)}")
    if row_step < width * point_step:
        raise DecodeError(
            f"PointCloud2 row_step {row_step} < width*point_step = {width}*{point_step}")
    order = ">" if _bool(msg, "is_bigendian") else "<"
    names, formats, offsets = [], [], []
    for pf in _seq(msg, "fields"):
        name, datatype = _str(pf, "name"), _int(pf, "datatype")
        offset, count = _int(pf, "offset"), _int(pf, "count")
        if datatype not in POINTFIELD_DTYPES:
            raise DecodeError(f"PointCloud2 field {name!r}: unknown datatype {datatype}")
        base = POINTFIELD_DTYPES[datatype].newbyteorder(order)
        if count < 1 or offset < 0 or offset + base.itemsize * count > point_step:
            raise DecodeError(
                f"PointCloud2 field {name!r} (offset {offset}, count {count}) "
                f"does not fit point_step {point_step}")
        if name in names:
            raise DecodeError(f"PointCloud2 field {name!r} appears twice")
        names.append(name)
        formats.append((base, (count,)) if count > 1 else base)
        offsets.append(offset)
    shape = (height, width) if height > 1 else (height * width,)
    fields: dict[str, np.ndarray] = {}
    if names and height * width > 0:
        dt = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                       "itemsize": point_step})
        rows = np.frombuffer(data, dtype=np.uint8).reshape(height, row_step)
        pts = rows[:, : width * point_step].view(dt).reshape(height, width)
        for name in names:
            col = pts[name]
            native = col.dtype.base.newbyteorder("=")
            fields[name] = col.astype(native).reshape(shape + col.shape[2:])
    else:
        for name, fmt in zip(names, formats):
            base, extra = (fmt[0], fmt[1]) if isinstance(fmt, tuple) else (fmt, ())
            fields[name] = np.zeros(shape + extra, dtype=base.newbyteorder("="))
    return r.PointCloud(header_of(msg), height, width, fields, _bool(msg, "is_dense"))


def _pixels(msg: Any, copy: bool = True) -> tuple[str, np.ndarray]:
    """The encoding and the pixels in native byte order; ``copy=False``: a read-only view of
    the message's bytes where they are already native and contiguous."""
    encoding = _str(msg, "encoding")
    if encoding not in IMAGE_ENCODINGS:
        raise DecodeError(f"Image encoding {encoding!r} not supported "
                          f"(expected one of {', '.join(IMAGE_ENCODINGS)})")
    kind, channels = IMAGE_ENCODINGS[encoding]
    dt = np.dtype(kind).newbyteorder(">" if _bool(msg, "is_bigendian") else "<")
    height, width, step = _int(msg, "height"), _int(msg, "width"), _int(msg, "step")
    data = raw_bytes(_f(msg, "data"), "Image data")
    row_bytes = width * channels * dt.itemsize
    if min(height, width, step) < 0:
        raise DecodeError(f"Image has a negative size: {width}x{height}, step {step}")
    if height * step != len(data) or step < row_bytes:
        raise DecodeError(
            f"Image {width}x{height} {encoding} with step {step} needs {height * step} bytes "
            f"(row {row_bytes}), data has {len(data)}")
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, step)[:, :row_bytes]
    px = np.ascontiguousarray(rows).view(dt).reshape((height, width, channels) if channels > 1
                                                     else (height, width))
    return encoding, px.astype(dt.newbyteorder("="), copy=copy)


def decode_image(msg: Any) -> r.Image | r.DepthImage:
    """``sensor_msgs/Image`` -> :class:`DepthImage` (16UC1, 32FC1) or :class:`Image`."""
    encoding = _str(msg, "encoding")
    depth_px = encoding in DEPTH_ENCODINGS
    encoding, px = _pixels(msg, copy=not depth_px)  # a depth image is converted: no copy first
    if not depth_px:
        return r.Image(header_of(msg), encoding, px)
    if encoding == "16UC1":  # millimetres, 0 = no return: a table of every value's metres
        depth = metres_from_millimetres(px)
    else:  # a copy: the message's bytes are read-only
        depth = nan_where_no_depth(px.astype(np.float32))
    return r.DepthImage(header_of(msg), encoding, depth)


def decode_compressed(rec: r.CompressedImage) -> r.Image:
    """Decompress a :class:`CompressedImage` with OpenCV.

    Returns:
        ``bgr8`` (colour, OpenCV channel order), ``mono8`` or ``mono16`` image.

    Raises:
        DecodeError: the bytes are not an image OpenCV can read.
    """
    import cv2  # heavy import kept local

    buf = np.frombuffer(rec.data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise DecodeError(f"CompressedImage ({rec.format!r}, {len(rec.data)} bytes) "
                          "cannot be decoded")
    if img.ndim == 2:
        encoding = "mono16" if img.dtype == np.uint16 else "mono8"
    elif img.shape[2] == 4:
        encoding = "bgra8"
    else:
        encoding = "bgr8"
    return r.Image(rec.header, encoding, img)


def pinhole_intrinsics(depth: r.DepthImage, info: r.CameraInfo) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` of ``info`` for ``depth``, after checking that they belong together:
    the same image size, positive focal lengths (``DecodeError`` otherwise)."""
    h, w = depth.depth_m.shape
    if (info.height, info.width) != (h, w):
        raise DecodeError(f"depth image is {w}x{h} but CameraInfo says {info.width}x{info.height}")
    fx, fy, cx, cy = info.K[0, 0], info.K[1, 1], info.K[0, 2], info.K[1, 2]
    if not (fx > 0 and fy > 0):
        raise DecodeError(f"CameraInfo K has non-positive focal lengths fx={fx}, fy={fy}")
    return float(fx), float(fy), float(cx), float(cy)


def depth_to_cloud(depth: r.DepthImage, info: r.CameraInfo) -> r.PointCloud:
    """Back-project a depth image through the pinhole ``K`` into an organized cloud.

    Args:
        depth: ``(H, W)`` metres, NaN where no depth.
        info: camera intrinsics of the same camera (``K`` is 3x3).

    Returns:
        ``H x W`` cloud in the camera optical frame (x right, y down, z forward),
        float32 ``x y z``, NaN where the depth is NaN.
    """
    h, w = depth.depth_m.shape
    fx, fy, cx, cy = pinhole_intrinsics(depth, info)
    z = depth.depth_m.astype(np.float64)
    v, u = np.mgrid[0:h, 0:w]
    x = (u - cx) * z / fx  # pinhole: u = fx x/z + cx
    y = (v - cy) * z / fy
    fields = {k: a.astype(np.float32).reshape(h, w) for k, a in (("x", x), ("y", y), ("z", z))}
    dense = bool(np.all(np.isfinite(z)))
    if h == 1:
        fields = {k: a.reshape(w) for k, a in fields.items()}
    return r.PointCloud(depth.header, h, w, fields, dense)


# --- everything else -------------------------------------------------------------------------


def decode_camera_info(msg: Any) -> r.CameraInfo:
    return r.CameraInfo(
        header_of(msg), _int(msg, "height"), _int(msg, "width"),
        _str(msg, "distortion_model"), floats(_f(msg, "d"), what="CameraInfo D"),
        _mat(_f(msg, "k"), 3, "CameraInfo K"), _mat(_f(msg, "r"), 3, "CameraInfo R"),
        floats(_f(msg, "p"), 12, what="CameraInfo P").reshape(3, 4))


def _pose_parts(p: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    return _vec3(_f(p, "position"), f"{what} position"), _quat(_f(p, "orientation"),
                                                                f"{what} orientation")


def decode_odometry(msg: Any) -> r.Odometry:
    pwc, twc = _f(msg, "pose"), _f(msg, "twist")
    pos, quat = _pose_parts(_f(pwc, "pose"), "Odometry pose")
    tw = _f(twc, "twist")
    return r.Odometry(
        header_of(msg), _str(msg, "child_frame_id"), pos, quat,
        _mat(_f(pwc, "covariance"), 6, "Odometry pose covariance"),
        _vec3(_f(tw, "linear"), "Odometry linear velocity"),
        _vec3(_f(tw, "angular"), "Odometry angular velocity"),
        _mat(_f(twc, "covariance"), 6, "Odometry twist covariance"))


def decode_twist(msg: Any) -> r.Twist:
    tw = _f(msg, "twist")
    return r.Twist(header_of(msg), _vec3(_f(tw, "linear"), "Twist linear"),
                   _vec3(_f(tw, "angular"), "Twist angular"))


def decode_imu(msg: Any) -> r.Imu:
    return r.Imu(
        header_of(msg), _quat(_f(msg, "orientation"), "Imu orientation"),
        _mat(_f(msg, "orientation_covariance"), 3, "Imu orientation covariance"),
        _vec3(_f(msg, "angular_velocity"), "Imu angular velocity"),
        _mat(_f(msg, "angular_velocity_covariance"), 3, "Imu angular velocity covariance"),
        _vec3(_f(msg, "linear_acceleration"), "Imu linear acceleration"),
        _mat(_f(msg, "linear_acceleration_covariance"), 3, "Imu acceleration covariance"))


def decode_navsatfix(msg: Any) -> r.NavSatFix:
    st = _f(msg, "status")
    status, cov_type = _int(st, "status"), _int(msg, "position_covariance_type")
    # NaN position or covariance: what drivers publish without a fix (kept: the consumer counts
    # and rejects such fixes); an infinite one is a bad value
    lat, lon = _float(msg, "latitude"), _float(msg, "longitude")
    alt = _float(msg, "altitude")
    if math.isinf(alt) or math.isinf(lat) or math.isinf(lon):
        raise DecodeError("NavSatFix position is infinite")
    cov = _mat(_f(msg, "position_covariance"), 3, "NavSatFix covariance", finite=False)
    if np.isinf(cov).any():
        raise DecodeError("NavSatFix covariance is infinite")
    return r.NavSatFix(header_of(msg), status, _int(st, "service"), lat, lon, alt, cov, cov_type)


def decode_gnss_epoch(msg: Any) -> r.GnssEpoch:
    """``scanloc_msgs/GnssEpoch``: every array one entry per satellite, satellites distinct,
    values finite, sigmas > 0."""
    prn = _numbers(_f(msg, "prn"), "GnssEpoch prn")
    cols = {k: floats(_f(msg, k), what=f"GnssEpoch {k}")
            for k in ("sat_x_m", "sat_y_m", "sat_z_m", "pseudorange_m", "sigma_m")}
    sizes = {k: a.size for k, a in cols.items()}
    if any(n != prn.size for n in sizes.values()):
        raise DecodeError(f"GnssEpoch arrays differ in length: prn {prn.size}, {sizes}")
    if np.unique(prn).size != prn.size:
        raise DecodeError(f"GnssEpoch lists a satellite twice: prn {prn.tolist()}")
    if not np.all(cols["sigma_m"] > 0):
        raise DecodeError(f"GnssEpoch sigma_m must be > 0, got {cols['sigma_m'].tolist()}")
    sats = np.stack([cols["sat_x_m"], cols["sat_y_m"], cols["sat_z_m"]], axis=1)
    return r.GnssEpoch(header_of(msg), prn.astype(np.uint16), sats, cols["pseudorange_m"],
                       cols["sigma_m"])


def decode_laserscan(msg: Any) -> r.LaserScan:
    scalars = ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time",
               "range_min", "range_max")
    vals = [_float(msg, k) for k in scalars]
    for k, v in zip(scalars, vals):
        # range_max = +inf is a scanner without a far limit (pointcloud_to_laserscan's default,
        # 1.8e308, is +inf as float32); every other field must be finite
        if not math.isfinite(v) and not (k == "range_max" and v == math.inf):
            raise DecodeError(f"LaserScan {k} is {v!r}")
    ranges = _numbers(_f(msg, "ranges"), "LaserScan ranges").astype(np.float32)
    intens = _numbers(_f(msg, "intensities"), "LaserScan intensities").astype(np.float32)
    if intens.size not in (0, ranges.size):
        raise DecodeError(f"LaserScan has {ranges.size} ranges but {intens.size} intensities")
    return r.LaserScan(header_of(msg), *(float(v) for v in vals), ranges, intens)


def decode_jointstate(msg: Any) -> r.JointState:
    names = tuple(_seq(msg, "name"))
    if not all(isinstance(n, str) for n in names):
        raise DecodeError("JointState name holds non-strings")
    arrays = [floats(_f(msg, k), what=f"JointState {k}") for k in ("position", "velocity",
                                                                   "effort")]
    for k, a in zip(("position", "velocity", "effort"), arrays):
        if a.size not in (0, len(names)):
            raise DecodeError(f"JointState has {len(names)} names but {a.size} {k} values")
    return r.JointState(header_of(msg), names, *arrays)


def decode_pose(msg: Any) -> r.Pose:
    return r.Pose(header_of(msg), *_pose_parts(_f(msg, "pose"), "PoseStamped"))


def decode_pose_cov(msg: Any) -> r.PoseWithCovariance:
    pwc = _f(msg, "pose")
    pos, quat = _pose_parts(_f(pwc, "pose"), "PoseWithCovariance")
    return r.PoseWithCovariance(header_of(msg), pos, quat,
                                _mat(_f(pwc, "covariance"), 6, "PoseWithCovariance covariance"))


def decode_transform(msg: Any) -> r.Transform:
    tf = _f(msg, "transform")
    return r.Transform(header_of(msg), _str(msg, "child_frame_id"),
                       _vec3(_f(tf, "translation"), "Transform translation"),
                       _quat(_f(tf, "rotation"), "Transform rotation"))


def decode_tf(msg: Any) -> r.TFMessage:
    return r.TFMessage(tuple(decode_transform(t) for t in _seq(msg, "transforms")))


def decode_path(msg: Any) -> r.Path:
    return r.Path(header_of(msg), tuple(decode_pose(p) for p in _seq(msg, "poses")))


def decode_compressed_msg(msg: Any) -> r.CompressedImage | r.DepthImage:
    """A ``CompressedImage``; one of the ``compressedDepth`` transport is decoded into the
    :class:`DepthImage` a raw depth image gives (:mod:`formats.compressed_depth`)."""
    header, fmt = header_of(msg), _str(msg, "format")
    data = bytes(raw_bytes(_f(msg, "data"), "CompressedImage data"))
    if compressed_depth.is_compressed_depth(fmt):
        try:
            return compressed_depth.decode(header, fmt, data)
        except compressed_depth.CompressedDepthError as exc:
            raise DecodeError(str(exc)) from None
    return r.CompressedImage(header, fmt, data)


DECODERS: dict[str, Callable[[Any], object]] = {
    "sensor_msgs/msg/PointCloud2": decode_pointcloud,
    "sensor_msgs/msg/Image": decode_image,
    "sensor_msgs/msg/CompressedImage": decode_compressed_msg,
    "sensor_msgs/msg/CameraInfo": decode_camera_info,
    "nav_msgs/msg/Odometry": decode_odometry,
    "geometry_msgs/msg/TwistStamped": decode_twist,
    "sensor_msgs/msg/Imu": decode_imu,
    "sensor_msgs/msg/NavSatFix": decode_navsatfix,
    "scanloc_msgs/msg/GnssEpoch": decode_gnss_epoch,
    "sensor_msgs/msg/LaserScan": decode_laserscan,
    "sensor_msgs/msg/JointState": decode_jointstate,
    "geometry_msgs/msg/PoseStamped": decode_pose,
    "geometry_msgs/msg/PoseWithCovarianceStamped": decode_pose_cov,
    "geometry_msgs/msg/TransformStamped": decode_transform,
    "tf2_msgs/msg/TFMessage": decode_tf,
    "nav_msgs/msg/Path": decode_path,
}


def decode(msgtype: str, msg: Any) -> object:
    """Decode a backend message object of ``msgtype`` into its record.

    Raises:
        DecodeError: unknown type, a field missing or of the wrong type, inconsistent
            sizes, or invalid (NaN/inf) values. Anything else is a bug in a decoder and
            is not caught here.
    """
    fn = DECODERS.get(normalize_msgtype(msgtype))
    if fn is None:
        raise DecodeError(f"message type {msgtype} is not supported")
    return fn(msg)
