"""``formats.cdr_fast`` against mcap_ros2's decoder: every field of awkward messages equal,
payloads cut short or with flipped counts rejected, other encapsulations and non-standard
definitions left to mcap_ros2, and whole logs read alike with the fast path on and off."""

from __future__ import annotations

import io
import re
import struct
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from formats import cdr_fast
from formats import records as r
from formats.decode import DECODERS, DecodeError
from formats.errors import LogFormatError
from formats.logreader import MCAP_PAYLOAD_ERRORS, open_log
from formats.logwriter import LogWriter, typestore

REPO = Path(__file__).resolve().parents[2]
SCAN, IMU, ODOM = "sensor_msgs/msg/LaserScan", "sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry"
POSE, JOINTS = "geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/JointState"
TYPES = [SCAN, IMU, ODOM, POSE, JOINTS]
NAN, INF = float("nan"), float("inf")
FRAMES = ["", "l", "abc", "abcd", "abcde"]  # every alignment of what follows a string
F32_ODD = [NAN, INF, -INF, -0.0, 0.0, 3.4028234663852886e38, 1e-45, 1.5]  # max, denormal
F32_FIELDS = {"ranges", "intensities"}  # the float32[] fields; every other array is float64


def standard_text(msgtype: str) -> str:
    """The definition the project's writer stores (rosbags' ROS 2 Humble store)."""
    return typestore(False).generate_msgdef(msgtype, ros_version=2)[0]


# --- messages as mcap_ros2's writer takes them ---------------------------------------------------


def _hdr(frame: str, sec: int = 3, nanosec: int = 5) -> dict[str, Any]:
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame}


def _xyz(v: float) -> dict[str, float]:
    return {"x": v, "y": -2 * v, "z": NAN if v > 2 else 0.25}


def _quat(v: float) -> dict[str, float]:
    return {"x": v, "y": 0.0, "z": -0.0, "w": 1.0 - v}


def _scan(frame: str, ranges: list[float], intensities: list[float], **stamp: int) -> dict:
    return {"header": _hdr(frame, **stamp), "angle_min": -1.5, "angle_max": 1.5,
            "angle_increment": 0.1, "time_increment": 1e-5, "scan_time": 0.1,
            "range_min": 0.05, "range_max": 30.0, "ranges": ranges, "intensities": intensities}


def awkward(msgtype: str) -> list[dict[str, Any]]:
    """Messages of ``msgtype`` with empty arrays, NaN/inf, strings of every alignment."""
    rng = np.random.default_rng(7)
    beams = rng.uniform(0, 30, 721).astype(np.float32).tolist()
    if msgtype == SCAN:
        return [
            *(_scan(f, F32_ODD, F32_ODD[::-1] if i % 2 else []) for i, f in enumerate(FRAMES)),
            _scan("", [], []), _scan("laser", [], []), _scan("laser", beams, beams[::-1]),
            _scan("laser", beams, []), _scan("x", [1.0], [2.0], sec=-1, nanosec=999_999_999),
            _scan("laser", [NAN], [], sec=-2**31, nanosec=0)]
    if msgtype == IMU:
        cov = [NAN, INF, -1.0, 0.0, -0.0, 1e-300, 2.5, 3.0, 1e300]
        return [{"header": _hdr(f, sec=-7 * i), "orientation": _quat(0.1 * i),
                 "orientation_covariance": cov[i:] + cov[:i], "angular_velocity": _xyz(i),
                 "angular_velocity_covariance": [float(i)] * 9,
                 "linear_acceleration": _xyz(-i), "linear_acceleration_covariance": cov[::-1]}
                for i, f in enumerate(FRAMES)]
    if msgtype == ODOM:
        return [{"header": _hdr(f, sec=-i), "child_frame_id": c,
                 "pose": {"pose": {"position": _xyz(i + j), "orientation": _quat(0.2)},
                          "covariance": rng.normal(size=36).tolist()},
                 "twist": {"twist": {"linear": _xyz(j), "angular": _xyz(-j)},
                           "covariance": [NAN] * 35 + [INF]}}
                for i, f in enumerate(FRAMES) for j, c in enumerate(FRAMES)]
    if msgtype == POSE:
        return [{"header": _hdr(f, sec=1 - i), "pose": {"position": _xyz(i),
                                                         "orientation": _quat(0.5)}}
                for i, f in enumerate(FRAMES)]
    assert msgtype == JOINTS
    js = lambda names, p, v, e, **kw: {"header": _hdr(**kw), "name": names,  # noqa: E731
                                       "position": p, "velocity": v, "effort": e}
    return [
        js([], [], [], [], frame=""),
        js(["a", "bb", "ccc", "dddd", "eeeee"], [1.0, 2.0, NAN, INF, -INF], [], [], frame="l"),
        # an empty sequence between two others: its elements are not aligned to
        js(["ü", "left_wheel"], [0.5, -0.5], [], [3.0, 4.0], frame="abc", sec=-5),
        js(["x"], [], [1.0], [], frame="abcd"),
        js(["", "y"], [NAN, 0.0], [1.0, 2.0], [5.0, 6.0], frame="abcde"),
    ]


