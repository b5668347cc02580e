"""Bad input: each gets the right exception class and a message naming file, topic, index."""

from __future__ import annotations

import re

import numpy as np
import pytest
from mcap.reader import make_reader

from formats import records as r
from formats.encode import encode_pointcloud
from formats.errors import LogFormatError, UsageError
from formats.logreader import open_log
from formats.logwriter import LogWriter


def _pose(t_ns: int, x: float = 0.0) -> r.Pose:
    return r.Pose(r.Header(t_ns, "world"), np.array([x, 0.0, 0.0]), np.array([0, 0, 0, 1.0]))


def _poses(path, fmt="mcap", n=400, **kw):
    with LogWriter(path, fmt, **kw) as w:
        for i in range(n):
            w.write("/mocap/pose", _pose(1_000 + i, float(i)))
            w.write("/filler", r.CompressedImage(r.Header(1_000 + i), "raw",
                                                 f"frame {i} ".encode() * 800))
    return path


def _read_all(path, **kw):
    with open_log(path, **kw) as log:
        return list(log.messages({"ground_truth": "/mocap/pose"})), log


def test_missing_path(tmp_path):
    with pytest.raises(UsageError, match=re.escape(f"{tmp_path / 'nope.bag'}: no such file")):
        open_log(tmp_path / "nope.bag")


def test_unknown_format_text_file(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("hello\n")
    with pytest.raises(UsageError, match="unknown log format"):
        open_log(p)
    (tmp_path / "folder").mkdir()
    with pytest.raises(UsageError, match="without metadata.yaml"):
        open_log(tmp_path / "folder")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_ros2_bag_that_lost_its_metadata_says_what_to_do(tmp_path, storage):
    """``ros2 bag record`` writes metadata.yaml when the recording ends cleanly; a killed one
    leaves the storage files alone. MCAP storage describes itself: the file is named, and
    read as it stands; sqlite3 needs ``ros2 bag reindex``."""
    bag = _poses(tmp_path / "b", "ros2", n=5, ros2_storage=storage)
    (bag / "metadata.yaml").unlink()
    with pytest.raises(UsageError) as exc:
        open_log(bag)
    msg = str(exc.value)
    assert "without metadata.yaml" in msg and "did not end cleanly" in msg
    if storage == "mcap":
        (inner,) = bag.glob("*.mcap")
        assert f"pass its storage file {inner}" in msg
        got, _ = _read_all(inner)
        assert [m.record.position[0] for m in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    else:
        assert f"`ros2 bag reindex {bag}`" in msg


def test_an_unindexed_ros1_bag_names_the_reindex_command(tmp_path):
    p = _poses(tmp_path / "t.bag", "ros1", n=5)
    data = bytearray(p.read_bytes())
    at = data.find(b"index_pos=") + len(b"index_pos=")
    data[at:at + 8] = bytes(8)  # what a recording killed before it wrote its index leaves
    p.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match=re.escape(f"`rosbag reindex {p}`")):
        _read_all(p)


@pytest.mark.parametrize("fmt,name,kw", [
    ("mcap", "t.mcap", {}), ("ros1", "t.bag", {}),
    ("ros2", "t2", {"ros2_storage": "mcap"}), ("ros2", "t2", {"ros2_storage": "sqlite3"})])
def test_truncated(tmp_path, fmt, name, kw):
    p = _poses(tmp_path / name, fmt, **kw)
    storage = _storage(p)
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogFormatError, match=re.escape(str(p))) as exc:
        _read_all(p)
    assert exc.value.exit_code == 3
    assert "\n" not in str(exc.value)


def test_a_ros1_bag_cut_short_says_how_to_rebuild_its_index(tmp_path):
    p = _poses(tmp_path / "cut.bag", "ros1")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(LogFormatError, match=re.escape(f"`rosbag reindex {p}`")) as exc:
        _read_all(p)
    assert exc.value.exit_code == 3


