"""Values through every decoding backend: NaN/inf rules per type, sizes checked before
allocation, CompressedImage colour and mono."""

from __future__ import annotations

import dataclasses
import re

import cv2
import numpy as np
import pytest

from formats import records as r
from formats.decode import DecodeError, decode_compressed
from formats.encode import encode_pointcloud, encode_record
from formats.errors import LogFormatError
from formats.logreader import open_log
from formats.logwriter import LogWriter

# the three decoding paths: mcap_ros2 objects, mcap_ros1 objects, rosbags dataclasses
BACKENDS = [pytest.param(("mcap", {"mcap_encoding": "cdr"}, "v.mcap"), id="mcap-cdr"),
            pytest.param(("mcap", {"mcap_encoding": "ros1"}, "v.mcap"), id="mcap-ros1"),
            pytest.param(("ros1", {}, "v.bag"), id="ros1")]
NAN, INF = float("nan"), float("inf")
Q = np.array([0.0, 0.0, 0.0, 1.0])
H = r.Header(5, "base")


def _with(a: np.ndarray, index: int, value: float) -> np.ndarray:
    out = np.array(a, dtype=np.float64)
    out.flat[index] = value
    return out


def _pose(x: float = 0.0) -> r.Pose:
    return r.Pose(r.Header(5, "world"), _with(np.zeros(3), 0, x), Q)


def _tr(child: str, rot_w: float = 1.0) -> r.Transform:
    return r.Transform(r.Header(5, "world"), child, np.ones(3), _with(Q, 3, rot_w))


ODOM = r.Odometry(r.Header(5, "odom"), "base", np.zeros(3), Q, np.eye(6), np.zeros(3),
                  np.zeros(3), np.eye(6))
IMU = r.Imu(H, Q, np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), np.eye(3))
FIX = r.NavSatFix(H, 0, 1, 45.0, 7.0, 200.0, np.eye(3), 2)
SCAN = r.LaserScan(H, -1.0, 1.0, 0.5, 0.0, 0.125, 0.0625, 30.0,  # float32-exact limits
                   np.ones(5, np.float32), np.ones(5, np.float32))
JOINTS = r.JointState(H, ("left_wheel", "right_wheel"), np.zeros(2), np.zeros(2), np.zeros(0))
INFO = r.CameraInfo(H, 4, 5, "plumb_bob", np.zeros(5), np.eye(3), np.eye(3), np.zeros((3, 4)))
rep = dataclasses.replace

# case id -> (good record, record with a NaN/inf where it is invalid, message fragment)
INVALID: dict[str, tuple[object, object, str]] = {
    "odom_position": (ODOM, rep(ODOM, position=_with(ODOM.position, 1, NAN)),
                      "Odometry pose position holds NaN/inf"),
    "odom_quat": (ODOM, rep(ODOM, quat_xyzw=_with(Q, 0, INF)),
                  "Odometry pose orientation holds NaN/inf"),
    "odom_pose_cov": (ODOM, rep(ODOM, pose_cov=_with(ODOM.pose_cov, 7, NAN)),
                      "Odometry pose covariance holds NaN/inf"),
    "odom_linear": (ODOM, rep(ODOM, linear=_with(ODOM.linear, 2, -INF)),
                    "Odometry linear velocity holds NaN/inf"),
    "odom_angular": (ODOM, rep(ODOM, angular=_with(ODOM.angular, 0, NAN)),
                     "Odometry angular velocity holds NaN/inf"),
    "odom_twist_cov": (ODOM, rep(ODOM, twist_cov=_with(ODOM.twist_cov, 35, INF)),
                       "Odometry twist covariance holds NaN/inf"),
    "twist": (r.Twist(H, np.zeros(3), np.zeros(3)),
              r.Twist(H, np.zeros(3), _with(np.zeros(3), 2, NAN)), "Twist angular holds NaN/inf"),
    "imu_accel": (IMU, rep(IMU, linear_acceleration=_with(np.zeros(3), 2, INF)),
                  "Imu linear acceleration holds NaN/inf"),
    "imu_gyro": (IMU, rep(IMU, angular_velocity=_with(np.zeros(3), 0, NAN)),
                 "Imu angular velocity holds NaN/inf"),
    "imu_quat": (IMU, rep(IMU, quat_xyzw=_with(Q, 3, NAN)), "Imu orientation holds NaN/inf"),
    "imu_cov": (IMU, rep(IMU, orientation_cov=_with(np.eye(3), 4, NAN)),
                "Imu orientation covariance holds NaN/inf"),
    "fix_latlon": (FIX, rep(FIX, latitude_deg=INF), "NavSatFix position is infinite"),
    "fix_altitude": (FIX, rep(FIX, altitude_m=INF), "NavSatFix position is infinite"),
    "fix_cov": (FIX, rep(FIX, position_cov=_with(np.eye(3), 0, INF)),
                "NavSatFix covariance is infinite"),
    "scan_limits": (SCAN, rep(SCAN, angle_increment=NAN), "LaserScan angle_increment is nan"),
    "scan_range_min": (SCAN, rep(SCAN, range_min=INF), "LaserScan range_min is inf"),
    "scan_range_max_nan": (SCAN, rep(SCAN, range_max=NAN), "LaserScan range_max is nan"),
    "joint_velocity": (JOINTS, rep(JOINTS, velocity=_with(np.zeros(2), 1, INF)),
                       "JointState velocity holds NaN/inf"),
    "joint_position": (JOINTS, rep(JOINTS, position=_with(np.zeros(2), 0, NAN)),
                       "JointState position holds NaN/inf"),
    "pose": (_pose(), _pose(NAN), "PoseStamped position holds NaN/inf"),
    "pose_cov": (r.PoseWithCovariance(H, np.zeros(3), Q, np.eye(6)),
                 r.PoseWithCovariance(H, np.zeros(3), Q, _with(np.eye(6), 3, INF)),
                 "PoseWithCovariance covariance holds NaN/inf"),
    "transform": (_tr("cam"), rep(_tr("cam"), translation=_with(np.ones(3), 1, NAN)),
                  "Transform translation holds NaN/inf"),
    "tf": (r.TFMessage((_tr("a"), _tr("b"))), r.TFMessage((_tr("a"), _tr("b", INF))),
           "Transform rotation holds NaN/inf"),
    "path": (r.Path(H, (_pose(), _pose())), r.Path(H, (_pose(), _pose(NAN))),
             "PoseStamped position holds NaN/inf"),
    "camera_info_K": (INFO, rep(INFO, K=_with(np.eye(3), 2, NAN)), "CameraInfo K holds NaN/inf"),
    "camera_info_D": (INFO, rep(INFO, D=_with(np.zeros(5), 4, INF)),
                      "CameraInfo D holds NaN/inf"),
}