def write_mcap(messages: dict[str, tuple[str, list[dict[str, Any]]]]) -> bytes:
    """An MCAP (mcap_ros2's writer) with topic -> (msgtype, messages)."""
    out = io.BytesIO()
    w = Ros2Writer(out)
    for topic, (msgtype, msgs) in messages.items():
        schema = w.register_msgdef(msgtype, standard_text(msgtype))
        for i, m in enumerate(msgs):
            w.write_message(topic, schema, m, log_time=1_000 + i)
    w.finish()
    return out.getvalue()


def read_mcap(data: bytes) -> list[tuple[Schema, Any, bytes]]:
    return [(s, c, m.data) for s, c, m in make_reader(io.BytesIO(data)).iter_messages()]


def schema_of(msgtype: str, text: str, schema_id: int = 1) -> Schema:
    return Schema(id=schema_id, data=text.encode(), encoding="ros2msg", name=msgtype)


def both(schema: Schema) -> tuple[cdr_fast.CdrDecoder, Any]:
    """The fast decoder and mcap_ros2's of a standard schema."""
    fast = cdr_fast.decoder_for("cdr", schema, DecoderFactory())
    assert fast is not None
    return fast, DecoderFactory().decoder_for("cdr", schema)


# --- comparison ----------------------------------------------------------------------------------


def _bits(v: float) -> bytes:
    return struct.pack("<d", v)


def assert_same_msg(fast: Any, ref: Any, where: str = "msg") -> None:
    """Field by field: the same attributes, ints and strings equal, floats and arrays
    bitwise (NaN included); mcap_ros2's lists come as numpy arrays of the wire dtype."""
    if hasattr(ref, "__slots__"):
        assert tuple(type(fast).__slots__) == tuple(ref.__slots__), where
        for name in ref.__slots__:
            assert_same_msg(getattr(fast, name), getattr(ref, name), f"{where}.{name}")
    elif where.endswith(".name"):  # JointState's string[]
        assert type(fast) is list and fast == ref, where
    elif isinstance(ref, list):
        dtype = np.float32 if where.rsplit(".", 1)[-1] in F32_FIELDS else np.float64
        assert isinstance(fast, np.ndarray) and fast.dtype == dtype, (where, fast)
        assert fast.shape == (len(ref),), where
        assert fast.tobytes() == np.asarray(ref, dtype).tobytes(), where
    else:
        assert type(fast) is type(ref), (where, fast, ref)
        if isinstance(ref, float):
            assert _bits(fast) == _bits(ref), (where, fast, ref)
        else:
            assert fast == ref, (where, fast, ref)


