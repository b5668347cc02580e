"""Decode the hot ROS 2 message types of plain MCAP logs straight from their CDR bytes.

``mcap_ros2``'s dynamic decoder reads arrays element by element in Python: a 721-beam
``sensor_msgs/msg/LaserScan`` costs close to a millisecond. For ``LaserScan``, ``Imu``,
``Odometry``, ``PoseStamped`` and ``JointState`` this module reads the payload with
``struct`` and ``numpy.frombuffer`` instead, into objects with the attributes the
``mcap_ros2`` decoder gives (``msg.header.stamp.sec``, ``msg.pose.pose.position.x`` ...),
so :mod:`formats.decode` handles both alike. Numeric arrays are read-only numpy views of
the payload (little-endian dtype) where ``mcap_ros2`` gives lists; ``string[]`` is a list.

When it applies (:func:`decoder_for`): message encoding ``cdr``, schema encoding
``ros2msg``, one of the five names, and the schema's definitions of that type and of every
type it uses have exactly the standard ROS 2 (Humble / Jazzy) fields, types and names in
order (comments, constants and default values do not count). The schema is read with
``mcap_ros2``'s own splitting and parser, so the check sees what its decoder would use; any
other definition under the same name is decoded by ``mcap_ros2``. So is a payload whose
encapsulation is not plain little-endian CDR (``0x0001``): big-endian, parameter lists, XCDR2.

Matching ``mcap_ros2`` exactly:

- ``builtin_interfaces/Time``: ``int32 sec`` as defined; a schema without its definition
  gets ``mcap_ros2``'s built-in one, where ``sec`` is a ``uint32``;
- strings: ``uint32`` length counting the NUL, which is skipped unchecked; lengths 0 and 1
  both give ``""``; the bytes must be UTF-8;
- alignment counts from the end of the 4-byte encapsulation header; an empty sequence's
  elements are not aligned to (nothing is read);
- bytes after the last field are ignored.

A payload cut short, a length pointing past its end or a string that is not UTF-8 raises
``struct.error``, ``ValueError`` or ``UnicodeDecodeError``, which the reader reports as an
undecodable message; nothing is read past the buffer and a huge count fails before anything
is allocated.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.records import Schema

# the splitting into ``MSG:`` sections mcap_ros2's decoder uses (its rosidl parser included);
# private, so the check cannot drift from the decoder it stands in for. A release without it
# turns the fast path off (every channel then goes to mcap_ros2), it does not break reading.
try:
    from mcap_ros2._dynamic import _for_each_msgdef
except ImportError:  # pragma: no cover - depends on the installed mcap_ros2
    _for_each_msgdef = None

from formats.decode import normalize_msgtype

Payload = bytes | memoryview  # a message's data
CDR_LE = b"\x00\x01"  # encapsulation: representation id of plain little-endian CDR
_F4 = np.dtype("<f4")
_F8 = np.dtype("<f8")
_U32 = struct.Struct("<I")
_STAMP_SIGNED = struct.Struct("<iII")  # sec, nanosec, frame_id length
_STAMP_UNSIGNED = struct.Struct("<III")  # mcap_ros2's built-in Time: uint32 sec
_SCAN = struct.Struct("<7f")  # angle_min ... range_max
_D3 = struct.Struct("<3d")
_D4 = struct.Struct("<4d")
_D6 = struct.Struct("<6d")
_D7 = struct.Struct("<7d")

TIME = "builtin_interfaces/Time"
# the standard ROS 2 definitions ("type name" per field, in order), by mcap_ros2's lookup key
STANDARD: dict[str, tuple[str, ...]] = {
    TIME: ("int32 sec", "uint32 nanosec"),
    "std_msgs/Header": ("builtin_interfaces/Time stamp", "string frame_id"),
    "geometry_msgs/Point": ("float64 x", "float64 y", "float64 z"),
    "geometry_msgs/Vector3": ("float64 x", "float64 y", "float64 z"),
    "geometry_msgs/Quaternion": ("float64 x", "float64 y", "float64 z", "float64 w"),
    "geometry_msgs/Pose": ("geometry_msgs/Point position",
                           "geometry_msgs/Quaternion orientation"),
    "geometry_msgs/PoseWithCovariance": ("geometry_msgs/Pose pose", "float64[36] covariance"),
    "geometry_msgs/Twist": ("geometry_msgs/Vector3 linear", "geometry_msgs/Vector3 angular"),
    "geometry_msgs/TwistWithCovariance": ("geometry_msgs/Twist twist",
                                          "float64[36] covariance"),
    "geometry_msgs/PoseStamped": ("std_msgs/Header header", "geometry_msgs/Pose pose"),
    "nav_msgs/Odometry": ("std_msgs/Header header", "string child_frame_id",
                          "geometry_msgs/PoseWithCovariance pose",
                          "geometry_msgs/TwistWithCovariance twist"),
    "sensor_msgs/Imu": (
        "std_msgs/Header header", "geometry_msgs/Quaternion orientation",
        "float64[9] orientation_covariance", "geometry_msgs/Vector3 angular_velocity",
        "float64[9] angular_velocity_covariance", "geometry_msgs/Vector3 linear_acceleration",
        "float64[9] linear_acceleration_covariance"),
    "sensor_msgs/JointState": ("std_msgs/Header header", "string[] name", "float64[] position",
                               "float64[] velocity", "float64[] effort"),
    "sensor_msgs/LaserScan": (
        "std_msgs/Header header", "float32 angle_min", "float32 angle_max",
        "float32 angle_increment", "float32 time_increment", "float32 scan_time",
        "float32 range_min", "float32 range_max", "float32[] ranges", "float32[] intensities"),
}


# --- the decoded objects: mcap_ros2's attribute names --------------------------------------------


@dataclass(slots=True, eq=False)
class Time:
    sec: int
    nanosec: int


@dataclass(slots=True, eq=False)
class Header:
    stamp: Time
    frame_id: str


@dataclass(slots=True, eq=False)
class Point:
    x: float
    y: float
    z: float


@dataclass(slots=True, eq=False)
class Vector3:
    x: float
    y: float
    z: float


@dataclass(slots=True, eq=False)
class Quaternion:
    x: float
    y: float
    z: float
    w: float


@dataclass(slots=True, eq=False)
class Pose:
    position: Point
    orientation: Quaternion


@dataclass(slots=True, eq=False)
class PoseWithCovariance:
    pose: Pose
    covariance: np.ndarray  # (36,) float64


@dataclass(slots=True, eq=False)
class Twist:
    linear: Vector3
    angular: Vector3


@dataclass(slots=True, eq=False)
class TwistWithCovariance:
    twist: Twist
    covariance: np.ndarray  # (36,) float64


@dataclass(slots=True, eq=False)
class PoseStamped:
    header: Header
    pose: Pose


@dataclass(slots=True, eq=False)
class Odometry:
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass(slots=True, eq=False)
class Imu:
    header: Header
    orientation: Quaternion
    orientation_covariance: np.ndarray  # (9,) float64
    angular_velocity: Vector3
    angular_velocity_covariance: np.ndarray
    linear_acceleration: Vector3
    linear_acceleration_covariance: np.ndarray


@dataclass(slots=True, eq=False)
class JointState:
    header: Header
    name: list[str]
    position: np.ndarray  # float64
    velocity: np.ndarray
    effort: np.ndarray


@dataclass(slots=True, eq=False)
class LaserScan:
    header: Header
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: np.ndarray  # float32
    intensities: np.ndarray


# --- reading -------------------------------------------------------------------------------------
# Offsets count from the payload's start, alignment from the end of its 4-byte encapsulation
# header; a reader of a field returns its value and the offset after it.


def _past_end(data: Payload, what: str, pos: int, size: int) -> ValueError:
    return ValueError(f"CDR {what} of {size} bytes at offset {pos} runs past the end of the "
                      f"{len(data)}-byte payload")


def _string(data: Payload, pos: int, n: int) -> tuple[str, int]:
    """The string whose length field ``n`` (NUL included) was read just before ``pos``."""
    end = pos + n
    if end > len(data):
        raise _past_end(data, "string", pos, n)
    return (str(data[pos:end - 1], "utf-8") if n > 1 else ""), end


def _floats(data: Payload, pos: int, dtype: np.dtype) -> tuple[np.ndarray, int]:
    """A ``float32[]`` / ``float64[]`` sequence whose count is at ``pos`` (once aligned)."""
    pos += (4 - pos) & 3
    (n,) = _U32.unpack_from(data, pos)
    pos += 4
    if n and dtype.itemsize == 8:
        pos += (4 - pos) & 7
    end = pos + n * dtype.itemsize
    if end > len(data):
        raise _past_end(data, f"{n}-element array", pos, n * dtype.itemsize)
    return np.frombuffer(data, dtype, n, pos), end


def _header(data: Payload, stamp: struct.Struct) -> tuple[Header, int]:
    sec, nanosec, n = stamp.unpack_from(data, 4)
    frame_id, pos = _string(data, 16, n)
    return Header(Time(sec, nanosec), frame_id), pos


def _pose(data: Payload, pos: int) -> Pose:
    px, py, pz, qx, qy, qz, qw = _D7.unpack_from(data, pos)
    return Pose(Point(px, py, pz), Quaternion(qx, qy, qz, qw))


def _covariance(data: Payload, pos: int, n: int) -> np.ndarray:
    """A ``float64[n]`` (no count) at the 8-aligned ``pos``."""
    if pos + 8 * n > len(data):
        raise _past_end(data, f"float64[{n}]", pos, 8 * n)
    return np.frombuffer(data, _F8, n, pos)


def decode_laserscan(data: Payload, stamp: struct.Struct) -> LaserScan:
    header, pos = _header(data, stamp)
    pos += (4 - pos) & 3
    limits = _SCAN.unpack_from(data, pos)
    ranges, pos = _floats(data, pos + 28, _F4)
    intensities, _ = _floats(data, pos, _F4)
    return LaserScan(header, *limits, ranges, intensities)


def decode_imu(data: Payload, stamp: struct.Struct) -> Imu:
    header, pos = _header(data, stamp)
    pos += (4 - pos) & 7
    # orientation, its covariance, angular velocity, ..., all float64 without padding
    return Imu(header, Quaternion(*_D4.unpack_from(data, pos)), _covariance(data, pos + 32, 9),
               Vector3(*_D3.unpack_from(data, pos + 104)), _covariance(data, pos + 128, 9),
               Vector3(*_D3.unpack_from(data, pos + 200)), _covariance(data, pos + 224, 9))


def decode_odometry(data: Payload, stamp: struct.Struct) -> Odometry:
    header, pos = _header(data, stamp)
    pos += (4 - pos) & 3
    (n,) = _U32.unpack_from(data, pos)
    child_frame_id, pos = _string(data, pos + 4, n)
    pos += (4 - pos) & 7
    pose = PoseWithCovariance(_pose(data, pos), _covariance(data, pos + 56, 36))
    lx, ly, lz, ax, ay, az = _D6.unpack_from(data, pos + 344)
    twist = TwistWithCovariance(Twist(Vector3(lx, ly, lz), Vector3(ax, ay, az)),
                                _covariance(data, pos + 392, 36))
    return Odometry(header, child_frame_id, pose, twist)


def decode_pose_stamped(data: Payload, stamp: struct.Struct) -> PoseStamped:
    header, pos = _header(data, stamp)
    return PoseStamped(header, _pose(data, pos + ((4 - pos) & 7)))


def decode_jointstate(data: Payload, stamp: struct.Struct) -> JointState:
    header, pos = _header(data, stamp)
    pos += (4 - pos) & 3
    (count,) = _U32.unpack_from(data, pos)
    pos += 4
    if 4 * count > len(data) - pos:  # each name takes 4 bytes at least: a flipped count
        raise _past_end(data, f"{count}-string sequence", pos, 4 * count)
    names = []
    for _ in range(count):
        pos += (4 - pos) & 3
        (n,) = _U32.unpack_from(data, pos)
        name, pos = _string(data, pos + 4, n)
        names.append(name)
    position, pos = _floats(data, pos, _F8)
    velocity, pos = _floats(data, pos, _F8)
    effort, _ = _floats(data, pos, _F8)
    return JointState(header, names, position, velocity, effort)


FAST: dict[str, Callable[[Payload, struct.Struct], Any]] = {
    "sensor_msgs/msg/LaserScan": decode_laserscan,
    "sensor_msgs/msg/Imu": decode_imu,
    "nav_msgs/msg/Odometry": decode_odometry,
    "geometry_msgs/msg/PoseStamped": decode_pose_stamped,
    "sensor_msgs/msg/JointState": decode_jointstate,
}


# --- the schema check and the channel decoder ----------------------------------------------------


def standard_stamp(schema_name: str, schema_text: str) -> struct.Struct | None:
    """How the header stamp of ``schema_name`` is laid out, when the schema defines that type
    and every type it uses with exactly the standard fields (:data:`STANDARD`); else None.

    Raises:
        what mcap_ros2's decoder factory raises for a schema it cannot parse (the same parser
        runs on the same text).
    """
    specs: dict[str, Any] = {}

    def keep(name: str, short_name: str, spec: Any) -> None:  # mcap_ros2 keeps both names
        specs[name] = specs[short_name] = spec

    _for_each_msgdef(schema_name, schema_text, keep)
    stamp = _STAMP_SIGNED
    pkg, *_, name = schema_name.split("/")  # mcap_ros2's short name: pkg/Name
    todo = [(f"{pkg}/{name}", specs.get(schema_name))]
    seen: set[str] = set()
    while todo:
        key, spec = todo.pop()
        if key in seen:
            continue
        seen.add(key)
        if key == TIME and spec is None:  # not in the schema: mcap_ros2 has its own
            stamp = _STAMP_UNSIGNED
            continue
        if spec is None or tuple(f"{f.type} {f.name}" for f in spec.fields) != STANDARD[key]:
            return None
        for f in spec.fields:
            if not f.type.is_primitive_type():  # as mcap_ros2 looks a nested type up
                nested = f"{f.type.pkg_name}/{f.type.type}"
                todo.append((nested, specs.get(nested)))
    return stamp


class CdrDecoder:
    """One channel's decoder: plain little-endian CDR from the raw bytes, any other
    encapsulation through mcap_ros2's decoder, built on first need."""

    __slots__ = ("msgtype", "_fast", "_stamp", "_make_slow", "_slow")

    def __init__(self, msgtype: str, stamp: struct.Struct,
                 make_slow: Callable[[], Callable[[bytes], Any]]) -> None:
        self.msgtype = msgtype
        self._fast = FAST[msgtype]
        self._stamp = stamp
        self._make_slow = make_slow
        self._slow: Callable[[bytes], Any] | None = None

    def __call__(self, data: Payload) -> Any:
        if data[:2] == CDR_LE:
            return self._fast(data, self._stamp)
        if self._slow is None:
            self._slow = self._make_slow()
        return self._slow(data)


def decoder_for(message_encoding: str, schema: Schema | None,
                ros2_factory: DecoderFactory) -> CdrDecoder | None:
    """The fast decoder of a channel, or None when its type or definition is not one this
    module reads (mcap_ros2's decoder is then the one to use).

    ``ros2_factory``: mcap_ros2's ``DecoderFactory``, for the payloads not in plain
    little-endian CDR.

    Raises:
        what ``ros2_factory.decoder_for`` raises for a schema of one of the five types that
        cannot be parsed (not UTF-8, an invalid field): the same parser runs.
    """
    if (_for_each_msgdef is None or message_encoding != "cdr" or schema is None
            or schema.encoding != "ros2msg" or normalize_msgtype(schema.name) not in FAST):
        return None
    stamp = standard_stamp(schema.name, schema.data.decode())
    if stamp is None:
        return None

    def slow() -> Callable[[bytes], Any]:
        fn = ros2_factory.decoder_for(message_encoding, schema)
        assert fn is not None, "mcap_ros2 decodes every cdr / ros2msg channel"
        return fn

    return CdrDecoder(normalize_msgtype(schema.name), stamp, slow)


__all__ = ["CdrDecoder", "decoder_for", "standard_stamp"]
