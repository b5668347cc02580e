"""Write :mod:`formats.records` values into MCAP files, ROS 1 bags and ROS 2 bags.

All writing goes through the real libraries: ``mcap.writer.Writer`` for plain
MCAP (schemas ``ros2msg`` + CDR payloads, or ``ros1msg`` + ROS 1 payloads, both
serialised by a rosbags typestore), ``rosbags.rosbag1.Writer`` and
``rosbags.rosbag2.Writer`` (sqlite3 or MCAP storage).

Guarantees:

- atomic: everything is written below a hidden temporary directory next to the
  target and renamed into place on a clean close; an exception inside the
  ``with`` block (or a failed close) leaves nothing at ``path``;
- deterministic: identical calls give byte-identical files. No wall-clock time
  is written by any backend: MCAP headers carry a fixed library string, rosbags
  writes its own version string (stable for a given install) and the message
  time range only.
"""

from __future__ import annotations

import functools
import os
import shutil
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from formats.custom_msgs import register_custom_types
from formats.encode import Layout, build_message, encode_record
from formats.errors import UsageError
from formats.records import Header

LogFormat = Literal["mcap", "ros1", "ros2"]
MCAP_LIBRARY = "scanloc"



@functools.cache
def typestore(ros1: bool) -> Any:
    """The rosbags type store a log's messages are serialised with (ROS 1 noetic or ROS 2
    humble, plus the custom types), built on first use: a run imports this module to write its
    ``result.mcap``, and building the stores costs 0.15 s."""
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:  # noetic's store lacks tf2_msgs; its ROS 1 definition is one line
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                          "tf2_msgs/msg/TFMessage"))
    register_custom_types(store)  # their definitions go into every log that uses them
    return store


def ros1_name(msgtype: str) -> str:
    """``pkg/msg/Name`` -> ``pkg/Name`` (ROS 1 spelling)."""
    pkg, _, name = msgtype.split("/")
    return f"{pkg}/{name}"


class _McapBackend:
    def __init__(self, path: Path, *, encoding: str, compression: bool) -> None:
        self._ros1 = encoding == "ros1"
        self._store = typestore(self._ros1)
        self._file = path.open("wb")
        self._writer = McapWriter(
            self._file,
            compression=CompressionType.ZSTD if compression else CompressionType.NONE,
        )
        self._writer.start(profile="ros1" if self._ros1 else "ros2", library=MCAP_LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}

    def add_topic(self, topic: str, msgtype: str) -> None:
        if msgtype not in self._schemas:
            msgdef, _ = self._store.generate_msgdef(msgtype, ros_version=1 if self._ros1 else 2)
            self._schemas[msgtype] = self._writer.register_schema(
                name=ros1_name(msgtype) if self._ros1 else msgtype,
                encoding="ros1msg" if self._ros1 else "ros2msg",
                data=msgdef.encode(),
            )
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="ros1" if self._ros1 else "cdr",
            schema_id=self._schemas[msgtype],
        )

    def write(self, topic: str, msgtype: str, message: Any, t_ns: int) -> None:
        data = (self._store.serialize_ros1(message, msgtype) if self._ros1
                else self._store.serialize_cdr(message, msgtype))
        channel = self._channels[topic]
        seq = self._sequence.get(channel, 0)
        self._sequence[channel] = seq + 1
        self._writer.add_message(channel, log_time=t_ns, data=bytes(data),
                                 publish_time=t_ns, sequence=seq)

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def abort(self) -> None:
        self._file.close()


class _BagBackend:
    """rosbags ROS 1 or ROS 2 writer."""

    def __init__(self, path: Path, *, ros2: bool, storage: str, compression: bool) -> None:
        self._store = typestore(not ros2)
        self._ros2 = ros2
        if ros2:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self._writer: Any = Bag2Writer(path, version=8, storage_plugin=plugin)
            if compression and storage == "mcap":
                self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        else:
            self._writer = Bag1Writer(path)
            if compression:
                self._writer.set_compression(Bag1Writer.CompressionFormat.LZ4)
        self._writer.open()
        self._connections: dict[str, Any] = {}

    def add_topic(self, topic: str, msgtype: str) -> None:
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store)

    def write(self, topic: str, msgtype: str, message: Any, t_ns: int) -> None:
        data = (self._store.serialize_cdr(message, msgtype) if self._ros2
                else self._store.serialize_ros1(message, msgtype))
        self._writer.write(self._connections[topic], t_ns, data)

    def close(self) -> None:
        self._writer.close()

    def abort(self) -> None:
        if self._ros2:
            self._writer.abort()
        elif self._writer.bio is not None:
            self._writer.bio.close()


