"""Open any supported log and stream its messages in time order as typed records.

Containers: ROS 1 ``.bag`` and ROS 2 bag folders (sqlite3 or MCAP storage) via
``rosbags.highlevel.AnyReader``; plain ``.mcap`` files via ``mcap.reader`` with
the ``mcap_ros1`` / ``mcap_ros2`` decoder factories (the hot ROS 2 types from their raw
bytes, :mod:`formats.cdr_fast`). The format is detected by content (magic bytes,
``metadata.yaml``), not by suffix.

Errors: a damaged container raises :class:`LogFormatError` ("unreadable ... region"
where reading cannot go on; with the topic and index when one message's bytes cannot
be deserialised or its values are invalid). Only the exceptions the libraries were
seen to raise for damaged bytes are caught, and only around the library calls (see
``MCAP_READ_ERRORS`` and its siblings); anything else, in particular any exception
from our decoders other than ``DecodeError``, is a bug and propagates.

Example::

    with open_log(path) as log:
        roles = log.resolve_roles(["depth_points", "odom"], optional=["ground_truth"])
        for m in log.messages(roles):
            ...                       # m.role, m.topic, m.index, m.t_ns, m.record
        counts = {t: s.as_dict() for t, s in log.stats.items()}
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import importlib
import itertools
import logging
import os
import sqlite3
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import yaml
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import MessageIndex
from mcap.stream_reader import CRCValidationError
from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Bag1ReaderError
from rosbags.rosbag2 import ReaderError as Bag2ReaderError

from formats import cdr_fast, mcap_chunks
from formats.decode import DECODERS, DecodeError, decode, normalize_msgtype
from formats.errors import LogFormatError, UsageError
from formats.records import TFMessage

log = logging.getLogger(__name__)
BAD_WARNINGS_PER_TOPIC = 5  # --skip-bad: skipped messages logged per topic; all are counted

LogFormat = Literal["mcap", "ros1", "ros2"]
MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"


def _classes(*names: str) -> tuple[type[BaseException], ...]:
    """Exception classes by dotted name, skipping those the installed libraries lack.

    For classes of optional bindings and of the libraries' vendored modules: should a
    release move one, what it raises surfaces as a bug (exit 1), never as bad data.
    """
    found: list[type[BaseException]] = []
    for name in names:
        module, _, attr = name.rpartition(".")
        try:
            found.append(getattr(importlib.import_module(module), attr))
        except (ImportError, AttributeError):
            continue
    return tuple(found)


# What the libraries raise for a damaged log, measured by truncating and flipping bytes of
# logs in every container we read (MCAP with zstd / lz4 / no compression, with and without
# CRCs, ros1 and cdr encodings; ROS 1 bags with lz4 / none; ROS 2 bags with MCAP and sqlite3
# storage). Each tuple is caught around the library calls it names and nowhere else: above
# all never around our own ``formats.decode.decode``, whose bugs must surface as bugs.

# mcap (``make_reader``, ``get_summary``, ``iter_messages`` / ``NonSeekingReader``,
# ``MessageIndex.read``) reading a damaged file
MCAP_READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError,           # EndOfFile: truncated file or a length past its end;
                         # RecordLengthLimitExceeded: a flipped record length; InvalidMagic
    CRCValidationError,  # (a ValueError) chunk CRC mismatch after a flip inside a chunk
    struct.error,        # data_stream.read2/4/8 on a record cut short
    UnicodeDecodeError,  # data_stream.read_prefixed_string: a flipped topic/schema/encoding name
    KeyError,            # iter_messages / _chunks_matching_topics: a channel id the summary
                         # lacks (flipped id in a message, chunk index or message index)
    OSError,             # get_summary / iter_messages seeking to a flipped negative offset
    OverflowError,       # data_stream.read of a flipped length beyond ssize_t
    MemoryError,         # data_stream.read allocating a flipped huge length
    zstandard.ZstdError,  # a corrupt zstd chunk
    RuntimeError,        # lz4.frame.decompress on a corrupt lz4 chunk (LZ4F_decompress failed)
)
# rosbags (``AnyReader`` construction and ``open()``, ``AnyReader.messages``) reading a
# damaged ROS 1 bag or ROS 2 bag storage
ROSBAGS_READ_ERRORS: tuple[type[BaseException], ...] = (
    AnyReaderError,      # open(): rosbag1/rosbag2 ReaderError and type-definition errors
    Bag1ReaderError,     # messages(): a damaged record header in a ROS 1 chunk
    Bag2ReaderError,     # messages(): a truncated record in MCAP storage
    AssertionError,      # rosbag1: read_index_data asserts index record sizes (open());
                         # messages() asserts a chunk record's time equals its index entry's
    KeyError,            # rosbag1 messages(): a chunk record names an unknown connection;
                         # open(): the bag's type definitions name a type they do not define
                         # (typestore.get_struct), an unknown schema encoding (storage_mcap)
    UnicodeDecodeError,  # rosbag1 header strings, rosbag2 storage_mcap read_string (open(),
                         # messages())
    RuntimeError,        # rosbag1 messages(): lz4.frame.decompress on a corrupt lz4 chunk
    OverflowError,       # rosbag2 storage_mcap read_exact / skip_exact of a flipped length
    MemoryError,         # rosbag2 storage_mcap read_exact allocating a flipped huge length
    struct.error,        # rosbag2 storage_mcap: a record cut short inside a chunk
    # rosbag2 sqlite3 storage messages(): "database disk image is malformed" (open() wraps
    # it in a ReaderError); a corrupt zstd chunk in MCAP storage
    *_classes("apsw.Error", "backports.zstd.ZstdError", "compression.zstd.ZstdError"),
)
# building a decoder from an MCAP channel's schema (``DecoderFactory.decoder_for``): the
# schema text is data, and both ROS decoders parse it with vendored ROS tooling
MCAP_SCHEMA_ERRORS: tuple[type[BaseException], ...] = (
    UnicodeDecodeError,  # mcap_ros1 / mcap_ros2 decoder_for: schema bytes that are not UTF-8
    ValueError,          # mcap_ros2 _dynamic: "Message definition not found" for a flipped name
    NameError,           # mcap_ros2 rosidl parser: an invalid field / constant name
    TypeError,           # mcap_ros2 rosidl parser: an invalid type / constant type
    SyntaxError,         # mcap_ros1 genpy: the Python it generates from the schema does not
                         # compile (NUL bytes)
    McapError,           # McapROS1DecodeError / McapROS2DecodeError: the schema lacks its type
    *_classes(
        "mcap_ros2._vendor.rosidl_adapter.parser.InvalidSpecification",  # bad field/name
        "mcap_ros2._vendor.rosidl_adapter.parser.InvalidValue",  # bad constant value
        "mcap_ros1._vendor.genmsg.base.InvalidMsgSpec",  # bad field / constant line
        "mcap_ros1._vendor.genmsg.base.MsgGenerationException",  # inconsistent definitions
        "mcap_ros1._vendor.genmsg.msg_loader.MsgNotFound",  # a type the schema does not define
    ),
)
# calling an MCAP channel's decoder on one message's bytes
MCAP_PAYLOAD_ERRORS: tuple[type[BaseException], ...] = (
    struct.error,        # mcap_ros2 _cdr._unpack, cdr_fast: a payload cut short / a flipped length
    UnicodeDecodeError,  # mcap_ros2 _cdr.string_raw, cdr_fast: a flipped string
    ValueError,          # mcap_ros2 CdrReader: an unknown CDR encapsulation kind; cdr_fast: a
                         # length past the payload's end
    *_classes("mcap_ros1._vendor.genpy.message.DeserializationError"),  # mcap_ros1: any
)
# ``AnyReader.deserialize`` on one message's bytes
ROSBAGS_PAYLOAD_ERRORS: tuple[type[BaseException], ...] = (
    AnyReaderError,      # wraps SerdeError: encapsulation, sequence/string length, size
                         # mismatch, UTF-8 (struct.error / ValueError inside rosbags)
    KeyError,            # typestore.get_msgdef: the connection's type is missing from the
                         # bag's (damaged) type definitions
)


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a log, from its indexes (no payload decoding).

    ``msgtype`` is ROS 2 style (``sensor_msgs/msg/PointCloud2``); log times in ns
    (``None`` for a topic without messages).
    """

    name: str
    msgtype: str
    count: int
    first_log_ns: int | None
    last_log_ns: int | None


