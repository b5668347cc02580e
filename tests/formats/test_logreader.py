"""Round trips through the real writers and readers, time ordering and accounting, roles."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from formats import records as r
from formats.decode import decode_compressed, depth_to_cloud
from formats.encode import CloudLayout, ImageLayout
from formats.errors import TopicError
from formats.logreader import open_log


def _all_roles(log) -> dict[str, str]:
    return {t.name: t.name for t in log.topics}


def test_every_type_round_trips_exactly(tmp_path, container, kit):
    fmt, kwargs, name = container
    rng = np.random.default_rng(7)
    written = [(t, rec, 1_000 + k) for k in range(2)
               for t, rec in kit.one_of_each(1_000_000_000 * (k + 1), rng).items()]
    path = kit.write_log(tmp_path / name, fmt, kwargs, written)
    with open_log(path) as log:
        assert log.format == fmt
        info = {t.name: t for t in log.topics}
        assert info["/odom"].msgtype == "nav_msgs/msg/Odometry"
        assert (info["/odom"].count, info["/odom"].first_log_ns, info["/odom"].last_log_ns) == \
            (2, 1_000, 1_001)
        got = list(log.messages(_all_roles(log)))
        stats = {t: s.as_dict() for t, s in log.stats.items()}
    assert len(got) == len(written)
    assert [m.t_ns for m in got] == sorted(m.t_ns for m in got)
    by_key = {(m.topic, m.index): m for m in got}
    for topic, rec, log_ns in written:
        k = log_ns - 1_000
        m = by_key[(topic, k)]
        assert m.log_ns == log_ns
        kit.assert_same(m.record, rec, topic)
    assert stats["/odom"] == {"read": 2, "used": 2, "duplicates": 0, "out_of_order": 0,
                              "bad": 0, "zero_stamp": 0, "gps_time": 0}


def test_ros2_mcap_storage_file_reads_as_plain_mcap(tmp_path, kit):
    rng = np.random.default_rng(1)
    recs = kit.one_of_each(5, rng)
    bag = kit.write_log(tmp_path / "bag2", "ros2", {"ros2_storage": "mcap"},
                        [("/odom", recs["/odom"], 5)])
    with open_log(bag / "bag2.mcap") as log:
        assert log.format == "mcap"
        (m,) = log.messages({"odom": "/odom"})
    kit.assert_same(m.record, recs["/odom"])


def _cloud(organized: bool, rng: np.random.Generator) -> r.PointCloud:
    shape = (3, 4) if organized else (7,)
    x = rng.normal(size=shape).astype(np.float32)
    x.flat[2] = np.nan  # an invalid point keeps its NaN
    return r.PointCloud(r.Header(10, "cam"), shape[0] if organized else 1, shape[-1], {
        "x": x, "y": rng.normal(size=shape).astype(np.float32),
        "z": rng.normal(size=shape).astype(np.float64),
        "ring": rng.integers(0, 60000, size=shape).astype(np.uint16),
        "i8": rng.integers(-100, 100, size=shape).astype(np.int8),
        "normal": rng.normal(size=shape + (3,)).astype(np.float32)}, False)


@pytest.mark.parametrize("bigendian", [False, True], ids=["le", "be"])
@pytest.mark.parametrize("organized", [False, True], ids=["unorganized", "organized"])
@pytest.mark.parametrize("padded", [False, True], ids=["packed", "padded"])
@pytest.mark.parametrize("fmt,kwargs", [("mcap", {}), ("ros1", {})])
def test_cloud_layouts(tmp_path, kit, bigendian, organized, padded, fmt, kwargs):
    cloud = _cloud(organized, np.random.default_rng(3))
    packed = 4 + 4 + 8 + 2 + 1 + 12
    layout = CloudLayout(is_bigendian=bigendian, point_step=packed + 5 if padded else None,
                         row_step=(packed + 5) * cloud.width + 3 if padded else None,
                         offsets={"x": 0, "y": 4, "z": 8, "ring": 16, "i8": 18, "normal": 19})
    path = kit.write_log(tmp_path / ("c.bag" if fmt == "ros1" else "c.mcap"), fmt, kwargs,
                         [("/pts", cloud, 10)], pts=layout)
    with open_log(path) as log:
        (m,) = log.messages({"depth_points": "/pts"})
    got = m.record
    kit.assert_same(got, cloud)
    assert got.xyz.shape == ((3, 4, 3) if organized else (7, 3))
    assert got.valid_mask().sum() == got.valid_mask().size - 1
    assert all(a.dtype.isnative for a in got.fields.values())


@pytest.mark.parametrize("encoding,pixels", [
    ("mono16", np.arange(12, dtype=np.uint16).reshape(3, 4) * 1000),
    ("bgra8", np.arange(48, dtype=np.uint8).reshape(3, 4, 4)),
    ("mono8", np.arange(12, dtype=np.uint8).reshape(3, 4)),
])
@pytest.mark.parametrize("bigendian", [False, True])
def test_image_step_padding_and_endianness(tmp_path, kit, encoding, pixels, bigendian):
    img = r.Image(r.Header(3, "cam"), encoding, pixels)
    path = kit.write_log(tmp_path / "i.mcap", "mcap", {}, [("/img", img, 3)],
                         img=ImageLayout(is_bigendian=bigendian, step=pixels[0].nbytes + 6))
    with open_log(path) as log:
        (m,) = log.messages({"image": "/img"})
    kit.assert_same(m.record, img)


@pytest.mark.parametrize("bigendian", [False, True])
def test_every_16uc1_value_decodes_to_its_metres(tmp_path, kit, bigendian):
    """All 65 536 millimetre values (a 256×256 image, padded rows, either byte order) give
    float32(mm) / 1000, and 0 gives NaN: the lookup table against the arithmetic."""
    mm = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    d16 = r.DepthImage(r.Header(1, "cam"), "16UC1", mm.astype(np.float32) / 1000)
    path = kit.write_log(tmp_path / "d.mcap", "mcap", {}, [("/d16", d16, 1)],
                         d16=ImageLayout(is_bigendian=bigendian, step=2 * 256 + 6))
    with open_log(path) as log:
        (m,) = log.messages({"a": "/d16"})
    exp = mm.astype(np.float32) / np.float32(1000)
    exp[0, 0] = np.nan
    assert m.record.depth_m.dtype == np.float32 and m.record.depth_m.flags.writeable
    np.testing.assert_array_equal(m.record.depth_m, exp)


def test_depth_encodings_and_back_projection(tmp_path, kit):
    mm = np.array([[0, 1000, 2500], [1234, 0, 65535]], dtype=np.uint16)
    metres_f = np.array([[0.0, 1.5, np.nan], [np.inf, -1.0, 2.0]], dtype=np.float32)
    d16 = r.DepthImage(r.Header(1, "cam"), "16UC1", mm.astype(np.float32) / 1000)
    d32 = r.DepthImage(r.Header(1, "cam"), "32FC1", metres_f)
    path = kit.write_log(tmp_path / "d.bag", "ros1", {}, [("/d16", d16, 1), ("/d32", d32, 1)])
    with open_log(path) as log:
        got = {m.topic: m.record for m in log.messages({"a": "/d16", "b": "/d32"})}
    exp16 = mm.astype(np.float32) / np.float32(1000)
    exp16[mm == 0] = np.nan
    np.testing.assert_array_equal(got["/d16"].depth_m, exp16)
    np.testing.assert_array_equal(got["/d32"].depth_m,
                                  np.array([[np.nan, 1.5, np.nan], [np.nan, np.nan, 2.0]],
                                           np.float32))
    K = np.array([[500.0, 0, 1.0], [0, 400.0, 0.5], [0, 0, 1]])
    info = r.CameraInfo(r.Header(1, "cam"), 2, 3, "plumb_bob", np.zeros(5), K, np.eye(3),
                        np.zeros((3, 4)))
    cloud = depth_to_cloud(got["/d16"], info)
    assert (cloud.height, cloud.width) == (2, 3) and not cloud.is_dense
    u, v, z = 2, 1, 65.535  # pixel (row 1, col 2)
    np.testing.assert_allclose(cloud.xyz[v, u], [(u - 1.0) * z / 500, (v - 0.5) * z / 400, z],
                               rtol=1e-6)
    assert np.isnan(cloud.xyz[0, 0]).all() and np.isnan(cloud.xyz[1, 1]).all()


def test_decode_compressed_png_matches_opencv():
    rng = np.random.default_rng(5)
    bgr = rng.integers(0, 255, (6, 7, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".png", bgr)
    assert ok
    img = decode_compressed(r.CompressedImage(r.Header(1, "cam"), "png", buf.tobytes()))
    assert img.encoding == "bgr8"
    np.testing.assert_array_equal(img.pixels, bgr)


def _pose(t_ns: int, x: float = 0.0) -> r.Pose:
    return r.Pose(r.Header(t_ns, "world"), np.array([x, 0.0, 0.0]), np.array([0, 0, 0, 1.0]))


def test_duplicates_out_of_order_and_zero_stamps(tmp_path, kit, caplog):
    s = 1_000_000_000
    # header stamps (log times increase by 1 s each): 1, 2, 2 (dup), 3, 0 (zero -> log 5 s),
    # 1.5 (older than the last delivered, beyond the 1 s window), 7
    stamps = [1 * s, 2 * s, 2 * s, 3 * s, 0, s + s // 2, 7 * s]
    msgs = [("/mocap/pose", _pose(t, i), (i + 1) * s) for i, t in enumerate(stamps)]
    path = kit.write_log(tmp_path / "s.mcap", "mcap", {}, msgs)
    with caplog.at_level(logging.WARNING), open_log(path) as log:
        got = list(log.messages({"ground_truth": "/mocap/pose"}))
        st = log.stats["/mocap/pose"].as_dict()
    assert [m.t_ns for m in got] == [1 * s, 2 * s, 3 * s, 5 * s, 7 * s]
    assert [m.index for m in got] == [0, 1, 3, 4, 6]
    assert st == {"read": 7, "used": 5, "duplicates": 1, "out_of_order": 1, "bad": 0,
                  "zero_stamp": 1, "gps_time": 0}
    text = caplog.text
    assert "duplicate" in text and "out-of-order" in text and "zero header stamps" in text
    with open_log(path, time_source="log") as log:
        assert [m.t_ns for m in log.messages({"gt": "/mocap/pose"})] == [(i + 1) * s
                                                                          for i in range(7)]


def test_reorders_across_topics_within_window(tmp_path, kit):
    ms = 1_000_000
    # log order differs from stamp order by up to 300 ms (transport delay), window 1 s
    msgs = [("/mocap/pose", _pose(100 * ms), 400 * ms), ("/odom_pose", _pose(150 * ms), 410 * ms),
            ("/mocap/pose", _pose(200 * ms), 420 * ms), ("/odom_pose", _pose(120 * ms), 430 * ms),
            ("/mocap/pose", _pose(300 * ms), 440 * ms)]
    path = kit.write_log(tmp_path / "o.bag", "ros1", {}, msgs)
    with open_log(path) as log:
        got = [(m.topic, m.t_ns // ms) for m in log.messages({"a": "/mocap/pose",
                                                               "b": "/odom_pose"})]
        stats = log.stats
    assert got == [("/mocap/pose", 100), ("/odom_pose", 120), ("/odom_pose", 150),
                   ("/mocap/pose", 200), ("/mocap/pose", 300)]
    assert stats["/odom_pose"].out_of_order == 0
    with open_log(path, reorder_window_s=0.0) as log:  # no buffer: 120 after 150 is dropped
        assert len(list(log.messages({"b": "/odom_pose"}))) == 1
        assert log.stats["/odom_pose"].out_of_order == 1


def test_reject_counts_as_bad(tmp_path, kit):
    path = kit.write_log(tmp_path / "j.mcap", "mcap", {}, [("/p", _pose(i + 1), i + 1)
                                                           for i in range(3)])
    with open_log(path) as log:
        for m in log.messages({"ground_truth": "/p"}):
            if m.index == 1:
                log.reject(m, "test")
        assert log.stats["/p"].as_dict()["used"] == 2 and log.stats["/p"].bad == 1


SIM_TOPICS = ["/camera/depth/points", "/camera/depth/image_raw", "/camera/depth/camera_info",
              "/odom", "/wheel_encoders", "/imu/data", "/gps/fix", "/camera/image_raw/compressed",
              "/scan", "/sensor_head/joint_states", "/mocap/pose", "/tf_static"]


@pytest.fixture
def sim_log(tmp_path, kit):
    recs = kit.one_of_each(1_000, np.random.default_rng(2))
    return kit.write_log(tmp_path / "sim.mcap", "mcap", {}, [(t, recs[t], 1_000)
                                                             for t in SIM_TOPICS])


def test_simulated_topics_resolve_unambiguously(sim_log):
    with open_log(sim_log) as log:
        roles = log.resolve_roles(
            ["depth_points", "depth_image", "camera_info", "image", "odom", "wheel_encoders",
             "imu", "gps", "scan", "head_joints", "ground_truth", "tf_static"], optional=["tf"])
    assert roles == {
        "depth_points": "/camera/depth/points", "depth_image": "/camera/depth/image_raw",
        "camera_info": "/camera/depth/camera_info", "image": "/camera/image_raw/compressed",
        "odom": "/odom", "wheel_encoders": "/wheel_encoders", "imu": "/imu/data",
        "gps": "/gps/fix", "scan": "/scan", "head_joints": "/sensor_head/joint_states",
        "ground_truth": "/mocap/pose", "tf_static": "/tf_static"}


def test_roles_missing_ambiguous_and_overrides(tmp_path, kit):
    recs = kit.one_of_each(1_000, np.random.default_rng(2))
    msgs = [("/front/points", recs["/camera/depth/points"], 1),
            ("/rear/points", recs["/camera/depth/points"], 1), ("/odom", recs["/odom"], 1)]
    path = kit.write_log(tmp_path / "amb.mcap", "mcap", {}, msgs)
    with open_log(path) as log:
        with pytest.raises(TopicError, match=r"role depth_points: ambiguous: /front/points, "
                                             r"/rear/points; choose with --topic"):
            log.resolve_roles(["depth_points"])
        with pytest.raises(TopicError, match="role imu: no topic of type sensor_msgs/msg/Imu"):
            log.resolve_roles(["odom", "imu"])
        assert log.resolve_roles(["odom"], optional=["imu"]) == {"odom": "/odom"}
    with open_log(path, topic_overrides={"depth_points": "/rear/points"}) as log:
        assert log.resolve_roles(["depth_points"]) == {"depth_points": "/rear/points"}
    with open_log(path, topic_overrides={"depth_points": "/nope"}) as log:
        with pytest.raises(TopicError, match=r"--topic depth_points=/nope: no such topic "
                                             r"\(log has /front/points, /odom, /rear/points\)"):
            log.resolve_roles(["depth_points"])
    with open_log(path, topic_overrides={"imu": "/odom"}) as log:
        with pytest.raises(TopicError, match="type nav_msgs/msg/Odometry, expected"):
            log.resolve_roles(["odom"], optional=["imu"])
