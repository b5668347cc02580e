"""LogWriter: identical inputs give identical bytes; a failed write leaves nothing behind."""

from __future__ import annotations

import numpy as np
import pytest

from formats.logreader import open_log
from formats.logwriter import LogWriter


def _tree_bytes(path):
    if path.is_file():
        return {path.name: path.read_bytes()}
    return {p.relative_to(path).as_posix(): p.read_bytes() for p in sorted(path.rglob("*"))}


def _write(kit, path, fmt, kwargs):
    recs = [(t, rec, None) for k in range(3)
            for t, rec in kit.one_of_each(1_000_000_000 + k, np.random.default_rng(k)).items()]
    return kit.write_log(path, fmt, kwargs, recs)


def test_same_records_give_identical_bytes(tmp_path, container, kit):
    fmt, kwargs, name = container
    a = _write(kit, tmp_path / "a" / name, fmt, kwargs)
    b = _write(kit, tmp_path / "b" / name, fmt, kwargs)
    ta, tb = _tree_bytes(a), _tree_bytes(b)
    assert ta and ta == tb
    c = kit.write_log(tmp_path / "c" / name, fmt, kwargs,
                      [("/odom", kit.one_of_each(5, np.random.default_rng(9))["/odom"], None)])
    assert _tree_bytes(c) != ta  # the comparison can tell logs apart


def test_failed_write_leaves_nothing(tmp_path, container, kit):
    fmt, kwargs, name = container
    target = tmp_path / name
    with pytest.raises(ZeroDivisionError):
        with LogWriter(target, fmt, **kwargs) as w:
            w.write("/odom", kit.one_of_each(5, np.random.default_rng(0))["/odom"])
            raise ZeroDivisionError("a failure inside the block")
    assert list(tmp_path.iterdir()) == []


def test_replaces_existing_target_and_defaults_log_time(tmp_path, container, kit):
    fmt, kwargs, name = container
    recs = kit.one_of_each(123_456_789, np.random.default_rng(0))
    kit.write_log(tmp_path / name, fmt, kwargs, [("/odom", recs["/odom"], None)])
    kit.write_log(tmp_path / name, fmt, kwargs, [("/tf", recs["/tf"], None)])
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    with open_log(tmp_path / name) as log:
        assert [(t.name, t.first_log_ns) for t in log.topics] == [("/tf", 123_456_789)]


def test_one_topic_one_type(tmp_path, kit):
    recs = kit.one_of_each(5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="topic /odom holds nav_msgs/msg/Odometry"):
        with LogWriter(tmp_path / "x.mcap") as w:
            w.write("/odom", recs["/odom"])
            w.write("/odom", recs["/imu/data"])
    assert not (tmp_path / "x.mcap").exists()