@dataclass(slots=True)
class TopicStats:
    """Per-topic accounting of one pass of :meth:`Log.messages`.

    ``read``: messages taken from the container; ``used``: delivered and not
    rejected; ``duplicates`` / ``out_of_order``: dropped for a stamp equal to /
    older than the last delivered one on the topic (``TFMessage`` topics: per child
    frame, and only when no transform of the message is new); ``bad``: undecodable,
    invalid or rejected by the consumer; ``zero_stamp``: header stamp 0, log time used;
    ``gps_time``: stamped in GPS or TAI time, moved back to UTC (:class:`ClockCheck`).
    """

    read: int = 0
    used: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    bad: int = 0
    zero_stamp: int = 0
    gps_time: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class Message:
    """A decoded message: ``t_ns`` per the time source, ``log_ns`` the container's time."""

    role: str
    topic: str
    index: int
    t_ns: int
    log_ns: int
    record: Any


RawItem = tuple[str, int, Callable[[], Any]]  # topic, log_ns, deserialise()


def detect_format(path: Path) -> LogFormat:
    """Container kind by content. Raises UsageError for missing paths and unknown formats."""
    if not path.exists():
        raise UsageError(f"{path}: no such file or directory")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "ros2"
        raise UsageError(_not_a_bag_folder(path))
    with path.open("rb") as f:
        head = f.read(16)
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if head.startswith(SQLITE_MAGIC):
        raise UsageError(f"{path}: a ROS 2 sqlite3 storage file; open its bag folder instead")
    raise UsageError(f"{path}: unknown log format (expected MCAP, ROS 1 bag or ROS 2 bag folder)")


def _not_a_bag_folder(path: Path) -> str:
    """Why a folder is not read, with what to do when it is a ROS 2 bag that lost its
    metadata.yaml (``ros2 bag record`` writes it when the recording ends cleanly)."""
    mcaps = sorted(p.name for p in path.glob("*.mcap"))
    db3 = sorted(p.name for p in path.glob("*.db3"))
    if mcaps:
        which = (f"pass its storage file {path / mcaps[0]} instead (MCAP describes itself)"
                 if len(mcaps) == 1 else f"pass one of its {len(mcaps)} storage files "
                 f"({', '.join(mcaps[:3])}{', …' if len(mcaps) > 3 else ''}) instead, or rebuild "
                 f"metadata.yaml with `ros2 bag reindex {path} -s mcap`")
        return (f"{path}: a ROS 2 bag folder without metadata.yaml (a recording that did not "
                f"end cleanly?): {which}")
    if db3:
        return (f"{path}: a ROS 2 bag folder without metadata.yaml (a recording that did not "
                f"end cleanly?): rebuild it with `ros2 bag reindex {path}`")
    return f"{path}: a folder without metadata.yaml is not a ROS 2 bag"


