"""Which exceptions mean bad data and which mean a bug.

The container libraries' errors on damaged bytes become :class:`LogFormatError`
(the container cannot be read on: "region"; one message cannot be deserialised:
its topic and index). Our decoders raise :class:`DecodeError` for bad values and
nothing else: any other exception from them is a bug and must propagate as it is,
with and without ``skip_bad``, never be reported as a corrupt log.
"""

from __future__ import annotations

import random
import re
import struct

import numpy as np
import pytest

from formats import decode as decode_mod
from formats import records as r
from formats.decode import DECODERS
from formats.errors import LogFormatError, UsageError
from formats.logreader import open_log
from formats.logwriter import LogWriter

POSE = "geometry_msgs/msg/PoseStamped"
Q = np.array([0.0, 0.0, 0.0, 1.0])

# (fmt, LogWriter kwargs, name): the four containers, with their default compression
CONTAINERS = [
    pytest.param("mcap", {}, "log.mcap", id="mcap"),
    pytest.param("ros1", {}, "log.bag", id="ros1"),
    pytest.param("ros2", {"ros2_storage": "mcap"}, "bag2", id="ros2-mcap"),
    pytest.param("ros2", {"ros2_storage": "sqlite3"}, "bag2", id="ros2-sqlite3"),
]


def _pose(t_ns: int, x: float = 1.0) -> r.Pose:
    return r.Pose(r.Header(t_ns, "world"), np.array([x, 0.0, 0.0]), Q)


def _poses(path, fmt, n=4, **kw):
    with LogWriter(path, fmt, **kw) as w:
        for i in range(n):
            w.write("/mocap/pose", _pose(1_000 + i, float(i)))
    return path


def _storage(p):
    """The file holding a log's messages (the log itself, or a ROS 2 bag's storage file)."""
    return p if p.is_file() else next(f for f in p.iterdir() if f.suffix in (".mcap", ".db3"))


def _read(path, **kw):
    with open_log(path, **kw) as log:
        return list(log.messages({"ground_truth": "/mocap/pose"})), log


# --- a bug in a decoder is a bug --------------------------------------------------------------


class DecoderBug(Exception):
    """Stands for any exception class a decoder bug might raise."""


@pytest.mark.parametrize("exc", [AttributeError, TypeError, KeyError, ValueError, DecoderBug])
@pytest.mark.parametrize("skip_bad", [False, True])
@pytest.mark.parametrize("fmt,kw,name", CONTAINERS)
def test_decoder_bug_propagates(tmp_path, monkeypatch, fmt, kw, name, exc, skip_bad):
    p = _poses(tmp_path / name, fmt, **kw)
    calls = []

    def buggy(msg):
        calls.append(msg)
        if len(calls) == 2:
            raise exc("bug in the decoder")
        return decode_mod.decode_pose(msg)

    monkeypatch.setitem(DECODERS, POSE, buggy)
    with open_log(p, skip_bad=skip_bad) as log, pytest.raises(exc, match="bug in the decoder"):
        list(log.messages({"ground_truth": "/mocap/pose"}))
    assert len(calls) == 2


@pytest.mark.parametrize("fmt,kw,name", CONTAINERS)
def test_decoder_bug_propagates_from_peek(tmp_path, monkeypatch, fmt, kw, name):
    p = _poses(tmp_path / name, fmt, **kw)

    def buggy(msg):
        return msg.no_such_attribute  # AttributeError, as a typo would raise

    monkeypatch.setitem(DECODERS, POSE, buggy)
    with open_log(p, skip_bad=True) as log, pytest.raises(AttributeError):
        log.peek("/mocap/pose")


# --- a library error on one message's bytes is a per-message data error -----------------------


# (fmt, kw, name, bytes of the frame_id string "world" as the container serialises it)
PAYLOAD_CORRUPTIBLE = [
    pytest.param("ros1", {"compression": False}, "p.bag", b"\x05\x00\x00\x00world", id="ros1"),
    pytest.param("ros2", {"ros2_storage": "sqlite3"}, "p2", b"\x06\x00\x00\x00world\x00",
                 id="ros2-sqlite3"),
    pytest.param("ros2", {"ros2_storage": "mcap", "compression": False}, "p2",
                 b"\x06\x00\x00\x00world\x00", id="ros2-mcap"),
]