def outcome(msgtype: str, msg: Any) -> object:
    """What ``formats.decode`` makes of a message: its record or its DecodeError text."""
    try:
        return DECODERS[msgtype](msg)
    except DecodeError as err:
        return ("DecodeError", str(err))


# --- every field as mcap_ros2 decodes it ---------------------------------------------------------


@pytest.mark.parametrize("msgtype", TYPES)
def test_awkward_messages_decode_as_mcap_ros2_does(msgtype, kit):
    msgs = awkward(msgtype)
    records = read_mcap(write_mcap({"/t": (msgtype, msgs)}))
    assert len(records) == len(msgs)
    fast, ref = both(records[0][0])
    for i, (_, channel, data) in enumerate(records):
        assert channel.message_encoding == "cdr" and data[:2] == b"\x00\x01"
        got, want = fast(data), ref(data)
        assert type(got).__module__ == "formats.cdr_fast"  # the fast path, not the fallback
        assert_same_msg(got, want, f"#{i}")
        assert_same_msg(fast(memoryview(data)), want, f"#{i} memoryview")
        kit.assert_same(outcome(msgtype, got), outcome(msgtype, want), f"#{i} record")


def _scan_bytes(order: str, kind: int, frame: str, ranges: list[float],
                intensities: list[float], *, sec: int = 3, empty_string_length: int = 1) -> bytes:
    """A LaserScan payload by hand: ``order`` ``<`` or ``>``, ``kind`` the encapsulation id."""
    out = bytearray(struct.pack(">HH", kind, 0))

    def align(n: int) -> None:
        out.extend(b"\0" * (-(len(out) - 4) % n))

    out += struct.pack(order + "iI", sec, 5)
    raw = frame.encode()
    n = len(raw) + 1 if raw else empty_string_length
    out += struct.pack(order + "I", n) + (raw + b"\0")[:n]
    align(4)
    out += struct.pack(order + "7f", -1.5, 1.5, 0.1, 1e-5, 0.1, 0.05, 30.0)
    for values in (ranges, intensities):
        out += struct.pack(f"{order}I{len(values)}f", len(values), *values)
    return bytes(out)


@pytest.mark.parametrize("frame", FRAMES)
def test_hand_written_payload_is_the_writers(frame):
    ranges, intensities = [1.0, NAN, INF, 2.0, 0.5], [1.0, 2.0, 3.0, 4.0, 5.0]
    (_, _, data), = read_mcap(write_mcap({"/scan": (SCAN, [_scan(frame, ranges, intensities)])}))
    assert _scan_bytes("<", 1, frame, ranges, intensities) == data


def test_empty_string_of_length_zero_or_one():
    """Serialisers write "" as length 1 (the NUL) or 0; both are "" for mcap_ros2, and what
    follows is found at its aligned offset either way."""
    fast, ref = both(schema_of(SCAN, standard_text(SCAN)))
    for n in (0, 1):
        data = _scan_bytes("<", 1, "", [1.0, 2.0], [3.0, 4.0], empty_string_length=n)
        assert_same_msg(fast(data), ref(data))
        assert fast(data).header.frame_id == "" and fast(data).ranges.tolist() == [1.0, 2.0]


def test_trailing_bytes_are_ignored():
    fast, ref = both(schema_of(SCAN, standard_text(SCAN)))
    data = _scan_bytes("<", 1, "abc", [1.0], []) + b"\0\0\0\x07junk"
    assert_same_msg(fast(data), ref(data))


def test_stamp_without_a_time_definition_is_mcap_ros2s_uint32():
    """A schema lacking builtin_interfaces/Time gets mcap_ros2's built-in definition (sec
    unsigned); the fast path reads the stamp the same way."""
    text = standard_text(SCAN)
    bare = text[:text.index("=" * 80 + "\nMSG: builtin_interfaces/Time")]
    fast, ref = both(schema_of(SCAN, bare))
    data = _scan_bytes("<", 1, "laser", [1.0], [], sec=-3)
    assert fast(data).header.stamp.sec == ref(data).header.stamp.sec == 2**32 - 3
    assert_same_msg(fast(data), ref(data))
    fast, _ = both(schema_of(SCAN, text))
    assert fast(data).header.stamp.sec == -3


