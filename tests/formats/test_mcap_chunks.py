"""``formats.mcap_chunks``: log-time order chunk by chunk, against the ``mcap`` library's own
merge on files the library's writer made (small chunks, disorder inside a chunk, equal times
across a chunk boundary, overlapping chunks, a damaged chunk)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from formats import mcap_chunks
from formats.logreader import MCAP_READ_ERRORS


def _write(path: Path, times: list[tuple[str, int]], chunk_size: int = 500,
           compression: CompressionType = CompressionType.ZSTD) -> Path:
    """Messages (topic, log time) in this file order; the payload (of one size, so the chunk
    boundaries depend on the message count alone) names the file position."""
    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression)
        w.start()
        ids = {t: w.register_channel(t, "json", 0) for t in ("/a", "/b", "/c")}
        for k, (topic, t) in enumerate(times):
            w.add_message(ids[topic], t, f'{{"k": "{k:05d}", "pad": "{"x" * 40}"}}'.encode(), t, k)
        w.finish()
    return path


def _library(path: Path, topics: list[str] | None = None) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        r = make_reader(f, validate_crcs=True)
        return [(c.topic, m.log_time, bytes(m.data))
                for _, c, m in r.iter_messages(topics=topics, log_time_order=True)]


def _ours(path: Path, topics: list[str] | None = None) -> list[tuple[str, int, bytes]] | None:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    it = mcap_chunks.messages_in_log_time(path, summary, topics)
    return None if it is None else [(c.topic, m.log_time, bytes(m.data)) for _, c, m in it]


def _with_disorder_inside_chunks(tmp_path: Path, compression: CompressionType) -> Path:
    """120 messages on three topics, three to a time (runs of equal times cross chunk
    boundaries); in every chunk the first and last messages' times are swapped, so each chunk holds
    messages out of order while the chunks do not overlap."""
    times = [(("/a", "/b", "/c")[k % 3], 1_000 + 10 * (k // 3)) for k in range(120)]
    plain = _write(tmp_path / "plain.mcap", times, compression=compression)
    with plain.open("rb") as f:
        summary = make_reader(f).get_summary()
    for ci in summary.chunk_indexes:
        with plain.open("rb") as f:
            ks = sorted(int(json.loads(m.data)["k"]) for m in
                        mcap_chunks._read_chunk(f, ci, summary.channels, None, True))
        a, b = ks[0], ks[-1]
        if times[a][1] != times[b][1]:
            (ta, tb) = times[a][1], times[b][1]
            times[a], times[b] = (times[a][0], tb), (times[b][0], ta)
    return _write(tmp_path / "m.mcap", times, compression=compression)


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4,
                                         CompressionType.NONE])
@pytest.mark.parametrize("topics", [None, ["/a"], ["/b", "/c"], ["/nothing"]])
def test_the_same_messages_in_the_same_order_as_the_library(tmp_path: Path, topics,
                                                            compression) -> None:
    path = _with_disorder_inside_chunks(tmp_path, compression)
    with path.open("rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) > 10  # many small chunks
    ours, theirs = _ours(path, topics), _library(path, topics)
    assert ours is not None and ours == theirs
    file_order = [t for _, t, _ in sorted(theirs, key=lambda m: int(json.loads(m[2])["k"]))]
    assert topics is not None or file_order != sorted(file_order)  # the disorder is there
    assert len(ours) == (120 if topics is None else 40 * len(set(topics) - {"/nothing"}))


def test_chunks_that_overlap_in_time_are_left_to_the_library(tmp_path: Path) -> None:
    times = [("/a", 1_000 + 10 * k) for k in range(40)] + [("/a", 1_005 + 10 * k)
                                                            for k in range(40)]
    path = _write(tmp_path / "m.mcap", times)
    assert _ours(path) is None
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert mcap_chunks.chunks_in_time_order(summary, None) is None


def test_a_damaged_chunk_raises_after_the_chunks_before_it(tmp_path: Path) -> None:
    path = _with_disorder_inside_chunks(tmp_path, CompressionType.NONE)
    with path.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    bad = chunks[5]
    data = bytearray(path.read_bytes())
    data[bad.chunk_start_offset + bad.chunk_length - 3] ^= 0xFF  # inside its records: CRC fails
    path.write_bytes(bytes(data))
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    it = mcap_chunks.messages_in_log_time(path, summary, None)
    assert it is not None
    got = []
    with pytest.raises(MCAP_READ_ERRORS):
        for _, _, m in it:
            got.append(m.log_time)
    assert len(got) > 0 and max(got) <= bad.message_start_time  # the earlier chunks, delivered


def test_stopping_early_ends_the_helper_thread(tmp_path: Path) -> None:
    path = _with_disorder_inside_chunks(tmp_path, CompressionType.ZSTD)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    it = mcap_chunks.messages_in_log_time(path, summary, None)
    assert it is not None
    before = set(threading.enumerate())
    next(it)
    helpers = [t for t in set(threading.enumerate()) - before if t.name.startswith("mcap-chunks")]
    assert len(helpers) == 1
    it.close()
    helpers[0].join(timeout=30)  # it finishes the chunk in flight, unwaited for, and ends
    assert not helpers[0].is_alive()


_CLOSED_IN_THE_HELPER = """
import sys, threading
from mcap.reader import make_reader
from formats import mcap_chunks
path = sys.argv[1]
from pathlib import Path
with open(path, "rb") as f:
    summary = make_reader(f).get_summary()