# NaN/inf where the message legitimately carries them: decoded unchanged
VALID: dict[str, object] = {
    "fix_no_fix": rep(FIX, status=-1, latitude_deg=NAN, longitude_deg=NAN),
    "fix_unknown_altitude_and_cov": rep(FIX, altitude_m=NAN, position_cov_type=0,
                                        position_cov=np.full((3, 3), NAN)),
    "scan_ranges": rep(SCAN, ranges=np.array([NAN, INF, -INF, 1.0, 0.0], np.float32),
                       intensities=np.array([NAN, 0, 1, 2, INF], np.float32)),
    # a scanner without a far limit (pointcloud_to_laserscan's default 1.8e308: +inf in float32)
    "scan_range_max_inf": rep(SCAN, range_max=INF),
    "cloud_points": r.PointCloud(H, 2, 2, {
        "x": np.array([[NAN, 1], [INF, 2]], np.float32),
        "y": np.array([[0, -INF], [1, 2]], np.float32),
        "z": np.array([[1, 1], [NAN, 3]], np.float32)}, False),
    "depth_32fc1": r.DepthImage(H, "32FC1", np.array([[NAN, 1.5], [2.0, NAN]], np.float32)),
}


@pytest.fixture(scope="module", params=BACKENDS)
def value_log(request, tmp_path_factory):
    fmt, kwargs, name = request.param
    path = tmp_path_factory.mktemp(request.node.name.replace("/", "_")) / name
    with LogWriter(path, fmt, **kwargs) as w:
        for case, (good, bad, _) in INVALID.items():
            w.write(f"/bad/{case}", good, t_ns=5)
            w.write(f"/bad/{case}", bad, t_ns=6)
        for case, rec in VALID.items():
            w.write(f"/ok/{case}", rec, t_ns=5)
    return path


@pytest.mark.parametrize("case", INVALID)
def test_nan_inf_where_invalid_names_topic_and_index(value_log, case):
    with open_log(value_log) as log, pytest.raises(LogFormatError, match=re.escape(
            f"{value_log}: topic /bad/{case} message #1: {INVALID[case][2]}")) as exc:
        list(log.messages({"x": f"/bad/{case}"}))
    assert exc.value.exit_code == 3


