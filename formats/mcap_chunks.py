"""MCAP messages in log-time order, read chunk by chunk with the next chunk decompressed ahead.

``mcap``'s ``SeekingReader.iter_messages(log_time_order=True)`` merges every chunk and message
through one heap of Python objects, and decompresses each chunk on the reading thread. A
recording whose chunks do not overlap in time — what every single-writer recorder produces,
``ros2 bag record`` and our own writer included — needs neither: log-time order is then the
chunks in time order, each chunk's messages sorted by log time (a stable sort, so equal times
keep their order in the file, as the library's heap keeps them). :func:`messages_in_log_time`
reads such a file that way and decompresses (and CRC-checks) chunk ``k + 1`` in a helper
thread while chunk ``k``'s messages are consumed: zstd and zlib release the GIL, so on a
640×480 depth log that work leaves the reading thread. One chunk is in flight at a time, so
memory stays at two chunks.

Nothing here waits on the helper when the iterator is dropped. A generator abandoned inside a
reference cycle is finalised by the cyclic garbage collector in whichever thread allocates at
that moment — the helper itself, in the middle of the read the ``finally`` would wait for. So
each read opens its own file handle, and stopping early only cancels what has not started and
lets the helper finish its one chunk and end on its own.

It returns ``None`` where that shortcut would not give the library's order (no chunk index, or
chunks that overlap in time); the caller then uses the library. A damaged chunk raises what
the library would raise for it (``mcap_read_errors`` in :mod:`formats.logreader`), after the
messages of the chunks before it.
"""

from __future__ import annotations

import io
import operator
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.records import Chunk, ChunkIndex, Message

# the library's own chunk parser (what its readers use); a release without it turns this module
# off — every read then goes through the library's merge — instead of breaking reading
try:
    from mcap.stream_reader import breakup_chunk
except ImportError:  # pragma: no cover - depends on the installed mcap
    breakup_chunk = None

_LOG_TIME = operator.attrgetter("log_time")


def chunks_in_time_order(summary: Any, topics: Iterable[str] | None) -> list[ChunkIndex] | None:
    """The chunks that may hold ``topics`` (all: ``None``), in log-time order, or ``None`` when
    some overlap in time (or there is no chunk index): then only a merge gives log-time order."""
    if summary is None or not summary.chunk_indexes:
        return None
    wanted = None if topics is None else set(topics)
    out = []
    for ci in summary.chunk_indexes:
        ids = ci.message_index_offsets
        # the library's rule: a chunk without message indexes may hold anything
        if wanted is None or not ids or any(summary.channels[c].topic in wanted for c in ids):
            out.append(ci)
    out.sort(key=lambda c: (c.message_start_time, c.chunk_start_offset))
    for a, b in zip(out, out[1:]):
        # b starts after a ends; at an equal time a's messages come first, as the library's
        # heap orders them, only if a is also first in the file
        if b.message_start_time < a.message_end_time or (
                b.message_start_time == a.message_end_time
                and b.chunk_start_offset < a.chunk_start_offset):
            return None
    return out


def _read_chunk_at(path: Path, ci: ChunkIndex, channels: dict[int, Any],
                   wanted: set[str] | None, validate_crc: bool) -> list[Message]:
    """:func:`_read_chunk` through a file handle of its own (see the module's note)."""
    with path.open("rb") as f:
        return _read_chunk(f, ci, channels, wanted, validate_crc)


def _read_chunk(f: io.BufferedReader, ci: ChunkIndex, channels: dict[int, Any],
                wanted: set[str] | None, validate_crc: bool) -> list[Message]:
    """One chunk's messages of the topics ``wanted`` (all: ``None``), stably sorted by log
    time. A message on a channel the summary lacks raises ``KeyError``, as in the library."""
    f.seek(ci.chunk_start_offset + 1 + 8)  # past the record's opcode and length
    chunk = Chunk.read(ReadDataStream(f))
    msgs = [rec for rec in breakup_chunk(chunk, validate_crc=validate_crc)
            if isinstance(rec, Message)
            and (wanted is None or channels[rec.channel_id].topic in wanted)]
    msgs.sort(key=_LOG_TIME)
    return msgs


def messages_in_log_time(path: Path, summary: Any, topics: Iterable[str] | None,
                         validate_crc: bool = True,
                         on_bad_chunk: Callable[[ChunkIndex, Exception], None] | None = None,
                         ) -> Iterator[tuple[Any, Any, Message]] | None:
    """``(schema, channel, message)`` of ``topics`` in log-time order, as
    ``iter_messages(topics, log_time_order=True)`` yields them, or ``None`` when the chunks
    overlap in time (:func:`chunks_in_time_order`).

    ``on_bad_chunk``: called with a chunk whose read raised and the error; it re-raises what
    is not a damaged chunk, else reading goes on with the next chunk (the summary indexes them
    all). Without it the error is raised after the earlier chunks' messages."""
    chunks = chunks_in_time_order(summary, topics) if breakup_chunk is not None else None
    if chunks is None:
        return None
    return _iterate(path, summary, chunks, None if topics is None else set(topics),
                    validate_crc, on_bad_chunk)


def _iterate(path: Path, summary: Any, chunks: list[ChunkIndex], wanted: set[str] | None,
             validate_crc: bool, on_bad_chunk: Callable[[ChunkIndex, Exception], None] | None,
             ) -> Iterator[tuple[Any, Any, Message]]:
    if not chunks:
        return
    schemas, channels = summary.schemas, summary.channels
    pool = ThreadPoolExecutor(1, thread_name_prefix="mcap-chunks")

    def read(k: int) -> Future[list[Message]]:
        return pool.submit(_read_chunk_at, path, chunks[k], channels, wanted, validate_crc)

    pending: Future[list[Message]] | None = read(0)
    try:
        for k in range(len(chunks)):
            assert pending is not None
            try:
                msgs = pending.result()  # a damaged chunk raises here, after the earlier ones
            except Exception as err:
                if on_bad_chunk is None:
                    raise
                on_bad_chunk(chunks[k], err)  # re-raises what is not a damaged chunk
                msgs = []
            pending = read(k + 1) if k + 1 < len(chunks) else None
            for m in msgs:
                channel = channels[m.channel_id]
                yield (None if channel.schema_id == 0 else schemas[channel.schema_id],
                       channel, m)
    finally:
        # never wait here: this may run in the helper thread itself (the module's note)
        pool.shutdown(wait=False, cancel_futures=True)