# --- other encapsulations: mcap_ros2's decoder ---------------------------------------------------


@pytest.mark.parametrize("kind,order", [(0x0000, ">"), (0x0002, ">"), (0x0003, "<"),
                                        (0x0007, "<"), (0x0101, "<")],
                         ids=["CDR_BE", "PL_CDR_BE", "PL_CDR_LE", "CDR2_LE", "id-0x0101"])
def test_other_encapsulations_go_to_mcap_ros2(kind, order):
    """Only representation id 0x0001 takes the fast path; anything else is decoded by
    mcap_ros2 (here its plain reading of the bytes, as before), built once, on first need."""
    schema = schema_of(SCAN, standard_text(SCAN))
    factory = DecoderFactory()
    built = []
    real = factory.decoder_for
    factory.decoder_for = lambda *a: built.append(1) or real(*a)
    fast = cdr_fast.decoder_for("cdr", schema, factory)
    assert fast is not None and not built
    ranges = [1.0, NAN, -INF, 2.5]
    le = fast(_scan_bytes("<", 1, "abcde", ranges, ranges))
    other = _scan_bytes(order, kind, "abcde", ranges, ranges)
    for _ in range(2):
        got = fast(other)
        assert not isinstance(got, cdr_fast.LaserScan)  # mcap_ros2's object
        assert_same_msg(le, got)
    assert built == [1]


# --- damaged payloads ----------------------------------------------------------------------------


@pytest.mark.parametrize("msgtype", TYPES)
def test_payload_cut_short_raises_at_every_length(msgtype):
    msgs = ([_scan("laser", [1.0, NAN, 2.0], [4.0, 5.0, 6.0])] if msgtype == SCAN
            else awkward(msgtype)[2:3])
    (schema, _, data), = read_mcap(write_mcap({"/t": (msgtype, msgs)}))
    fast, ref = both(schema)
    for cut in range(len(data)):
        with pytest.raises(MCAP_PAYLOAD_ERRORS):
            ref(data[:cut])
        with pytest.raises(MCAP_PAYLOAD_ERRORS):
            fast(data[:cut])
    fast(data)


def _flip(data: bytes, offset: int, expect: int, value: int = 0xFFFF_FFF0) -> bytes:
    assert struct.unpack_from("<I", data, offset)[0] == expect, "offset of the count"
    return data[:offset] + struct.pack("<I", value) + data[offset + 4:]


@pytest.mark.parametrize("msgtype,offset,expect", [
    (SCAN, 12, 6),  # frame_id length ("laser" + NUL)
    (SCAN, 52, 3),  # len(ranges)
    (SCAN, 68, 3),  # len(intensities)
    (ODOM, 20, 4),  # child_frame_id length ("abc" + NUL)
    (JOINTS, 20, 1),  # len(name)
    (JOINTS, 32, 1),  # len(position)
], ids=["scan-frame", "scan-ranges", "scan-intensities", "odom-child", "joint-names",
        "joint-position"])
def test_flipped_huge_count_fails_without_allocating(msgtype, offset, expect):
    msgs = {SCAN: [_scan("laser", [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])],
            ODOM: [{**awkward(ODOM)[0], "header": _hdr("x"), "child_frame_id": "abc"}],
            JOINTS: [{"header": _hdr("abc"), "name": ["a"], "position": [1.0], "velocity": [],
                      "effort": []}]}[msgtype]
    (schema, _, data), = read_mcap(write_mcap({"/t": (msgtype, msgs)}))
    fast, _ = both(schema)
    fast(data)
    bad = _flip(data, offset, expect)
    tracemalloc.start()
    try:
        with pytest.raises(MCAP_PAYLOAD_ERRORS, match=f"{0xFFFF_FFF0}.* runs past the end"):
            fast(bad)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 100_000