@pytest.mark.parametrize("fmt,kw,name,frame", PAYLOAD_CORRUPTIBLE)
def test_undeserialisable_message_names_topic_and_index(tmp_path, fmt, kw, name, frame):
    p = _poses(tmp_path / name, fmt, **kw)
    f = _storage(p)
    data = f.read_bytes()
    hits = [m.start() for m in re.finditer(re.escape(frame), data)]
    assert len(hits) == 4  # one per message (sqlite3 rows are not in log order)
    # message #2 has position x = 2.0, just after its frame_id (and CDR padding)
    (at,) = [h for h in hits if struct.pack("<d", 2.0) in data[h + len(frame):h + 32]]
    data = data[:at] + b"\xff\xff\x00\x00" + data[at + 4:]  # its string length: 65535
    f.write_bytes(data)
    with pytest.raises(LogFormatError, match=re.escape(
            f"{p}: topic /mocap/pose message #2: AnyReaderError: ")) as exc:
        _read(p)
    assert exc.value.topic == "/mocap/pose" and exc.value.index == 2
    got, log = _read(p, skip_bad=True)
    assert [m.index for m in got] == [0, 1, 3]
    assert log.stats["/mocap/pose"].as_dict() == {"read": 4, "used": 3, "duplicates": 0,
                                                  "out_of_order": 0, "bad": 1, "zero_stamp": 0, "gps_time": 0}
    assert log.read_error is None


def test_mcap_payload_error_names_topic_and_index(tmp_path, monkeypatch):
    """The MCAP decoders' errors on one message's bytes likewise. MCAP chunks carry CRCs,
    so damaged payload bytes are caught as a damaged chunk; here the third payload is cut
    short on its way to the real mcap_ros2 decoder instead."""
    from mcap_ros2.decoder import DecoderFactory

    p = _poses(tmp_path / "p.mcap", "mcap")
    real = DecoderFactory.decoder_for
    calls = []

    def decoder_for(self, encoding, schema):
        fn = real(self, encoding, schema)

        def cut(data):
            calls.append(1)
            return fn(data[:30] if len(calls) % 4 == 3 else data)
        return cut

    monkeypatch.setattr(DecoderFactory, "decoder_for", decoder_for)
    # PoseStamped would take the raw-bytes path (formats.cdr_fast, whose own payload errors are
    # tested beside it); this test is about mcap_ros2's
    import formats.cdr_fast

    monkeypatch.setattr(formats.cdr_fast, "decoder_for", lambda *a: None)
    with pytest.raises(LogFormatError, match=re.escape(
            f"{p}: topic /mocap/pose message #2: error: unpack_from requires")):  # struct.error
        _read(p)
    calls.clear()
    got, log = _read(p, skip_bad=True)
    assert [m.index for m in got] == [0, 1, 3] and log.stats["/mocap/pose"].bad == 1


def test_mcap_unusable_schema_is_bad_data_for_its_messages(tmp_path):
    """A damaged schema (here: an invalid field name) makes every message of its channel
    undecodable; other channels read on."""
    p = tmp_path / "s.mcap"
    with LogWriter(p, "mcap") as w:
        for i in range(3):
            w.write("/mocap/pose", _pose(1_000 + i))
            w.write("/gps", r.NavSatFix(r.Header(1_000 + i, "gps"), 0, 1, 45.0, 7.0, 1.0,
                                        np.eye(3), 2))
    data = p.read_bytes()
    assert data.count(b"float64 altitude") >= 1
    p.write_bytes(data.replace(b"float64 altitude", b"float64 Altitude"))  # same length
    with open_log(p) as log:
        with pytest.raises(LogFormatError, match=r"topic /gps message #0: unusable schema "
                                                 r"'sensor_msgs/msg/NavSatFix': NameError: "):
            list(log.messages({"gps": "/gps"}))
        assert log.peek("/gps") is None
    with open_log(p, skip_bad=True) as log:
        got = list(log.messages({"gps": "/gps", "ground_truth": "/mocap/pose"}))
        assert [m.topic for m in got] == ["/mocap/pose"] * 3
        assert log.stats["/gps"].bad == 3 and log.stats["/mocap/pose"].used == 3


