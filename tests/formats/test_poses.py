"""formats.poses: the one definition of a message that holds a pose, and its users."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from formats import records as r
from formats.decode import DECODERS
from formats.encode import MSGTYPES
from formats.errors import DataError, UsageError
from formats.groundtruth import read_log_trajectory
from formats.logreader import open_log
from formats.logwriter import LogWriter
from formats.poses import POSE_MSGTYPES, StampedPose, holds_pose, pose_matrix, poses_of
from formats.roles import ROLES

S = 1_000_000_000
RNG = np.random.default_rng(7)


def _quat() -> np.ndarray:
    return Rotation.random(random_state=RNG).as_quat()


def _expected(xyz: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """``(4, 4)`` built independently of formats.poses (scipy normalises the quaternion)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    T[:3, 3] = xyz
    return T


def _pose(t_ns: int, frame: str = "map", xyz: np.ndarray | None = None) -> r.Pose:
    return r.Pose(r.Header(t_ns, frame), RNG.normal(size=3) if xyz is None else xyz, _quat())


def _single_pose_records() -> list[tuple[object, str, np.ndarray, np.ndarray, np.ndarray | None]]:
    """(record, child frame, xyz, quat, cov) for every type holding exactly one pose."""
    p, q, c = RNG.normal(size=3), _quat(), RNG.normal(size=(6, 6))
    p2, q2, c2 = RNG.normal(size=3), _quat(), RNG.normal(size=(6, 6))
    p3, q3 = RNG.normal(size=3), _quat()
    p4, q4 = RNG.normal(size=3), _quat()
    return [
        (r.Pose(r.Header(5, "world"), p4, q4), "", p4, q4, None),
        (r.PoseWithCovariance(r.Header(5, "world"), p, q, c), "", p, q, c),
        (r.Transform(r.Header(5, "world"), "base", p3, q3), "base", p3, q3, None),
        (r.Odometry(r.Header(5, "world"), "base", p2, q2, c2, np.zeros(3), np.zeros(3),
                    np.eye(6)), "base", p2, q2, c2),
    ]


@pytest.mark.parametrize("case", _single_pose_records(),
                         ids=["PoseStamped", "PoseWithCovarianceStamped", "TransformStamped",
                              "Odometry"])
def test_single_pose_records(case) -> None:
    rec, child, xyz, quat, cov = case
    assert holds_pose(rec)
    (got,) = poses_of(rec)
    assert isinstance(got, StampedPose)
    assert (got.stamp_ns, got.parent, got.child) == (5, "world", child)
    np.testing.assert_array_equal(got.xyz, xyz)
    np.testing.assert_array_equal(got.quat_xyzw, quat)
    if cov is None:
        assert got.cov is None
    else:
        assert got.cov is not None and got.cov.shape == (6, 6)
        np.testing.assert_array_equal(got.cov, cov)
    np.testing.assert_allclose(pose_matrix(rec), _expected(xyz, quat), atol=1e-12)