def test_string_not_utf8_raises_like_mcap_ros2():
    fast, ref = both(schema_of(SCAN, standard_text(SCAN)))
    data = _scan_bytes("<", 1, "laser", [1.0], []).replace(b"laser", b"la\xffer")
    for fn in (ref, fast):
        with pytest.raises(UnicodeDecodeError):
            fn(data)


# --- which schemas take the fast path ------------------------------------------------------------

SEP = "=" * 80
# a LaserScan as a ROS 2 recorder stores it: the .msg files with their comments, blank lines,
# an in-package type without its package, a constant, default values
ROS2_SCAN_TEXT = f"""\
# Single scan from a planar laser range-finder

std_msgs/Header header # timestamp in the header is the acquisition time of
                             # the first ray in the scan.
uint8 UNUSED_CONSTANT=3
float32 angle_min            # start angle of the scan [rad]
float32 angle_max            # end angle of the scan [rad]
float32 angle_increment      # angular distance between measurements [rad]

float32 time_increment       # time between measurements [seconds]
float32 scan_time            # time between scans [seconds]
float32 range_min 0.0        # minimum range value [m]
float32 range_max            # maximum range value [m]
float32[] ranges             # range data [m]
float32[] intensities        # intensity data [device-specific units]
{SEP}
MSG: std_msgs/Header
# Standard metadata for higher-level stamped data types.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
{SEP}
MSG: builtin_interfaces/msg/Time
# The seconds component, valid over all int32 values.
int32 sec
uint32 nanosec
"""
ROS2_POSE_TEXT = f"""\
std_msgs/Header header
Pose pose
{SEP}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
{SEP}
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
{SEP}
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
{SEP}
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
{SEP}
MSG: geometry_msgs/Pose2D
float64 x
"""


@pytest.mark.parametrize("msgtype,text", [
    *((t, standard_text(t)) for t in TYPES),
    (SCAN, ROS2_SCAN_TEXT),
    (POSE, ROS2_POSE_TEXT),  # short in-package names, defaults, an unused extra section
], ids=[*(t.rsplit("/", 1)[1] for t in TYPES), "ros2-scan-text", "ros2-pose-text"])
def test_standard_definitions_take_the_fast_path(msgtype, text):
    assert cdr_fast.standard_stamp(msgtype, text) is not None
    schema = schema_of(msgtype, text)
    assert isinstance(cdr_fast.decoder_for("cdr", schema, DecoderFactory()), cdr_fast.CdrDecoder)
    (_, _, data), = read_mcap(write_mcap({"/t": (msgtype, awkward(msgtype)[2:3])}))
    fast, ref = both(schema)
    assert_same_msg(fast(data), ref(data))


def _without_section(text: str, name: str) -> str:
    sections = text.split(SEP + "\n")
    return (SEP + "\n").join(s for s in sections if not s.startswith(f"MSG: {name}\n"))