class LogWriter:
    """Write records to a log, atomically and deterministically.

    Example::

        with LogWriter(out / "run.mcap", fmt="mcap") as w:
            w.write("/odom", odometry_record)               # log time = header stamp
            w.write("/tf_static", tf_record, t_ns=0)

    Args:
        path: target file (``mcap``, ``ros1``) or bag folder (``ros2``). An existing
            target is replaced on a successful close.
        fmt: ``"mcap"`` (plain MCAP), ``"ros1"`` (``.bag``) or ``"ros2"`` (bag folder).
        ros2_storage: ``"mcap"`` or ``"sqlite3"`` storage for ``fmt="ros2"``.
        mcap_encoding: ``"cdr"`` (ROS 2 schemas) or ``"ros1"`` for ``fmt="mcap"``.
        compression: zstd chunks (MCAP, ROS 2 MCAP storage) or lz4 chunks (ROS 1);
            ROS 2 sqlite3 storage is never compressed.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        fmt: LogFormat = "mcap",
        *,
        ros2_storage: Literal["mcap", "sqlite3"] = "mcap",
        mcap_encoding: Literal["cdr", "ros1"] = "cdr",
        compression: bool = True,
    ) -> None:
        if fmt not in ("mcap", "ros1", "ros2"):
            raise UsageError(f"{path}: log format must be mcap, ros1 or ros2, got {fmt!r}")
        if ros2_storage not in ("mcap", "sqlite3"):
            raise UsageError(f"{path}: ROS 2 storage must be mcap or sqlite3, got {ros2_storage!r}")
        if mcap_encoding not in ("cdr", "ros1"):
            raise UsageError(f"{path}: MCAP encoding must be cdr or ros1, got {mcap_encoding!r}")
        self.path = Path(path)
        self.format = fmt
        self._options = {"ros2_storage": ros2_storage, "mcap_encoding": mcap_encoding,
                         "compression": compression}
        self._tmpdir: Path | None = None
        self._backend: _McapBackend | _BagBackend | None = None
        self._msgtypes: dict[str, str] = {}

    @property
    def _store(self) -> Any:
        ros1 = self.format == "ros1" or (self.format == "mcap"
                                          and self._options["mcap_encoding"] == "ros1")
        return typestore(ros1)

    def open(self) -> LogWriter:
        parent = self.path.parent
        parent.mkdir(parents=True, exist_ok=True)
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=parent))
        # the temporary target keeps the final name: ROS 2 bags name their storage after it
        target = self._tmpdir / self.path.name
        opts = self._options
        if self.format == "mcap":
            self._backend = _McapBackend(target, encoding=str(opts["mcap_encoding"]),
                                         compression=bool(opts["compression"]))
        else:
            self._backend = _BagBackend(target, ros2=self.format == "ros2",
                                        storage=str(opts["ros2_storage"]),
                                        compression=bool(opts["compression"]))
        return self

    def write(self, topic: str, record: object, t_ns: int | None = None, *,
              layout: Layout | None = None) -> None:
        """Append one record.

        Args:
            topic: topic name, e.g. ``"/camera/depth/points"``.
            record: a :mod:`formats.records` value; its type picks the message type
                (``DepthImage`` -> ``sensor_msgs/Image`` with its encoding).
            t_ns: log (receive) time in ns; defaults to the record's header stamp
                (the first transform's stamp for ``TFMessage``).
            layout: optional :class:`formats.encode.CloudLayout` / ``ImageLayout``
                (endianness, padded ``point_step`` / ``row_step`` / ``step``).
        """
        msgtype, values = encode_record(record, layout)
        self.write_fields(topic, msgtype, values,
                          default_log_ns(record) if t_ns is None else t_ns)

    def write_fields(self, topic: str, msgtype: str, values: dict[str, Any], t_ns: int) -> None:
        """Append a message given as nested field dicts (any type the typestore knows).

        For message types without a record, and for deliberately malformed messages
        in tests (e.g. a ``PointCloud2`` whose sizes disagree with its data).
        """
        if self._backend is None:
            raise RuntimeError("LogWriter.write() outside of its with-block")
        known = self._msgtypes.get(topic)
        if known is None:
            self._backend.add_topic(topic, msgtype)
            self._msgtypes[topic] = msgtype
        elif known != msgtype:
            raise ValueError(f"{self.path}: topic {topic} holds {known}, cannot write {msgtype}")
        message = build_message(self._store, msgtype, values)
        self._backend.write(topic, msgtype, message, int(t_ns))

    def close(self) -> None:
        if self._backend is None or self._tmpdir is None:
            return
        backend, self._backend = self._backend, None
        try:
            backend.close()
            _replace(self._tmpdir / self.path.name, self.path)
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def abort(self) -> None:
        """Drop everything written so far; nothing appears at ``path``."""
        backend, self._backend = self._backend, None
        if backend is not None:
            try:
                backend.abort()
            finally:
                if self._tmpdir is not None:
                    shutil.rmtree(self._tmpdir, ignore_errors=True)
                    self._tmpdir = None

    def __enter__(self) -> LogWriter:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def default_log_ns(record: object) -> int:
    """Log time a record is written at by default: its header stamp."""
    header = getattr(record, "header", None)
    if isinstance(header, Header):
        return header.stamp_ns
    transforms = getattr(record, "transforms", None)
    if transforms:
        return int(transforms[0].header.stamp_ns)
    raise ValueError(f"{type(record).__name__} has no header stamp: pass t_ns")


def _replace(src: Path, dst: Path) -> None:
    """Move ``src`` onto ``dst``; an existing directory is swapped out, then removed."""
    if dst.is_dir() and not dst.is_symlink():
        old = Path(tempfile.mkdtemp(prefix=f".{dst.name}.old.", dir=dst.parent))
        os.replace(dst, old / dst.name)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)