read_chunk_at, delivered, closed, calls = mcap_chunks._read_chunk_at, threading.Event(), \\
    threading.Event(), []

def read_and_close(*args):
    calls.append(1)
    if len(calls) == 2:  # chunk 1, read while chunk 0 is consumed
        delivered.wait()
        it.close()  # what the GC's finaliser does, in the helper, mid-read
        closed.set()
    return read_chunk_at(*args)

mcap_chunks._read_chunk_at = read_and_close
it = mcap_chunks.messages_in_log_time(Path(path), summary, None)
next(it)
delivered.set()
sys.exit(0 if closed.wait(timeout=20) else 3)
"""


def test_an_iterator_finalised_in_its_own_helper_thread_does_not_wait_on_itself(
        tmp_path: Path) -> None:
    """The cyclic GC finalises a generator abandoned in a reference cycle in whatever thread
    allocates: here, as it once did in the suite, the helper in the middle of the read that
    the iterator's clean-up would wait for. Closed from there, it must return. (In a child
    process: the helper of a wrong implementation never ends, and would hold this one.)"""
    import subprocess
    import sys

    path = _with_disorder_inside_chunks(tmp_path, CompressionType.ZSTD)
    root = Path(mcap_chunks.__file__).resolve().parents[1]
    try:
        done = subprocess.run([sys.executable, "-c", _CLOSED_IN_THE_HELPER, str(path)],
                              cwd=root, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("closing the iterator in its helper thread hung")
    assert done.returncode == 0, done.stderr


def test_without_the_library_s_chunk_parser_the_library_s_merge_is_used(tmp_path: Path,
                                                                        monkeypatch) -> None:
    import numpy as np

    from formats import records as r
    from formats.logreader import open_log
    from formats.logwriter import LogWriter

    chunked = _with_disorder_inside_chunks(tmp_path, CompressionType.ZSTD)
    assert _ours(chunked) is not None
    path = tmp_path / "poses.mcap"
    with LogWriter(path, "mcap") as w:
        for k in range(50):
            w.write("/pose", r.Pose(r.Header(1000 + k, "world"), np.full(3, float(k)),
                                    np.array([0.0, 0.0, 0.0, 1.0])), 1000 + k)

    def read() -> list[tuple[int, float]]:
        with open_log(path) as log:
            return [(m.t_ns, float(m.record.position[0])) for m in log.messages({"p": "/pose"})]

    fast = read()
    monkeypatch.setattr(mcap_chunks, "breakup_chunk", None)
    assert _ours(chunked) is None
    assert read() == fast and len(fast) == 50  # through the library's iter_messages
