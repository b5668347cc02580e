"""TF topics: duplicates and out-of-order stamps are judged per child frame."""

from __future__ import annotations

import numpy as np

from formats import records as r
from formats.logreader import open_log

S = 1_000_000_000
MS = 1_000_000


def _tf(*pairs: tuple[str, int], parent: str = "odom") -> r.TFMessage:
    """A TFMessage with one transform per (child frame, stamp ns)."""
    return r.TFMessage(tuple(
        r.Transform(r.Header(t, parent), child, np.array([float(i), 0.0, 0.0]),
                    np.array([0.0, 0.0, 0.0, 1.0])) for i, (child, t) in enumerate(pairs)))


# (topic, record, log time): /tf interleaves two child frames at shared stamps,
# /tf_static (stamp 0, as static publishers often write) is republished, then extended
TF_LOG = [
    ("/tf_static", _tf(("camera", 0), ("laser", 0), parent="base"), 500 * MS),  # used
    ("/tf", _tf(("camera", 1 * S)), 1000 * MS),                                # used
    ("/tf", _tf(("laser", 1 * S)), 1010 * MS),               # same stamp, other frame: used
    ("/tf", _tf(("camera", 2 * S), ("laser", 2 * S)), 2000 * MS),              # used
    ("/tf", _tf(("camera", 2 * S)), 2010 * MS),                                # duplicate
    ("/tf_static", _tf(("camera", 0), ("laser", 0), parent="base"), 2500 * MS),  # duplicate
    ("/tf_static", _tf(("imu", 0), parent="base"), 3000 * MS),  # new frame: used
    ("/tf", _tf(("camera", 1500 * MS)), 3600 * MS),          # older than camera@2 s: dropped
    ("/tf", _tf(("laser", 3 * S), ("camera", 1500 * MS)), 3700 * MS),  # laser is new: used
]


def _read(path, **kw):
    with open_log(path, **kw) as log:
        got = [(m.topic, m.index) for m in log.messages({"tf": "/tf", "tf_static": "/tf_static"})]
        return got, {t: s.as_dict() for t, s in log.stats.items()}


def test_tf_duplicates_are_per_child_frame(tmp_path, container, kit):
    fmt, kwargs, name = container
    path = kit.write_log(tmp_path / name, fmt, kwargs, TF_LOG)
    got, stats = _read(path)
    # header time: /tf_static falls back to log time (zero stamps), /tf uses the first stamp
    assert got == [("/tf_static", 0), ("/tf", 0), ("/tf", 1), ("/tf", 2), ("/tf_static", 2),
                   ("/tf", 5)]
    assert stats["/tf"] == {"read": 6, "used": 4, "duplicates": 1, "out_of_order": 1,
                            "bad": 0, "zero_stamp": 0, "gps_time": 0}
    assert stats["/tf_static"] == {"read": 3, "used": 2, "duplicates": 1, "out_of_order": 0,
                                   "bad": 0, "zero_stamp": 3, "gps_time": 0}


def test_tf_with_log_time_keeps_every_message(tmp_path, kit):
    path = kit.write_log(tmp_path / "tf.bag", "ros1", {}, TF_LOG)
    got, stats = _read(path, time_source="log")
    assert got == [("/tf_static", 0), ("/tf", 0), ("/tf", 1), ("/tf", 2), ("/tf", 3),
                   ("/tf_static", 1), ("/tf_static", 2), ("/tf", 4), ("/tf", 5)]
    assert stats["/tf"]["used"] == 6 and stats["/tf_static"]["used"] == 3
    assert stats["/tf"]["duplicates"] == stats["/tf"]["out_of_order"] == 0


def test_non_tf_topic_still_drops_equal_stamps(tmp_path, kit):
    pose = lambda t: r.Pose(r.Header(t, "world"), np.zeros(3), np.array([0, 0, 0, 1.0]))  # noqa: E731
    path = kit.write_log(tmp_path / "p.mcap", "mcap", {},
                         [("/mocap/pose", pose(S), S), ("/mocap/pose", pose(S), S + 1)])
    with open_log(path) as log:
        assert [m.index for m in log.messages({"ground_truth": "/mocap/pose"})] == [0]
        assert log.stats["/mocap/pose"].duplicates == 1


def test_frame_repeated_inside_one_message_keeps_its_newest_stamp(tmp_path, kit):
    msgs = [("/tf_static", _tf(("laser", 0)), 0),
            ("/tf", _tf(("camera", 3 * S), ("camera", 2500 * MS)), 1 * S),
            ("/tf", _tf(("camera", 2800 * MS)), 3 * S)]  # older than camera@3 s
    path = kit.write_log(tmp_path / "rep.mcap", "mcap", {}, msgs)
    got, stats = _read(path, reorder_window_s=0.0)  # no buffer: delivered in log order
    assert got == [("/tf_static", 0), ("/tf", 0)] and stats["/tf"]["out_of_order"] == 1