def test_skip_bad_counts_every_invalid_message(value_log, kit):
    with open_log(value_log, skip_bad=True) as log:
        got = list(log.messages({case: f"/bad/{case}" for case in INVALID}))
        stats = {t: s.as_dict() for t, s in log.stats.items()}
    assert sorted(m.topic for m in got) == sorted(f"/bad/{c}" for c in INVALID)
    assert all(m.index == 0 for m in got)
    for m in got:  # the good message comes through unchanged
        kit.assert_same(m.record, INVALID[m.topic.split("/")[-1]][0], m.topic)
    for case in INVALID:
        assert stats[f"/bad/{case}"] == {"read": 2, "used": 1, "duplicates": 0,
                                         "out_of_order": 0, "bad": 1, "zero_stamp": 0,
                                         "gps_time": 0}, case


def test_nan_inf_where_valid_is_kept(value_log, kit):
    with open_log(value_log) as log:
        got = {m.topic: m.record for m in log.messages({c: f"/ok/{c}" for c in VALID})}
    for case, rec in VALID.items():
        kit.assert_same(got[f"/ok/{case}"], rec, case)


# --- declared sizes against data -----------------------------------------------------------


def _write_fields_log(path, topic, msgtype, fields):
    with LogWriter(path, "mcap") as w:
        w.write_fields(topic, msgtype, fields, 8)
    return path


@pytest.mark.parametrize("height,row_step", [(2**31, 12), (2**32 - 1, 2**32 - 1)])  # uint32 max
def test_cloud_huge_declared_size_is_rejected_without_allocating(tmp_path, height, row_step):
    cloud = r.PointCloud(H, 1, 1, {k: np.ones(1, np.float32) for k in "xyz"}, True)
    fields = encode_pointcloud(cloud)
    fields.update(height=height, row_step=row_step)
    p = _write_fields_log(tmp_path / "c.mcap", "/pts", "sensor_msgs/msg/PointCloud2", fields)
    with open_log(p) as log, pytest.raises(LogFormatError, match=re.escape(
            f"topic /pts message #0: PointCloud2 declares height*row_step = {height}*{row_step} "
            f"= {height * row_step} bytes, data has 12")):
        list(log.messages({"depth_points": "/pts"}))


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1", "rgb8"])
@pytest.mark.parametrize("height", [3, 2**31])
def test_image_declared_size_disagrees_with_data(tmp_path, encoding, height):
    px = np.ones((4, 5), np.float32) if encoding == "32FC1" else (
        np.ones((4, 5, 3), np.uint8) if encoding == "rgb8" else None)
    rec = (r.Image(H, encoding, px) if encoding == "rgb8" else
           r.DepthImage(H, encoding, np.ones((4, 5), np.float32)))
    _, fields = encode_record(rec)
    fields["height"] = height
    step, n = fields["step"], len(fields["data"])
    p = _write_fields_log(tmp_path / "i.mcap", "/camera/depth/image_raw",
                          "sensor_msgs/msg/Image", fields)
    with open_log(p) as log, pytest.raises(LogFormatError, match=re.escape(
            f"topic /camera/depth/image_raw message #0: Image 5x{height} {encoding} with step "
            f"{step} needs {height * step} bytes")) as exc:
        list(log.messages({"depth_image": "/camera/depth/image_raw"}))
    assert f"data has {n}" in str(exc.value)


# --- CompressedImage -------------------------------------------------------------------------


def _compressed_log(tmp_path, images: dict[str, tuple[str, bytes]]):
    p = tmp_path / "ci.bag"
    with LogWriter(p, "ros1") as w:
        for topic, (fmt, data) in images.items():
            w.write(topic, r.CompressedImage(H, fmt, data))
    with open_log(p) as log:
        return {m.topic: m.record for m in log.messages({t: t for t in images})}


def test_compressed_colour_and_mono_from_a_log(tmp_path):
    rng = np.random.default_rng(11)
    bgr = rng.integers(0, 255, (8, 6, 3), dtype=np.uint8)
    bgra = rng.integers(0, 255, (8, 6, 4), dtype=np.uint8)
    mono8 = rng.integers(0, 255, (8, 6), dtype=np.uint8)
    mono16 = rng.integers(0, 65535, (8, 6), dtype=np.uint16)
    smooth = np.repeat(np.linspace(0, 250, 48, dtype=np.uint8).reshape(8, 6)[..., None], 3, 2)
    png = lambda a: cv2.imencode(".png", a)[1].tobytes()  # noqa: E731
    got = _compressed_log(tmp_path, {
        "/c/bgr": ("png", png(bgr)), "/c/bgra": ("png", png(bgra)),
        "/c/mono8": ("png", png(mono8)), "/c/mono16": ("png", png(mono16)),
        "/c/jpeg": ("jpeg", cv2.imencode(".jpg", smooth, [cv2.IMWRITE_JPEG_QUALITY, 95])[1]
                    .tobytes())})
    for topic, encoding, pixels in (("/c/bgr", "bgr8", bgr), ("/c/bgra", "bgra8", bgra),
                                    ("/c/mono8", "mono8", mono8),
                                    ("/c/mono16", "mono16", mono16)):
        img = decode_compressed(got[topic])
        assert img.encoding == encoding, topic
        assert img.pixels.dtype == pixels.dtype
        np.testing.assert_array_equal(img.pixels, pixels, err_msg=topic)
    jpeg = decode_compressed(got["/c/jpeg"])
    assert jpeg.encoding == "bgr8" and jpeg.pixels.shape == (8, 6, 3)
    assert np.abs(jpeg.pixels.astype(int) - smooth).max() <= 8  # lossy, smooth gradient