def _ros2_storage_files(path: Path) -> list[Path]:
    """The storage files a ROS 2 bag folder's ``metadata.yaml`` lists (raises what reading and
    indexing it raise: OSError, yaml.YAMLError, KeyError, TypeError, AttributeError)."""
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return [path / rel for rel in meta.get("relative_file_paths", [])]


def _single_mcap_storage(path: Path) -> Path | None:
    """The bag folder's storage file when metadata.yaml lists exactly one and it is MCAP."""
    try:
        files = _ros2_storage_files(path)
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return None
    if len(files) != 1 or files[0].suffix != ".mcap" or not files[0].is_file():
        return None
    with files[0].open("rb") as f:
        return files[0] if f.read(len(MCAP_MAGIC)) == MCAP_MAGIC else None


# --- backends --------------------------------------------------------------------------------


class _McapBackend:
    def __init__(self, path: Path, skip_chunks: bool = False) -> None:
        self.path = path
        self._file = path.open("rb")
        self.cut_short: str | None = None  # why the summary is unusable (a recording cut short)
        try:
            self._reader = make_reader(self._file, validate_crcs=True)
            self._summary = self._reader.get_summary()
        except MCAP_READ_ERRORS as err:
            # No readable footer/summary (e.g. a recording cut short): read the records front to
            # back instead, so everything before the damage is still usable; iteration then
            # stops with a LogFormatError where the file ends.
            self.cut_short = _describe(err)
            self._summary = None
            self._reader = None
        self._factories = [Ros2DecoderFactory(), Ros1DecoderFactory()]
        # --skip-bad: a damaged chunk of an indexed file is skipped and reading goes on with
        # the next one (``skipped``: why, one entry a chunk); else reading stops there
        self.skip_chunks = skip_chunks
        self.skipped: list[str] = []
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._no_decoder: dict[int, str] = {}  # channel id -> why its schema is unusable

    def close(self) -> None:
        self._file.close()

    def _skip_chunk(self, chunk: Any, err: Exception) -> None:
        """``mcap_chunks``' bad-chunk hook: a damaged chunk is noted and skipped."""
        if not isinstance(err, MCAP_READ_ERRORS):
            raise err
        why = (f"unreadable MCAP chunk at byte {chunk.chunk_start_offset} (log time "
               f"{chunk.message_start_time}..{chunk.message_end_time} ns): {_describe(err)}")
        log.warning("%s: %s; skipped, reading on with the next chunk (--skip-bad)", self.path, why)
        self.skipped.append(why)

    def topics(self) -> list[TopicInfo]:
        s = self._summary
        if s is None:  # unindexed: scan records (payloads are not deserialised)
            return self._scan_topics()
        ranges = _mcap_channel_ranges(self.path, self._file, s)
        stats = s.statistics.channel_message_counts if s.statistics else {}
        out = []
        for cid, ch in sorted(s.channels.items()):
            schema = s.schemas.get(ch.schema_id)
            first, last = ranges.get(cid, (None, None))
            out.append(TopicInfo(ch.topic, normalize_msgtype(schema.name if schema else ""),
                                 int(stats.get(cid, 0)), first, last))
        return sorted(out, key=lambda t: t.name)

    def _records(self, topics: list[str] | None, log_time_order: bool) -> Iterator[Any]:
        """The library's ``(schema, channel, message)`` records.

        Raises:
            LogFormatError: the file cannot be read on from here (damaged, truncated).
        """
        with contextlib.ExitStack() as stack:
            if self._reader is not None:
                # chunks that do not overlap in time: read in order, the next one decompressed
                # ahead (formats.mcap_chunks); else the library's merge
                try:
                    fast = mcap_chunks.messages_in_log_time(
                        self.path, self._summary, topics,
                        on_bad_chunk=self._skip_chunk if self.skip_chunks else None) \
                        if log_time_order else None
                except MCAP_READ_ERRORS as err:  # a chunk index naming a channel that is not
                    raise LogFormatError(self.path, f"unreadable MCAP region: "
                                                    f"{_describe(err)}") from err
                it = fast if fast is not None else self._reader.iter_messages(
                    topics=topics, log_time_order=log_time_order)
            else:  # streaming: a fresh pass over the file's records
                f = stack.enter_context(self.path.open("rb"))
                it = NonSeekingReader(f, validate_crcs=True).iter_messages(
                    topics=topics, log_time_order=False)
            while True:
                try:
                    record = next(it)
                except StopIteration:
                    return
                except MCAP_READ_ERRORS as err:
                    raise LogFormatError(self.path, f"unreadable MCAP region: "
                                                    f"{_describe(err)}") from err
                yield record

    def _scan_topics(self) -> list[TopicInfo]:
        acc: dict[str, list[Any]] = {}
        try:
            for schema, channel, message in self._records(None, log_time_order=False):
                t = int(message.log_time)
                a = acc.setdefault(channel.topic, [schema.name if schema else "", 0, t, t])
                a[1] += 1
                a[2], a[3] = min(a[2], t), max(a[3], t)
        except LogFormatError:
            if self.cut_short is None or not acc:
                raise
            # topics of the readable part; reading the messages reports the damage
        return [TopicInfo(k, normalize_msgtype(v[0]), v[1], v[2], v[3])
                for k, v in sorted(acc.items())]

    def _decoder(self, schema: Any, channel: Any) -> Callable[[bytes], Any]:
        """The channel's payload decoder, built from its schema once (a failure, too)."""
        fn = self._decoders.get(channel.id)
        if fn is not None:
            return fn
        if channel.id not in self._no_decoder:
            try:
                # standard LaserScan, Imu, Odometry, PoseStamped, JointState: read from the raw
                # CDR bytes (formats.cdr_fast), by mcap_ros2's decoder only in other
                # encapsulations; a schema it cannot parse raises what mcap_ros2 would
                fn = cdr_fast.decoder_for(channel.message_encoding, schema, self._factories[0])
                if fn is not None:
                    self._decoders[channel.id] = fn
                    return fn
                for factory in self._factories:
                    fn = factory.decoder_for(channel.message_encoding, schema)
                    if fn is not None:
                        self._decoders[channel.id] = fn
                        return fn
                self._no_decoder[channel.id] = (
                    f"no decoder for encoding {channel.message_encoding!r}")
            except MCAP_SCHEMA_ERRORS as err:
                name = schema.name if schema is not None else ""
                self._no_decoder[channel.id] = f"unusable schema {name!r}: {_describe(err)}"
        raise DecodeError(self._no_decoder[channel.id])

    def _deserialize(self, schema: Any, channel: Any, data: bytes) -> Any:
        decoder = self._decoder(schema, channel)
        try:
            return decoder(data)
        except MCAP_PAYLOAD_ERRORS as err:
            raise DecodeError(_describe(err)) from err

    def iter_raw(self, topics: set[str] | None) -> Iterator[RawItem]:
        for schema, channel, message in self._records(sorted(topics) if topics else None,
                                                      log_time_order=True):
            yield channel.topic, int(message.log_time), functools.partial(
                self._deserialize, schema, channel, message.data)