# --- odd but deserialisable messages are DecodeErrors, not crashes ----------------------------


@pytest.mark.parametrize("old,new,topic,message", [
    # a damaged MCAP schema turns a field's type into another of the same length; the
    # payload still deserialises, into values of the wrong type (before the decoders
    # checked types, these raised AttributeError, TypeError, ValueError, or, for a huge
    # integer where bytes belong, MemoryError / OverflowError)
    (b"uint8[] data", b"float64 data", "/pts", "PointCloud2 data is float, expected bytes"),
    (b"uint8[] data", b"uint64  data", "/img", "Image data is int, expected bytes"),
    (b"float64 w\n", b"int8[]  w\n", "/pose", "field 'w' is list, expected a number"),
    (b"string frame_id", b"uint64 frame_id", "/tf", "field 'frame_id' is int, expected a string"),
    (b"string encoding", b"uint32 encoding", "/img", "field 'encoding' is int, expected a string"),
    (b"float64[9] position_covariance", b"float64    position_covariance", "/fix",
     "NavSatFix covariance is float, expected numbers"),
    (b"uint32 nanosec", b"uint32 nanosex", "/fix",
     "stamp is Time, expected a time (sec/nanosec or secs/nsecs)"),
    (b"string[] name", b"uint8    name", "/joints", "field 'name' is int, expected a sequence"),
])
def test_mistyped_fields_are_decode_errors(tmp_path, old, new, topic, message):
    assert len(old) == len(new)
    p = _fuzz_log(tmp_path / "t.mcap", "mcap", {})
    data = p.read_bytes()
    assert old in data
    p.write_bytes(data.replace(old, new))
    with open_log(p) as log, pytest.raises(LogFormatError, match=re.escape(
            f"topic {topic} message #0: {message}")):
        list(log.messages({"x": topic}))
    with open_log(p, skip_bad=True) as log:
        assert list(log.messages({"x": topic})) == []
        assert log.stats[topic].bad == 3


# --- fuzz: damaged bytes give LogFormatError (or UsageError), never anything else -------------

SWAPS = [  # same-length type names: a damaged schema that still parses
    [b"float64", b"uint8[]", b"string ", b"int64[]", b"float32", b"bool[] "],
    [b"uint32", b"string", b"int8[]", b"uint8 ", b"int64 "],
]
FUZZ_CASES_PER_CONTAINER = 50


def _fuzz_log(path, fmt, kw):
    rng = np.random.default_rng(3)
    with LogWriter(path, fmt, **kw) as w:
        for i in range(3):
            t = 1_000_000 + 1_000 * i
            h = r.Header(t, "base")
            tf = r.Transform(r.Header(t, "world"), "cam", rng.normal(size=3), Q)
            w.write("/pose", r.Pose(r.Header(t, "world"), rng.normal(size=3), Q))
            w.write("/pts", r.PointCloud(h, 1, 3, {k: rng.normal(size=3).astype(np.float32)
                                                  for k in "xyz"}, True))
            w.write("/img", r.Image(h, "rgb8", rng.integers(0, 255, (2, 3, 3), dtype=np.uint8)))
            w.write("/joints", r.JointState(h, ("a", "b"), rng.normal(size=2), np.zeros(0),
                                            np.zeros(0)))
            w.write("/tf", r.TFMessage((tf,)))
            w.write("/fix", r.NavSatFix(h, 0, 1, 45.5, 7.25, 100.0, np.eye(3), 2))
    return path