@pytest.mark.parametrize("data", [b"", b"\x89PNG\r\n\x1a\n garbage"])
def test_compressed_garbage_is_a_decode_error(data):
    with pytest.raises(DecodeError, match=r"CompressedImage \('png', \d+ bytes\) cannot"):
        decode_compressed(r.CompressedImage(H, "png", data))


# --- inconsistent messages -------------------------------------------------------------------

CLOUD2 = r.PointCloud(H, 1, 2, {"x": np.ones(2, np.float32), "y": np.ones(2, np.float32)}, True)


def _fields(record: object, **changes: object) -> tuple[str, dict]:
    msgtype, fields = encode_record(record)
    for key, value in changes.items():
        if key.startswith("pf"):  # pf<i>_<name>: a PointField attribute of field i
            i, name = key[2:].split("_", 1)
            fields["fields"][int(i)][name] = value
        else:
            fields[key] = value
    return msgtype, fields


INCONSISTENT = {
    "pointfield_datatype": (_fields(CLOUD2, pf1_datatype=9),
                            "PointCloud2 field 'y': unknown datatype 9"),
    "pointfield_offset": (_fields(CLOUD2, pf1_offset=6),
                          "PointCloud2 field 'y' (offset 6, count 1) does not fit point_step 8"),
    "pointfield_twice": (_fields(CLOUD2, pf1_name="x"), "PointCloud2 field 'x' appears twice"),
    "image_encoding": (_fields(r.Image(H, "mono8", np.zeros((2, 2), np.uint8)),
                               encoding="yuv422"), "Image encoding 'yuv422' not supported"),
    "scan_intensities": (_fields(rep(SCAN, intensities=np.ones(3, np.float32))),
                         "LaserScan has 5 ranges but 3 intensities"),
    "joint_names": (_fields(JOINTS, name=["left_wheel"]),
                    "JointState has 1 names but 2 position values"),
}


@pytest.mark.parametrize("case", INCONSISTENT)
def test_inconsistent_message_names_topic_and_index(tmp_path, case):
    (msgtype, fields), text = INCONSISTENT[case]
    p = _write_fields_log(tmp_path / "x.mcap", f"/x/{case}", msgtype, fields)
    with open_log(p) as log, pytest.raises(LogFormatError, match=re.escape(
            f"{p}: topic /x/{case} message #0: {text}")):
        list(log.messages({"x": f"/x/{case}"}))


def test_depth_to_cloud_checks_intrinsics():
    from formats.decode import depth_to_cloud

    depth = r.DepthImage(H, "16UC1", np.ones((4, 5), np.float32))
    with pytest.raises(DecodeError, match="depth image is 5x4 but CameraInfo says 6x4"):
        depth_to_cloud(depth, rep(INFO, width=6))
    with pytest.raises(DecodeError, match="non-positive focal lengths fx=0.0"):
        depth_to_cloud(depth, rep(INFO, K=np.diag([0.0, 1.0, 1.0])))


def test_organized_cloud_keeps_its_shape_in_every_container(tmp_path, container, kit):
    fmt, kwargs, name = container
    rng = np.random.default_rng(4)
    xyz = rng.normal(size=(3, 4, 3)).astype(np.float32)
    xyz[1, 2] = np.nan
    organized = r.PointCloud(H, 3, 4, {k: xyz[..., i] for i, k in enumerate("xyz")}, False)
    row = r.PointCloud(H, 1, 4, {k: xyz[0, :, i] for i, k in enumerate("xyz")}, True)
    path = kit.write_log(tmp_path / name, fmt, kwargs, [("/org", organized, 5), ("/row", row, 5)])
    with open_log(path) as log:
        got = {m.topic: m.record for m in log.messages({"a": "/org", "b": "/row"})}
    kit.assert_same(got["/org"], organized)
    kit.assert_same(got["/row"], row)
    assert got["/org"].xyz.shape == (3, 4, 3) and got["/row"].xyz.shape == (4, 3)
    np.testing.assert_array_equal(got["/org"].valid_mask(), np.isfinite(xyz).all(axis=-1))