class _RosbagsBackend:
    def __init__(self, path: Path, fmt: LogFormat) -> None:
        self.path = path
        self.fmt = fmt
        if fmt == "ros1" and path.suffix != ".bag":
            raise UsageError(f"{path}: a ROS 1 bag must have the suffix .bag to be read")
        try:
            self._reader = AnyReader([path])
            self._reader.open()
        except ROSBAGS_READ_ERRORS as err:
            text = str(err)
            hint = (f" (a recording that did not end cleanly, or a file cut short: `rosbag "
                    f"reindex {path}` rebuilds its index)") if fmt == "ros1" and (
                "not indexed" in text or "index looks damaged" in text) else ""
            raise LogFormatError(path, f"unreadable {_kind(fmt)}: {_describe(err)}{hint}") \
                from err
        # an sqlite3 storage file cut short still opens and lists its topics: its header's page
        # count tells (reading stops with an error where the pages end)
        self.cut_short: str | None = _sqlite_cut_short(path) if fmt == "ros2" else None

    def close(self) -> None:
        self._reader.close()

    def topics(self) -> list[TopicInfo]:
        ranges = self._ranges()
        out = []
        for name, info in sorted(self._reader.topics.items()):
            first, last = ranges.get(name, (None, None))
            out.append(TopicInfo(name, normalize_msgtype(info.msgtype or ""), int(info.msgcount),
                                 first, last))
        return out

    def _ranges(self) -> dict[str, tuple[int | None, int | None]]:
        ranges: dict[str, tuple[int | None, int | None]] = {}
        for conn in self._reader.connections:
            owner = conn.owner
            times: list[int] = []
            if self.fmt == "ros1":
                idx = owner.indexes.get(conn.id, [])  # type: ignore[union-attr]
                times = [idx[0].time, idx[-1].time] if idx else []
            ranges[conn.topic] = _merge_range(ranges.get(conn.topic), times)
        if self.fmt == "ros2":
            ranges.update(_ros2_ranges(self.path))
        return ranges

    def iter_raw(self, topics: set[str] | None) -> Iterator[RawItem]:
        """Raises LogFormatError where the container cannot be read on."""
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        it = self._reader.messages(connections=conns)
        while True:
            try:
                conn, t_ns, raw = next(it)
            except StopIteration:
                return
            except ROSBAGS_READ_ERRORS as err:
                raise LogFormatError(self.path, f"unreadable {_kind(self.fmt)} region: "
                                                f"{_describe(err)}") from err
            if not isinstance(t_ns, int):  # sqlite3 storage: a damaged row's timestamp
                raise LogFormatError(self.path, f"unreadable {_kind(self.fmt)} region: "
                                                f"message time {t_ns!r} is not an integer")
            yield conn.topic, t_ns, functools.partial(self._deserialize, raw, conn.msgtype)

    def _deserialize(self, raw: bytes, msgtype: str) -> Any:
        try:
            return self._reader.deserialize(raw, msgtype)
        except ROSBAGS_PAYLOAD_ERRORS as err:
            raise DecodeError(_describe(err)) from err


def _sqlite_cut_short(bag: Path) -> str | None:
    """Why a ROS 2 bag's sqlite3 storage file is shorter than its header says, else None."""
    for db in sorted(bag.glob("*.db3")):
        with db.open("rb") as f:
            header = f.read(100)
        if len(header) < 100:
            return f"{db.name}: {len(header)} bytes, shorter than an sqlite3 header"
        page_size = int.from_bytes(header[16:18], "big")
        page_size = 65536 if page_size == 1 else page_size
        pages = int.from_bytes(header[28:32], "big")  # valid when the change counters agree
        if header[24:28] == header[92:96] and pages and db.stat().st_size < pages * page_size:
            return (f"{db.name} is cut short: {db.stat().st_size} bytes, its header says "
                    f"{pages * page_size}")
    return None