def _mutate(data: bytes, rnd: random.Random) -> bytes:
    kind = rnd.choice(["truncate", "flip", "scramble", "swap"])
    b = bytearray(data)
    if kind == "swap":
        group = rnd.choice(SWAPS)
        hits = [(m.start(), tok) for tok in group for m in re.finditer(re.escape(tok), data)]
        if hits:
            off, tok = rnd.choice(hits)
            b[off:off + len(tok)] = rnd.choice([t for t in group if t != tok])
            return bytes(b)
        kind = "flip"
    if kind == "truncate":
        return data[:rnd.randrange(len(data))]
    off = rnd.randrange(len(data))
    if kind == "flip":
        b[off] ^= 1 << rnd.randrange(8)
    else:
        for i in range(off, min(len(b), off + rnd.randint(2, 16))):
            b[i] = rnd.randrange(256)
    return bytes(b)


def _check_case(path, skip_bad: bool) -> str:
    """Read everything; return the outcome. Only LogFormatError / UsageError may escape."""
    try:
        log = open_log(path, skip_bad=skip_bad)
    except (LogFormatError, UsageError) as err:
        return f"open: {type(err).__name__}"
    with log:
        try:
            topics = log.topics
        except LogFormatError:
            return "topics: LogFormatError"
        roles = {t.name: t.name for t in topics if t.msgtype in DECODERS}
        try:
            for t in roles:
                log.peek(t)  # never raises: None when unreadable / undecodable
            got = list(log.messages(roles))
        except LogFormatError:
            assert not skip_bad, "skip_bad: a damaged message or region must not raise"
            return "messages: LogFormatError"
        for topic, st in log.stats.items():
            # every message taken from the container ends up in exactly one of these
            assert st.read == st.used + st.bad + st.duplicates + st.out_of_order, (topic, st)
            assert st.used == sum(m.topic == topic for m in got), (topic, st)
        return "read" if log.read_error is None else "read up to damage"


@pytest.mark.parametrize("fmt,kw,name", CONTAINERS)
def test_fuzz_damaged_bytes_are_data_errors(tmp_path, fmt, kw, name):
    path = _fuzz_log(tmp_path / name, fmt, kw)
    storage = _storage(path)
    original = storage.read_bytes()
    rnd = random.Random(f"scanloc-{fmt}-{kw}")
    outcomes: dict[str, int] = {}
    for case in range(FUZZ_CASES_PER_CONTAINER):
        storage.write_bytes(_mutate(original, rnd))
        for skip_bad in (False, True):
            try:
                got = _check_case(path, skip_bad)
            except BaseException as err:
                err.add_note(f"fuzz case {case}, skip_bad={skip_bad}")
                raise
            outcomes[got] = outcomes.get(got, 0) + 1
    assert sum(outcomes.values()) == 2 * FUZZ_CASES_PER_CONTAINER
    assert len(outcomes) > 2, outcomes  # the campaign did damage something


def test_a_fault_delivers_what_was_read_before_it(tmp_path):
    """A bad message after 0.5 s of good ones: the reorder window (1 s) still holds those when the
    fault is read; they are delivered before the error, not lost with it."""
    from formats import records as r
    from formats.encode import encode_record
    from formats.errors import LogFormatError
    from formats.logreader import open_log
    from formats.logwriter import LogWriter

    path = tmp_path / "t.mcap"
    with LogWriter(path, "mcap") as w:
        for i in range(60):
            t_ns = 1_000_000_000 + i * 10_000_000  # 100 Hz
            pose = r.Pose(r.Header(t_ns, "world"), np.zeros(3), np.array([0, 0, 0, 1.0]))
            if i == 50:  # a negative header stamp (int32 seconds): a bad value
                msgtype, fields = encode_record(pose)
                fields["header"]["stamp"]["sec"] = -3
                w.write_fields("/mocap/pose", msgtype, fields, t_ns)
            else:
                w.write("/mocap/pose", pose, t_ns)
    got = []
    with open_log(path) as log, pytest.raises(LogFormatError, match=r"message #50: negative header"):
        for m in log.messages({"ground_truth": "/mocap/pose"}):
            got.append(m.index)
    assert got == list(range(50))
    with open_log(path, skip_bad=True) as log:
        got = [m.index for m in log.messages({"ground_truth": "/mocap/pose"})]
        assert got == [i for i in range(60) if i != 50] and log.stats["/mocap/pose"].bad == 1