ALTERED = {
    "extra-field": (SCAN, lambda t: t.replace("float32[] intensities\n",
                                              "float32[] intensities\nfloat32 extra\n", 1)),
    "renamed-field": (SCAN, lambda t: t.replace("float32[] intensities", "float32[] intensity")),
    "retyped-field": (SCAN, lambda t: t.replace("float32[] ranges", "float64[] ranges")),
    "bounded-array": (SCAN, lambda t: t.replace("float32[] ranges", "float32[<=2000] ranges")),
    "fixed-array": (SCAN, lambda t: t.replace("float32[] ranges", "float32[721] ranges")),
    "reordered": (SCAN, lambda t: t.replace("float32 angle_min\nfloat32 angle_max",
                                            "float32 angle_max\nfloat32 angle_min")),
    "header-field": (SCAN, lambda t: t.replace("string frame_id", "string frame")),
    "bounded-string": (SCAN, lambda t: t.replace("string frame_id", "string<=8 frame_id")),
    "time-uint32": (SCAN, lambda t: t.replace("int32 sec", "uint32 sec")),
    "no-header": (SCAN, lambda t: _without_section(t, "std_msgs/Header")),
    "redefined-later": (SCAN, lambda t: t + f"{SEP}\nMSG: sensor_msgs/msg/LaserScan\n"
                                            "std_msgs/Header header\nfloat32[] ranges\n"),
    "header-redefined-later": (SCAN, lambda t: t + f"{SEP}\nMSG: std_msgs/Header\n"
                                                   "builtin_interfaces/Time stamp\n"),
    "imu-quaternion": (IMU, lambda t: t.replace("float64 w", "float32 w")),
    "imu-covariance": (IMU, lambda t: t.replace("float64[9] orientation_covariance",
                                                "float64[] orientation_covariance")),
    "odom-covariance": (ODOM, lambda t: t.replace("float64[36]", "float64[35]", 1)),
    "odom-vector": (ODOM, lambda t: t.replace("MSG: geometry_msgs/Vector3\nfloat64 x",
                                              "MSG: geometry_msgs/Vector3\nfloat32 x")),
    "pose-point": (POSE, lambda t: t.replace("geometry_msgs/Point position",
                                             "geometry_msgs/Vector3 position")),
    "joints-name": (JOINTS, lambda t: t.replace("string[] name", "string[] names")),
    "joints-extra": (JOINTS, lambda t: t.replace("float64[] effort", "float64[] effort\n"
                                                                     "float64[] torque")),
}


@pytest.mark.parametrize("case", ALTERED)
def test_altered_definitions_use_mcap_ros2(case):
    msgtype, alter = ALTERED[case]
    text = alter(standard_text(msgtype))
    assert text != standard_text(msgtype)
    assert cdr_fast.standard_stamp(msgtype, text) is None
    assert cdr_fast.decoder_for("cdr", schema_of(msgtype, text), DecoderFactory()) is None


def test_other_channels_are_not_taken():
    scan = schema_of(SCAN, standard_text(SCAN))
    factory = DecoderFactory()
    assert cdr_fast.decoder_for("ros1", scan, factory) is None
    assert cdr_fast.decoder_for("cdr", None, factory) is None
    idl = Schema(id=1, data=scan.data, encoding="ros2idl", name=SCAN)
    assert cdr_fast.decoder_for("cdr", idl, factory) is None
    fix = "sensor_msgs/msg/NavSatFix"
    assert cdr_fast.decoder_for("cdr", schema_of(fix, standard_text(fix)), factory) is None


@pytest.mark.parametrize("data", [
    standard_text(SCAN).replace("float32 angle_min", "float32 Angle_min").encode(),
    standard_text(SCAN).replace("float32[] ranges", "float32[0] ranges").encode(),
    b"\xff" + standard_text(SCAN).encode(),
], ids=["field-name", "array-size", "not-utf8"])
def test_unparsable_schema_raises_what_mcap_ros2_raises(data):
    schema = Schema(id=1, data=data, encoding="ros2msg", name=SCAN)
    with pytest.raises(Exception) as ref:
        DecoderFactory().decoder_for("cdr", schema)
    with pytest.raises(type(ref.value), match=re.escape(str(ref.value))):
        cdr_fast.decoder_for("cdr", schema, DecoderFactory())


# --- whole logs through formats.logreader --------------------------------------------------------

ROLES = {"scan": "/scan", "imu": "/imu/data", "odom": "/odom", "ground_truth": "/mocap/pose",
         "wheel_encoders": "/wheel_encoders"}