def _kind(fmt: str) -> str:
    return {"ros1": "ROS 1 bag", "ros2": "ROS 2 bag", "mcap": "MCAP"}[fmt]


def _describe(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else ""
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _merge_range(old: tuple[int | None, int | None] | None,
                 times: list[int]) -> tuple[int | None, int | None]:
    vals = [t for t in ([*old] if old else []) + times if t is not None]
    return (min(vals), max(vals)) if vals else (None, None)


def _mcap_channel_ranges(path: Path, f: Any,
                         summary: Any) -> dict[int, tuple[int | None, int | None]]:
    """Exact first/last log time per channel from the chunks' message indexes.

    Raises:
        LogFormatError: an index names an unknown channel, points outside the file or
            cannot be read.
    """
    size = os.fstat(f.fileno()).st_size
    ranges: dict[int, tuple[int | None, int | None]] = {}
    for ci in summary.chunk_indexes:
        for cid, offset in ci.message_index_offsets.items():
            if cid not in summary.channels or not 0 <= offset <= size - 9:
                raise LogFormatError(path, f"unreadable index: message index of channel {cid} "
                                           f"at offset {offset} (file size {size})")
            f.seek(offset + 9)  # opcode (1) + record length (8)
            try:
                idx = MessageIndex.read(ReadDataStream(f))
            except MCAP_READ_ERRORS as err:
                raise LogFormatError(path, f"unreadable index: {_describe(err)}") from err
            times = [t for t, _ in idx.records]
            if times:
                ranges[cid] = _merge_range(ranges.get(cid), [min(times), max(times)])
    return ranges


def _ros2_ranges(path: Path) -> dict[str, tuple[int | None, int | None]]:
    """First/last log time per topic from a ROS 2 bag's storage files (already opened by
    rosbags, so ``metadata.yaml`` is known to be sound).

    Raises:
        LogFormatError: a storage file's index or table cannot be read.
    """
    ranges: dict[str, tuple[int | None, int | None]] = {}
    for storage in _ros2_storage_files(path):
        if storage.suffix == ".db3":
            try:
                con = sqlite3.connect(f"file:{storage}?mode=ro", uri=True)
                try:
                    rows = con.execute("SELECT topics.name, MIN(timestamp), MAX(timestamp) FROM "
                                       "messages JOIN topics ON topics.id = messages.topic_id "
                                       "GROUP BY topics.name").fetchall()
                finally:
                    con.close()
            except sqlite3.Error as err:  # "database disk image is malformed", ...
                raise LogFormatError(path, f"unreadable index: {_describe(err)}") from err
            for name, lo, hi in rows:
                if not all(isinstance(v, int) for v in (lo, hi)):  # damaged rows (SQLite
                    raise LogFormatError(                          # columns are untyped)
                        path, f"unreadable index: topic {name!r} has message times "
                              f"{lo!r}..{hi!r}")
                ranges[name] = _merge_range(ranges.get(name), [lo, hi])
        elif storage.suffix == ".mcap":
            with storage.open("rb") as f:
                try:
                    summary = make_reader(f).get_summary()
                except MCAP_READ_ERRORS as err:
                    raise LogFormatError(path, f"unreadable index: {_describe(err)}") from err
                if summary is None:
                    continue
                names = {cid: ch.topic for cid, ch in summary.channels.items()}
                for cid, rng in _mcap_channel_ranges(path, f, summary).items():
                    ranges[names[cid]] = _merge_range(ranges.get(names[cid]), list(rng))
    return ranges


# --- the log ---------------------------------------------------------------------------------


MAX_CLOCK_SKEW_S = 10.0  # header stamps further than this from another topic's, against
CLOCK_PROBE_MESSAGES = 3  # the recording time: another clock (median of each topic's first few)
# GPS time runs ahead of UTC by the leap seconds since 1980 (IERS Bulletin C): from each date
# (UTC, ns since the epoch) on, GPS - UTC in seconds
GPS_UTC_LEAP_S = ((915148800_000000000, 13), (1136073600_000000000, 14),
                  (1230768000_000000000, 15), (1341100800_000000000, 16),
                  (1435708800_000000000, 17), (1483228800_000000000, 18))
GPS_TIME_TOLERANCE_S = 1.0  # |header − log − (GPS − UTC)| within this: stamped in GPS time
TAI_MINUS_GPS_S = 19  # TAI − GPS, fixed: PTP-synced devices (lidars) stamp in TAI unconverted


def gps_utc_offset_s(utc_ns: int) -> int:
    """GPS − UTC (s) at ``utc_ns``; 0 before 1999 (where the table starts)."""
    off = 0
    for since, leap in GPS_UTC_LEAP_S:
        if utc_ns >= since:
            off = leap
    return off


class ClockCheck:
    """Header stamps on another clock than the rest of the log (a device clock never synced,
    a machine in another time base): merged by header time, such a topic's messages land at
    the wrong place among the others and the run fuses them wrongly without a word.

    Each topic's clock offset is the median, over its first :data:`CLOCK_PROBE_MESSAGES`
    messages, of header stamp − recording (log) time; two topics whose offsets differ by more
    than :data:`MAX_CLOCK_SKEW_S` stop the read naming both. A log re-recorded in sim time
    shifts every topic alike and passes. TF topics (static transforms keep old stamps), zero
    stamps and topics with fewer messages than the probe (a latched message) are not judged.

    GPS and TAI time. Some GNSS drivers stamp their messages in GPS time, which runs ahead of
    UTC by the leap seconds (18 s since 2017), and devices synced by PTP stamp in TAI (GPS + 19
    s: 37 s since 2017) when their driver does not convert. A topic whose first stamped message
    leads its recording time by GPS − UTC or TAI − UTC at that date (within
    :data:`GPS_TIME_TOLERANCE_S`) is read with every stamp moved back by it, with one warning
    (``TopicStats.gps_time``), before it is judged.
    """

    def __init__(self, path: Path, counts: Mapping[str, int],
                 stats: Mapping[str, TopicStats] | None = None) -> None:
        self.path, self._counts, self._stats = path, counts, stats or {}
        self._probe: dict[str, list[int]] = {}
        self._offsets: dict[str, float] = {}  # topic -> its clock offset, ns
        self._shift: dict[str, int] = {}  # topic -> ns its stamps move back (GPS time), 0 none

    def see(self, topic: str, record: Any, t_ns: int, log_ns: int) -> int:
        """Judge one message; returns its time, moved back to UTC if the topic is in GPS time."""
        if isinstance(record, TFMessage) or not _record_stamp(record):
            return t_ns  # no header, or a zero stamp (read at its log time)
        shift = self._shift.get(topic)
        if shift is None:
            leap = gps_utc_offset_s(log_ns)
            ahead = (t_ns - log_ns) * 1e-9
            shift = 0
            for scale, lead in (("GPS", leap), ("TAI", leap + TAI_MINUS_GPS_S)):
                if leap and abs(ahead - lead) <= GPS_TIME_TOLERANCE_S:
                    shift = int(lead * 1e9)
                    log.warning("%s: topic %s is stamped in %s time (%+.3f s from its "
                                "recording time, %s − UTC = %d s): its stamps are moved back "
                                "by %d s", self.path, topic, scale, ahead, scale, lead, lead)
            self._shift[topic] = shift
        if shift:
            t_ns -= shift
            st = self._stats.get(topic)
            if st is not None:
                st.gps_time += 1
        probe = self._probe.get(topic)
        if probe is None:
            if topic in self._offsets or self._counts.get(topic, 0) < CLOCK_PROBE_MESSAGES:
                return t_ns
            probe = self._probe[topic] = []
        probe.append(t_ns - log_ns)
        if len(probe) < CLOCK_PROBE_MESSAGES:
            return t_ns
        del self._probe[topic]
        offset = float(sorted(probe)[len(probe) // 2])
        for other, off in self._offsets.items():
            if abs(offset - off) > MAX_CLOCK_SKEW_S * 1e9:
                raise LogFormatError(
                    self.path, f"header stamps {offset * 1e-9:+.3f} s from their recording time "
                    f"where topic {other}'s are {off * 1e-9:+.3f} s: the two run on different "
                    "clocks (a device clock not synced?); --time-source log orders every message "
                    "by its recording time instead", topic=topic)
        self._offsets[topic] = offset
        return t_ns


class Log:
    """An open log; create with :func:`open_log`."""

    def __init__(self, path: Path, *, topic_overrides: Mapping[str, str] | None,
                 time_source: str, skip_bad: bool, reorder_window_s: float) -> None:
        if time_source not in ("header", "log"):
            raise UsageError(f"time source must be 'header' or 'log', got {time_source!r}")
        if reorder_window_s < 0:
            raise UsageError(f"reorder window must be >= 0 s, got {reorder_window_s}")
        self.path = path
        self.format: LogFormat = detect_format(path)
        self.topic_overrides = dict(topic_overrides or {})
        self.time_source = time_source
        self.skip_bad = skip_bad
        self.reorder_window_ns = int(round(reorder_window_s * 1e9))
        self.stats: dict[str, TopicStats] = {}
        self.read_error: str | None = None  # set when skip_bad stopped at an unreadable region
        self._backend: _McapBackend | _RosbagsBackend = (
            _McapBackend(path, skip_bad) if self.format == "mcap" else self._rosbags_backend(path))
        self._topics: list[TopicInfo] | None = None
        self._rejected: set[tuple[str, int]] = set()
        self._peeked: dict[str, Any] = {}

    @property
    def skipped_regions(self) -> list[str]:
        """With ``skip_bad``: the damaged MCAP chunks skipped (reading went on after each)."""
        return list(getattr(self._backend, "skipped", []))

    def _rosbags_backend(self, path: Path) -> _McapBackend | _RosbagsBackend:
        """rosbags for ROS 1 and ROS 2 bags; a ROS 2 bag whose one MCAP storage file rosbags
        cannot open (cut short: its summary and end magic gone) is read from that file by the
        MCAP backend, which uses everything before the damage, as for a plain MCAP file."""
        try:
            return _RosbagsBackend(path, self.format)
        except LogFormatError as err:
            storage = _single_mcap_storage(path) if self.format == "ros2" else None
            if storage is None:
                raise
            log.warning("%s: %s; reading its MCAP storage file %s directly", path, err.reason,
                        storage.name)
            self.path = storage
            return _McapBackend(storage, self.skip_bad)

    def close(self) -> None:
        self._backend.close()

    @property
    def damage(self) -> str | None:
        """Why the container's index is unusable (an MCAP cut short), else ``None``.

        Such a log is read front to back; its topics are those of the readable part.
        """
        return getattr(self._backend, "cut_short", None)

    @property
    def topics(self) -> list[TopicInfo]:
        """Raises LogFormatError when the container's index cannot be read."""
        if self._topics is None:
            self._topics = self._backend.topics()
        return self._topics

    def peek(self, topic: str) -> Any | None:
        """First message of ``topic`` decoded as a record (``None`` if empty/undecodable)."""
        if topic not in self._peeked:
            self._peeked[topic] = self._peek(topic)
        return self._peeked[topic]

    def _peek(self, topic: str) -> Any | None:
        msgtype = self._msgtype(topic)
        try:
            for _, _, deser in self._backend.iter_raw({topic}):
                return decode(msgtype, deser())
        except LogFormatError:  # the container cannot be read up to its first message
            return None
        except DecodeError:  # its bytes cannot be deserialised, or its values are invalid
            return None
        return None

    def resolve_roles(self, required: Iterable[str],
                      optional: Iterable[str] = ()) -> dict[str, str]:
        """Assign a topic to each role; see :mod:`formats.roles` for the rules.

        Raises:
            TopicError: a required role has no candidate or several; an override
                names a topic that is not in the log.
        """
        from formats.roles import resolve_roles

        return resolve_roles(self, list(required), list(optional), self.topic_overrides)

    def _msgtype(self, topic: str) -> str:
        for t in self.topics:
            if t.name == topic:
                return t.msgtype
        raise LogFormatError(self.path, "topic not in log", topic=topic)

    def reject(self, m: Message, reason: str) -> None:
        """The consumer could not use ``m``: count it as bad (not used)."""
        key = (m.topic, m.index)
        if key in self._rejected:
            return
        self._rejected.add(key)
        st = self.stats.setdefault(m.topic, TopicStats())
        st.used -= 1
        st.bad += 1
        log.debug("%s: topic %s message #%d rejected: %s", self.path, m.topic, m.index, reason)

    def reject_held(self, topic: str, reason: str) -> None:
        """The consumer could not use a message of ``topic`` it had held and cannot name by
        index (it replayed it later): count it as bad (not used)."""
        st = self.stats.setdefault(topic, TopicStats())
        st.used -= 1
        st.bad += 1
        log.debug("%s: topic %s, a held message rejected: %s", self.path, topic, reason)

    def messages(self, roles: Mapping[str, str]) -> Iterator[Message]:
        """Decoded messages of the role topics, merged in ``t_ns`` order.

        A bounded reorder buffer (``reorder_window_s`` of log time) sorts small
        disorder; beyond it, duplicates and out-of-order stamps are dropped and
        counted. Memory is bounded by the message rate times the window.

        Raises:
            LogFormatError: unsupported message type on a requested topic; an
                undecodable / invalid message (a negative header stamp included) or
                unreadable container region (unless ``skip_bad``): raised after the
                messages read before the fault have been delivered.
        """
        topic_roles: dict[str, str] = {}
        for role, topic in roles.items():
            topic_roles.setdefault(topic, role)
        msgtypes = {t: self._msgtype(t) for t in topic_roles}
        for topic, mt in msgtypes.items():
            if mt not in DECODERS:
                raise LogFormatError(self.path, f"message type {mt or '(none)'} is not supported",
                                     topic=topic)
            self.stats.setdefault(topic, TopicStats())
        return self._merged(topic_roles, msgtypes)

    def _decoded(self, topic_roles: dict[str, str],
                 msgtypes: dict[str, str]) -> Iterator[tuple[Message, int]]:
        index: dict[str, int] = dict.fromkeys(topic_roles, 0)
        # each topic's decoder, looked up once (messages() checked that it exists); what
        # decode() would call for the type
        decoders = {t: DECODERS[normalize_msgtype(mt)] for t, mt in msgtypes.items()}
        stats = self.stats
        clocks = ClockCheck(self.path, {t.name: t.count for t in self.topics}, stats) \
            if self.time_source == "header" else None
        raw = self._backend.iter_raw(set(topic_roles))
        while True:
            try:
                item = next(raw)
            except StopIteration:
                return
            except LogFormatError as err:  # the backend cannot read the container on
                if not self.skip_bad:
                    raise
                self.read_error = err.reason
                log.warning("%s: %s; stopped reading there (--skip-bad)", self.path, err.reason)
                return
            topic, log_ns, deser = item
            i = index[topic]
            index[topic] = i + 1
            st = stats[topic]
            st.read += 1
            try:
                # deser(): the library's errors on this message's bytes arrive as DecodeError;
                # the decoder (decode()'s): DecodeError for bad values, anything else is a bug
                # and propagates
                record = decoders[topic](deser())
                t_ns = self._t_ns(record, log_ns, topic)
                if clocks is not None:
                    t_ns = clocks.see(topic, record, t_ns, log_ns)
            except DecodeError as err:
                reason = str(err)
                if not self.skip_bad:
                    raise LogFormatError(self.path, reason, topic=topic, index=i) from err
                st.bad += 1
                if st.bad <= BAD_WARNINGS_PER_TOPIC:
                    more = " (later ones counted, not logged)" \
                        if st.bad == BAD_WARNINGS_PER_TOPIC else ""
                    log.warning("%s: topic %s message #%d skipped: %s%s", self.path, topic, i,
                                reason, more)
                continue
            yield Message(topic_roles[topic], topic, i, t_ns, log_ns, record), log_ns

    def _t_ns(self, record: Any, log_ns: int, topic: str) -> int:
        """The message's time; ``DecodeError`` for a negative header stamp (a bad value)."""
        if self.time_source == "log":
            return log_ns
        if isinstance(record, TFMessage):
            stamps = [tf.header.stamp_ns for tf in record.transforms]
            if any(s < 0 for s in stamps):
                raise DecodeError(f"negative transform stamp {min(stamps)} ns")
        stamp = _record_stamp(record)
        if stamp is not None and stamp < 0:
            raise DecodeError(f"negative header stamp {stamp} ns")
        if stamp is None:
            return log_ns
        if stamp == 0:
            st = self.stats[topic]
            if st.zero_stamp == 0:
                log.warning("%s: topic %s has zero header stamps; using log time", self.path,
                            topic)
            st.zero_stamp += 1
            return log_ns
        return stamp

    def _merged(self, topic_roles: dict[str, str],
                msgtypes: dict[str, str]) -> Iterator[Message]:
        heap: list[tuple[int, int, int, Message]] = []  # (t_ns, seq, log_ns, message)
        seq = itertools.count()
        # last delivered time per (topic, child frame); child "" for non-TF topics
        last_t: dict[tuple[str, str], int] = {}
        warned: set[tuple[str, str]] = set()
        try:
            for m, log_ns in self._decoded(topic_roles, msgtypes):
                heapq.heappush(heap, (m.t_ns, next(seq), log_ns, m))
                while heap and heap[0][2] <= log_ns - self.reorder_window_ns:
                    out = self._release(heapq.heappop(heap)[3], last_t, warned)
                    if out is not None:
                        yield out
        except LogFormatError:
            while heap:  # a fault: what was read before it is still delivered, then reported
                out = self._release(heapq.heappop(heap)[3], last_t, warned)
                if out is not None:
                    yield out
            raise
        while heap:
            out = self._release(heapq.heappop(heap)[3], last_t, warned)
            if out is not None:
                yield out

    def _stamp_keys(self, m: Message) -> list[tuple[tuple[str, str], int]]:
        """((topic, child frame), time) pairs that order ``m`` on its topic.

        A ``TFMessage`` is ordered per child frame (one message may carry several
        frames at one stamp, ``/tf_static`` is republished): header source uses each
        transform's own stamp, log source the message's log time. Every other record
        is ordered by ``t_ns`` on its topic alone.
        """
        if isinstance(m.record, TFMessage) and m.record.transforms:
            return [((m.topic, tf.child_frame_id),
                     m.t_ns if self.time_source == "log" else tf.header.stamp_ns)
                    for tf in m.record.transforms]
        return [((m.topic, ""), m.t_ns)]

    def _release(self, m: Message, last_t: dict[tuple[str, str], int],
                 warned: set[tuple[str, str]]) -> Message | None:
        st = self.stats[m.topic]
        if type(m.record) is not TFMessage:  # one key, (topic, ""): _stamp_keys' common case
            key, prev = (m.topic, ""), last_t.get((m.topic, ""))
            if prev is None or m.t_ns > prev:
                last_t[key] = m.t_ns
                st.used += 1
                return m
        keys = self._stamp_keys(m)
        prevs = [last_t.get(key) for key, _ in keys]
        # delivered if any of its keys is new; a duplicate if every key repeats the last
        # delivered time, else out of order
        if all(p is not None and t <= p for p, (_, t) in zip(prevs, keys)):
            duplicate = all(t == p for p, (_, t) in zip(prevs, keys))
            kind = "duplicate" if duplicate else "out-of-order"
            if duplicate:
                st.duplicates += 1
            else:
                st.out_of_order += 1
            if (m.topic, kind) not in warned:
                warned.add((m.topic, kind))
                log.warning("%s: topic %s message #%d: %s stamp %d ns dropped (later ones "
                            "counted, not logged)", self.path, m.topic, m.index, kind, m.t_ns)
            return None
        for key, t in keys:
            last_t[key] = max(t, last_t.get(key, t))
        st.used += 1
        return m

    def __enter__(self) -> Log:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _record_stamp(record: Any) -> int | None:
    header = getattr(record, "header", None)
    if header is not None:
        return int(header.stamp_ns)
    transforms = getattr(record, "transforms", None)
    if transforms:
        return int(transforms[0].header.stamp_ns)
    return None


def open_log(path: str | os.PathLike[str], *, topic_overrides: Mapping[str, str] | None = None,
             time_source: str = "header", skip_bad: bool = False,
             reorder_window_s: float = 1.0) -> Log:
    """Open a ROS 1 bag, ROS 2 bag folder or MCAP file.

    Args:
        path: the log (a ``.bag`` / ``.mcap`` file or a ROS 2 bag folder).
        topic_overrides: role -> topic, from ``--topic ROLE=/name``.
        time_source: ``"header"`` (stamps; zero stamps fall back to log time) or ``"log"``.
        skip_bad: skip (and count) undecodable / invalid messages instead of raising;
            stop at an unreadable container region and record it in ``read_error``.
        reorder_window_s: log-time span of the reorder buffer.

    Raises:
        UsageError: missing path, unknown format, bad option value.
        LogFormatError: the container cannot be opened (truncated, corrupt).
    """
    return Log(Path(path), topic_overrides=topic_overrides, time_source=time_source,
               skip_bad=skip_bad, reorder_window_s=reorder_window_s)


__all__ = ["Log", "Message", "TopicInfo", "TopicStats", "detect_format", "open_log"]
