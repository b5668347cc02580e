"""Shared builders for log-reading tests: one record of every supported type."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from formats import records as r

# (fmt, LogWriter kwargs) for every container kind the reader supports
CONTAINERS = [
    pytest.param(("mcap", {"mcap_encoding": "cdr"}, "log.mcap"), id="mcap-cdr"),
    pytest.param(("mcap", {"mcap_encoding": "ros1"}, "log.mcap"), id="mcap-ros1"),
    pytest.param(("ros1", {}, "log.bag"), id="ros1"),
    pytest.param(("ros2", {"ros2_storage": "mcap"}, "bag2"), id="ros2-mcap"),
    pytest.param(("ros2", {"ros2_storage": "sqlite3"}, "bag2"), id="ros2-sqlite3"),
]

Q = np.array([0.1, -0.2, 0.3, np.sqrt(1 - 0.14)])


def hdr(t_ns: int, frame: str = "base_link") -> r.Header:
    return r.Header(t_ns, frame)


def one_of_each(t_ns: int, rng: np.random.Generator) -> dict[str, object]:
    """topic -> record, one per supported message type, values drawn from ``rng``."""
    h = hdr(t_ns)
    v = lambda n: rng.normal(size=n)  # noqa: E731
    cov = lambda n: rng.normal(size=(n, n))  # noqa: E731
    pose = r.Pose(hdr(t_ns, "world"), v(3), Q)
    tr = r.Transform(hdr(t_ns, "world"), "camera", v(3), Q)
    depth = np.round(rng.uniform(0.5, 4.0, size=(4, 5)) * 1000) / 1000
    depth[0, 0] = np.nan
    return {
        "/camera/depth/points": r.PointCloud(h, 1, 4, {
            "x": v(4).astype(np.float32), "y": v(4).astype(np.float32),
            "z": v(4).astype(np.float32), "rgb": np.arange(4, dtype=np.uint32)}, True),
        "/camera/depth/image_raw": r.DepthImage(h, "16UC1", depth.astype(np.float32)),
        "/camera/depth/camera_info": r.CameraInfo(
            h, 4, 5, "plumb_bob", v(5), np.array([[525.0, 0, 2.5], [0, 525.0, 2.0], [0, 0, 1]]),
            np.eye(3), rng.normal(size=(3, 4))),
        "/camera/image_raw": r.Image(h, "rgb8", rng.integers(0, 255, (3, 2, 3), dtype=np.uint8)),
        "/camera/image_raw/compressed": r.CompressedImage(h, "jpeg", bytes(range(40))),
        "/odom": r.Odometry(hdr(t_ns, "odom"), "base_link", v(3), Q, cov(6), v(3), v(3), cov(6)),
        "/cmd_vel_stamped": r.Twist(h, v(3), v(3)),
        "/imu/data": r.Imu(h, Q, cov(3), v(3), cov(3), v(3), cov(3)),
        "/gps/fix": r.NavSatFix(h, 0, 1, 45.5, 7.25, float("nan"), cov(3), 2),
        "/scan": r.LaserScan(h, -1.0, 1.0, 0.5, 2.0**-13, 0.125, 0.0625, 30.0,  # float32-exact
                             np.array([1.0, np.inf, np.nan, 2.5, 3.0], np.float32),
                             np.arange(5, dtype=np.float32)),
        "/wheel_encoders": r.JointState(h, ("left_wheel", "right_wheel"), v(2), v(2), np.zeros(0)),
        "/sensor_head/joint_states": r.JointState(h, ("head_tilt",), v(1), np.zeros(0), np.zeros(0)),
        "/mocap/pose": pose,
        "/initialpose": r.PoseWithCovariance(hdr(t_ns, "map"), v(3), Q, cov(6)),
        "/mocap/transform": tr,
        "/tf": r.TFMessage((tr, r.Transform(hdr(t_ns, "camera"), "laser", v(3), Q))),
        "/tf_static": r.TFMessage((tr,)),
        "/path": r.Path(hdr(t_ns, "map"), (pose, r.Pose(hdr(t_ns + 1, "map"), v(3), Q))),
    }


def write_log(path: Path, fmt: str, kwargs: dict, messages: list[tuple[str, object, int]],
              **layouts: object) -> Path:
    from formats.logwriter import LogWriter

    with LogWriter(path, fmt, **kwargs) as w:
        for topic, rec, t in messages:
            w.write(topic, rec, t_ns=t, layout=layouts.get(topic.strip("/").replace("/", "_")))
    return path


def assert_same(a: object, b: object, where: str = "") -> None:
    """Exact equality of records (NaN == NaN, arrays by value and dtype)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a_, b_ = np.asarray(a), np.asarray(b)
        assert a_.shape == b_.shape, where
        np.testing.assert_array_equal(a_, b_, err_msg=where)
        return
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
        return
    if isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
        return
    if hasattr(a, "__dataclass_fields__"):
        assert type(a) is type(b), f"{where}: {type(a)} vs {type(b)}"
        for k in a.__dataclass_fields__:
            assert_same(getattr(a, k), getattr(b, k), f"{where}.{k}")
        return
    if isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b), where
        return
    assert a == b, f"{where}: {a!r} != {b!r}"


@pytest.fixture(params=CONTAINERS)
def container(request: pytest.FixtureRequest) -> tuple[str, dict, str]:
    """(fmt, LogWriter kwargs, file name) for each container kind."""
    return request.param


@pytest.fixture
def kit() -> SimpleNamespace:
    """The builders above, for test modules (importlib import mode has no conftest imports)."""
    return SimpleNamespace(one_of_each=one_of_each, write_log=write_log, assert_same=assert_same,
                           hdr=hdr, Q=Q)