def test_a_ros2_mcap_bag_cut_short_is_read_up_to_the_cut(tmp_path, caplog):
    """rosbags cannot open a bag whose MCAP storage lost its summary; the storage file itself
    is read up to the cut (as a plain MCAP file is), with a warning naming it."""
    p = _poses(tmp_path / "cut2", "ros2", ros2_storage="mcap")
    storage = _storage(p)
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) * 2 // 3])
    got, log = _read_all(p, skip_bad=True)
    direct, _ = _read_all(storage, skip_bad=True)
    assert 0 < len(got) == len(direct) < 400
    assert [m.record.position[0] for m in got] == [float(i) for i in range(len(got))]
    assert log.read_error is not None
    assert any(f"reading its MCAP storage file {storage.name} directly" in rec.getMessage()
               for rec in caplog.records)
    with pytest.raises(LogFormatError, match=re.escape(str(storage))):
        _read_all(p)


def _chunk_middle(p) -> int:
    """Byte offset in the middle of the second MCAP chunk."""
    with p.open("rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    c = chunks[1]
    return c.chunk_start_offset + c.chunk_length // 2


def _storage(p):
    """The file holding a log's messages (the log itself, or a ROS 2 bag's storage file)."""
    return p if p.is_file() else next(f for f in p.iterdir() if f.suffix in (".mcap", ".db3"))


CORRUPTIBLE = [("mcap", "c.mcap", {}), ("ros1", "c.bag", {}),
               ("ros2", "c2", {"ros2_storage": "mcap"})]


def _corrupt_second_chunk(p, fmt):
    f = _storage(p)
    data = bytearray(f.read_bytes())
    mid = len(data) // 3 if fmt == "ros1" else _chunk_middle(f)  # the first chunk stays readable
    data[mid: mid + 64] = bytes(64)  # zero bytes inside a compressed chunk
    f.write_bytes(bytes(data))


@pytest.mark.parametrize("fmt,name,kw", CORRUPTIBLE)
def test_corrupt_chunk(tmp_path, fmt, name, kw):
    p = _poses(tmp_path / name, fmt, **kw)
    _corrupt_second_chunk(p, fmt)
    with pytest.raises(LogFormatError, match=re.escape(str(p))) as exc:
        _read_all(p)
    assert "region" in str(exc.value) and "\n" not in str(exc.value)


def test_corrupt_chunk_with_skip_bad_stops_and_records(tmp_path):
    """A ROS 2 bag (rosbags reads it): reading stops at the damaged chunk."""
    p = _poses(tmp_path / "c2", "ros2", ros2_storage="mcap")
    _corrupt_second_chunk(p, "ros2")
    got, log = _read_all(p, skip_bad=True)
    assert log.read_error is not None and "unreadable ROS 2 bag region" in log.read_error
    assert 0 < len(got) < 400
    assert log.stats["/mocap/pose"].used == len(got)


def test_a_damaged_mcap_chunk_is_skipped_and_reading_goes_on(tmp_path):
    """An indexed MCAP file: with skip_bad the damaged chunk is skipped and every other chunk
    is read (its summary indexes them); without, reading stops there."""
    p = _poses(tmp_path / "c.mcap")
    with p.open("rb") as f:
        summary = make_reader(f).get_summary()
    second = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[1]
    _corrupt_second_chunk(p, "mcap")
    got, log = _read_all(p, skip_bad=True)
    assert log.read_error is None
    assert len(log.skipped_regions) == 1
    assert f"unreadable MCAP chunk at byte {second.chunk_start_offset}" in log.skipped_regions[0]
    xs = [m.record.position[0] for m in got]
    lost = [i for i in range(400) if float(i) not in xs]
    t_lost = [1_000 + i for i in lost]
    assert lost and min(t_lost) >= second.message_start_time
    assert max(t_lost) <= second.message_end_time
    assert xs == sorted(xs) and len(xs) + len(lost) == 400
    with pytest.raises(LogFormatError, match="unreadable MCAP region"):
        _read_all(p)


def test_unknown_type_on_requested_topic(tmp_path):
    p = tmp_path / "u.mcap"
    with LogWriter(p, "mcap") as w:
        w.write_fields("/chatter", "std_msgs/msg/String", {"data": "hi"}, 5)
        w.write("/mocap/pose", _pose(5))
    with open_log(p) as log:
        with pytest.raises(LogFormatError, match=re.escape(
                f"{p}: topic /chatter: message type std_msgs/msg/String is not supported")):
            log.messages({"x": "/chatter"})
        assert len(list(log.messages({"ground_truth": "/mocap/pose"}))) == 1  # ignored otherwise


def _bad_cloud_log(path, width):
    cloud = r.PointCloud(r.Header(7, "cam"), 1, 4, {k: np.ones(4, np.float32) for k in "xyz"},
                         True)
    with LogWriter(path, "ros1") as w:
        w.write("/pts", cloud)
        fields = encode_pointcloud(cloud)
        fields["width"] = width  # row_step stays 48: data matches, width does not
        w.write_fields("/pts", "sensor_msgs/msg/PointCloud2", fields, 8)
    return path


@pytest.mark.parametrize("width", [5, 2**31])
def test_cloud_size_disagrees_with_data(tmp_path, width):
    p = _bad_cloud_log(tmp_path / "pc.bag", width)
    with open_log(p) as log:
        with pytest.raises(LogFormatError, match=re.escape(
                f"{p}: topic /pts message #1: PointCloud2 row_step 48 < width*point_step = "
                f"{width}*12")):
            list(log.messages({"depth_points": "/pts"}))


def test_cloud_data_shorter_than_declared(tmp_path):
    cloud = r.PointCloud(r.Header(7, "cam"), 2, 3, {k: np.ones((2, 3), np.float32)
                                                    for k in "xyz"}, True)
    fields = encode_pointcloud(cloud)
    fields["data"] = fields["data"][:-5]
    p = tmp_path / "short.mcap"
    with LogWriter(p, "mcap") as w:
        w.write_fields("/pts", "sensor_msgs/msg/PointCloud2", fields, 8)
    with open_log(p) as log, pytest.raises(LogFormatError, match=re.escape(
            "topic /pts message #0: PointCloud2 declares height*row_step = 2*36 = 72 bytes, "
            "data has 67")):
        list(log.messages({"depth_points": "/pts"}))


def test_nan_pose_is_an_error_and_skip_bad_counts_it(tmp_path):
    p = tmp_path / "nan.bag"
    with LogWriter(p, "ros1") as w:
        for i in range(4):
            w.write("/mocap/pose", _pose(10 + i, float("nan") if i == 2 else 1.0))
    with pytest.raises(LogFormatError, match=re.escape(
            f"{p}: topic /mocap/pose message #2: PoseStamped position holds NaN/inf")):
        _read_all(p)
    got, log = _read_all(p, skip_bad=True)
    assert [m.index for m in got] == [0, 1, 3]
    assert log.stats["/mocap/pose"].as_dict() == {"read": 4, "used": 3, "duplicates": 0,
                                                  "out_of_order": 0, "bad": 1, "zero_stamp": 0,
                                                  "gps_time": 0}


def test_bad_cloud_skipped_with_skip_bad(tmp_path):
    p = _bad_cloud_log(tmp_path / "pc.bag", 2**31)
    with open_log(p, skip_bad=True) as log:
        assert [m.index for m in log.messages({"depth_points": "/pts"})] == [0]
        assert log.stats["/pts"].bad == 1


def test_bad_options(tmp_path):
    p = _poses(tmp_path / "o.mcap", n=1)
    with pytest.raises(UsageError, match="time source"):
        open_log(p, time_source="wall")


@pytest.mark.parametrize("cut", [7, 300])
def test_sqlite3_storage_cut_by_a_few_bytes_is_damage(tmp_path, cut):
    """It still opens and lists its topics; the header's page count shows the cut, and reading
    stops with a data error after what the intact pages hold."""
    p = _poses(tmp_path / "s", "ros2", n=50, ros2_storage="sqlite3")
    with open_log(p) as log:
        assert log.damage is None
    db = _storage(p)
    db.write_bytes(db.read_bytes()[:-cut])
    with open_log(p) as log:
        assert log.damage is not None and "cut short" in log.damage and db.name in log.damage