def _project_log(path: Path) -> Path:
    """Every fast type through the project's writer (rosbags' serialiser), awkward values."""
    with LogWriter(path, "mcap") as w:
        for i, f in enumerate(FRAMES * 2):
            t = 1_000_000 + 1_000 * i
            h = r.Header(t, f)
            q = np.array([0.0, 0.6, 0.0, 0.8])
            cov6 = np.arange(36.0).reshape(6, 6) * i
            w.write("/scan", r.LaserScan(h, -1.0, 1.0, 0.5, 0.0, 0.1, 0.05, 30.0,
                                         np.array(F32_ODD[i % 4:], np.float32),
                                         np.zeros(0 if i % 2 else len(F32_ODD[i % 4:]),
                                                  np.float32)))
            w.write("/imu/data", r.Imu(h, q, np.eye(3) * i, np.ones(3), np.eye(3), -np.ones(3),
                                       np.full((3, 3), 0.5)))
            w.write("/odom", r.Odometry(h, FRAMES[-1 - i % 5], np.array([i, 1.0, 2.0]), q, cov6,
                                        np.ones(3) * i, np.zeros(3), cov6.T))
            w.write("/mocap/pose", r.Pose(h, np.array([0.5, i, -1.0]), q))
            names = ("left_wheel", "right_wheel", "ü")[: i % 4]
            w.write("/wheel_encoders", r.JointState(h, names, np.arange(len(names)) * 1.5,
                                                    np.zeros(0), np.ones(len(names) * (i % 2))))
    return path


def _read_all(path: Path, roles: dict[str, str]) -> list:
    with open_log(path) as log:
        return list(log.messages(roles))


@pytest.mark.parametrize("which", ["project-log", "sample-laser-lines"])
def test_log_records_identical_with_fast_path_on_and_off(which, tmp_path, monkeypatch, kit):
    if which == "project-log":
        path, roles = _project_log(tmp_path / "fast.mcap"), ROLES
    else:
        path = REPO / "sample_logs" / "laser-lines.mcap"
        roles = {"scan": "/scan", "odom": "/odom", "ground_truth": "/mocap/pose",
                 "head_joints": "/sensor_head/joint_states"}
    real = cdr_fast.decoder_for
    fast_topics: list[str] = []

    def spy(encoding: str, schema: Schema | None, factory: Any) -> Any:
        fn = real(encoding, schema, factory)
        if fn is not None:
            fast_topics.append(fn.msgtype)
        return fn

    monkeypatch.setattr(cdr_fast, "decoder_for", spy)
    fast = _read_all(path, roles)
    assert len(fast_topics) == len(roles)  # every channel read from its raw bytes
    monkeypatch.setattr(cdr_fast, "decoder_for", lambda *a: None)
    slow = _read_all(path, roles)
    assert len(fast) == len(slow) > len(roles)
    kit.assert_same(tuple(fast), tuple(slow))


def test_payload_error_through_the_reader_names_topic_and_index(tmp_path, monkeypatch):
    """A fast decoder's error on one payload is reported as mcap_ros2's were: a
    LogFormatError with the topic and message index, or a skipped message with skip_bad."""
    path = _project_log(tmp_path / "cut.mcap")
    real = cdr_fast.decoder_for

    def cutting(encoding: str, schema: Schema | None, factory: Any) -> Any:
        fn = real(encoding, schema, factory)
        seen = []

        def cut(data: bytes) -> Any:
            seen.append(1)
            return fn(data[:30] if len(seen) == 3 else data)
        return cut

    monkeypatch.setattr(cdr_fast, "decoder_for", cutting)
    with pytest.raises(LogFormatError, match=re.escape(
            f"{path}: topic /mocap/pose message #2: error: unpack_from requires")):
        _read_all(path, {"ground_truth": "/mocap/pose"})
    with open_log(path, skip_bad=True) as log:
        got = list(log.messages({"ground_truth": "/mocap/pose"}))
        assert [m.index for m in got] == [0, 1, *range(3, 10)]
        assert log.stats["/mocap/pose"].bad == 1