def test_pose_matrix_normalises_the_quaternion() -> None:
    q = _quat()
    rec = r.Pose(r.Header(1, "map"), np.array([1.0, 2.0, 3.0]), 3.0 * q)
    T = pose_matrix(rec)
    np.testing.assert_allclose(T, _expected(np.array([1.0, 2.0, 3.0]), q), atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    with pytest.raises(DataError, match="quaternion"):
        pose_matrix(r.Pose(r.Header(1, "map"), np.zeros(3), np.zeros(4)))


def test_tf_message_holds_each_transform() -> None:
    a = r.Transform(r.Header(10, "odom"), "base", RNG.normal(size=3), _quat())
    b = r.Transform(r.Header(11, "base"), "camera", RNG.normal(size=3), _quat())
    rec = r.TFMessage((a, b))
    assert holds_pose(rec)
    got = poses_of(rec)
    assert [(p.stamp_ns, p.parent, p.child, p.cov) for p in got] == [
        (10, "odom", "base", None), (11, "base", "camera", None)]
    for p, tf in zip(got, (a, b)):
        np.testing.assert_array_equal(p.xyz, tf.translation)
        np.testing.assert_array_equal(p.quat_xyzw, tf.quat_xyzw)
        np.testing.assert_allclose(pose_matrix(tf), _expected(tf.translation, tf.quat_xyzw),
                                   atol=1e-12)
    with pytest.raises(UsageError, match="TFMessage"):
        pose_matrix(rec)  # several poses: not one matrix
    assert poses_of(r.TFMessage(())) == []


def test_path_stamps_own_and_header_fallback() -> None:
    own = _pose(7 * S, "odom")
    unstamped = r.Pose(r.Header(0, ""), RNG.normal(size=3), _quat())
    last = _pose(9 * S, "odom")
    rec = r.Path(r.Header(8 * S, "map"), (own, unstamped, last))
    assert holds_pose(rec)
    got = poses_of(rec)
    assert [(p.stamp_ns, p.parent, p.child, p.cov) for p in got] == [
        (7 * S, "odom", "", None), (8 * S, "map", "", None), (9 * S, "odom", "", None)]
    for p, src in zip(got, (own, unstamped, last)):
        np.testing.assert_array_equal(p.xyz, src.position)
        np.testing.assert_array_equal(p.quat_xyzw, src.quat_xyzw)
    np.testing.assert_allclose(pose_matrix(rec), _expected(last.position, last.quat_xyzw),
                               atol=1e-12)  # the last pose of the Path
    empty = r.Path(r.Header(8 * S, "map"), ())
    assert holds_pose(empty) and poses_of(empty) == []
    with pytest.raises(UsageError, match="Path"):
        pose_matrix(empty)


def test_records_without_a_pose() -> None:
    imu = r.Imu(r.Header(1, "imu"), np.array([0, 0, 0, 1.0]), np.eye(3), np.zeros(3),
                np.eye(3), np.zeros(3), np.eye(3))
    twist = r.Twist(r.Header(1, "base"), np.zeros(3), np.zeros(3))
    for rec in (imu, twist, "not a record"):
        assert not holds_pose(rec)
        with pytest.raises(UsageError, match=type(rec).__name__):
            poses_of(rec)
        with pytest.raises(UsageError, match=type(rec).__name__):
            pose_matrix(rec)


def test_pose_msgtypes_match_the_codecs() -> None:
    assert set(POSE_MSGTYPES) == {
        "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
        "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry", "nav_msgs/msg/Path",
        "tf2_msgs/msg/TFMessage"}
    assert len(POSE_MSGTYPES) == 6
    assert all(mt in DECODERS for mt in POSE_MSGTYPES)
    pose_types = {t for t, mt in MSGTYPES.items() if mt in POSE_MSGTYPES}
    assert pose_types == {r.Pose, r.PoseWithCovariance, r.Transform, r.Odometry, r.Path,
                          r.TFMessage}
    gt = ROLES["ground_truth"].msgtypes
    assert set(gt) == set(POSE_MSGTYPES) - {"tf2_msgs/msg/TFMessage"}


# --------------------------------------------------------------------------- logs


def _write(path, messages, fmt="mcap"):
    with LogWriter(path, fmt) as w:
        for topic, rec, t in messages:
            w.write(topic, rec, t_ns=t)
    return path


def test_pose_with_covariance_is_ground_truth(tmp_path) -> None:
    cov = np.diag([0.01, 0.02, 0.03, 0.001, 0.002, 0.003])
    msgs = []
    for i in range(5):
        t = S + i * 100_000_000
        msgs.append(("/robot/pose", r.PoseWithCovariance(
            r.Header(t, "map"), np.array([i, 0.0, 0.0]), np.array([0, 0, 0, 1.0]), cov), t))
        msgs.append(("/tf", r.TFMessage((r.Transform(r.Header(t, "map"), "base", np.zeros(3),
                                                     np.array([0, 0, 0, 1.0])),)), t))
        msgs.append(("/plan", r.Path(r.Header(t, "map"), (_pose(t),)), t))  # not named like GT
    path = _write(tmp_path / "pwc.mcap", msgs)
    with open_log(path) as log:
        assert log.resolve_roles(["ground_truth"]) == {"ground_truth": "/robot/pose"}
    traj = read_log_trajectory(path, None)  # the ground_truth role
    np.testing.assert_array_equal(traj.xyz[:, 0], np.arange(5.0))
    assert traj.frame_id == "map" and traj.cov is not None
    np.testing.assert_array_equal(traj.cov, np.broadcast_to(cov, (5, 6, 6)))


@pytest.mark.parametrize("fmt,name", [("mcap", "p.mcap"), ("ros1", "p.bag"), ("ros2", "p2")])
def test_growing_republished_path_gives_each_pose_once(tmp_path, fmt, name) -> None:
    xyz = RNG.normal(size=(6, 3))
    poses = [r.Pose(r.Header(S + k * 100_000_000, "map"), xyz[k], _quat()) for k in range(6)]
    msgs = []
    for n in (1, 2, 2, 4, 6):  # republished as it grows (once unchanged, once by two poses)
        t = poses[n - 1].header.stamp_ns + 1
        msgs.append(("/ground_truth/path", r.Path(r.Header(t, "map"), tuple(poses[:n])), t))
    path = _write(tmp_path / name, msgs, fmt)
    with open_log(path) as log:
        assert log.resolve_roles(["ground_truth"]) == {"ground_truth": "/ground_truth/path"}
    traj = read_log_trajectory(path, None)
    np.testing.assert_array_equal(traj.t_ns, [p.header.stamp_ns for p in poses])
    np.testing.assert_allclose(traj.xyz, xyz)
    want = np.array([p.quat_xyzw for p in poses])
    np.testing.assert_allclose(np.abs(np.sum(traj.quat_xyzw * want, axis=1)), 1.0, atol=1e-12)
    assert traj.frame_id == "map" and traj.cov is None


def test_path_pose_without_stamp_takes_the_path_stamp(tmp_path) -> None:
    msgs = []
    for i in range(4):  # each republish adds one unstamped pose: stamped with the Path's
        t = S + i * 100_000_000
        own = tuple(r.Pose(r.Header(S + k * 100_000_000, "map"), np.array([k, 0.0, 0.0]),
                           np.array([0, 0, 0, 1.0])) for k in range(i))
        new = r.Pose(r.Header(0, ""), np.array([i, 0.0, 0.0]), np.array([0, 0, 0, 1.0]))
        msgs.append(("/mocap/path", r.Path(r.Header(t, "map"), (*own, new)), t))
    traj = read_log_trajectory(_write(tmp_path / "u.mcap", msgs), "/mocap/path")
    np.testing.assert_array_equal(traj.t_ns, S + np.arange(4) * 100_000_000)
    np.testing.assert_array_equal(traj.xyz[:, 0], np.arange(4.0))


def test_non_pose_topic_is_a_usage_error(tmp_path) -> None:
    imu = r.Imu(r.Header(S, "imu"), np.array([0, 0, 0, 1.0]), np.eye(3), np.zeros(3),
                np.eye(3), np.zeros(3), np.eye(3))
    path = _write(tmp_path / "imu.mcap", [("/imu", imu, S)])
    with pytest.raises(UsageError, match=r"topic /imu: Imu messages hold no pose"):
        read_log_trajectory(path, "/imu")
