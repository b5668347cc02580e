"""Result MCAP: read back with mcap + mcap_ros2 and with rosbags; ROS covariance convention;
NavSatFix streams of geo tracks."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from formats.errors import DataError, UsageError
from formats.records import Trajectory
from formats.result_mcap import ros_covariances, write_result_mcap
from formats.track_io import GeoTrack

BODY_ORDER = ("roll", "pitch", "yaw", "x", "y", "z")
TO_ROS = [3, 4, 5, 0, 1, 2]  # ROS index i <- our index TO_ROS[i]


def estimate(rng: np.random.Generator, n: int, t0: int, frame: str = "body") -> Trajectory:
    t_ns = t0 + np.cumsum(rng.integers(1, 10**8, size=n)).astype(np.int64)
    a = rng.normal(size=(n, 6, 6)) * 0.1
    return Trajectory(t_ns=t_ns, xyz=rng.normal(size=(n, 3)),
                      quat_xyzw=Rotation.random(n, random_state=rng).as_quat(),
                      cov=a @ a.transpose(0, 2, 1), cov_frame=frame)


def messages_mcap(path: Path) -> list[tuple[str, int, object]]:
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(ch.topic, msg.log_time, decoded)
                for _, ch, msg, decoded in reader.iter_decoded_messages(log_time_order=False)]


def test_read_back_with_mcap(tmp_path: Path) -> None:
    rng = np.random.default_rng(30)
    trajs = {"iekf": estimate(rng, 40, 10**18), "mekf": estimate(rng, 25, 10**18 + 5)}
    path = tmp_path / "result.mcap"
    write_result_mcap(path, trajs, frame_id="map")
    msgs = messages_mcap(path)
    log_times = [t for _, t, _ in msgs]
    assert log_times == sorted(log_times)
    for name, traj in trajs.items():
        poses = [(t, m) for topic, t, m in msgs if topic == f"/scanloc/{name}/pose"]
        assert len(poses) == len(traj)
        ros_cov = ros_covariances(traj)
        for i, (t, m) in enumerate(poses):
            stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            assert t == stamp == traj.t_ns[i]
            assert m.header.frame_id == "map"
            p, q = m.pose.pose.position, m.pose.pose.orientation
            assert [p.x, p.y, p.z] == traj.xyz[i].tolist()
            assert [q.x, q.y, q.z, q.w] == traj.quat_xyzw[i].tolist()
            assert np.asarray(m.pose.covariance).tobytes() == ros_cov[i].tobytes()
        paths = [(t, m) for topic, t, m in msgs if topic == f"/scanloc/{name}/path"]
        assert len(paths) == 1
        t, m = paths[0]
        assert t == traj.t_ns[-1]
        assert len(m.poses) == len(traj)
        xyz = [[ps.pose.position.x, ps.pose.position.y, ps.pose.position.z] for ps in m.poses]
        assert xyz == traj.xyz.tolist()
        stamps = [ps.header.stamp.sec * 10**9 + ps.header.stamp.nanosec for ps in m.poses]
        assert stamps == traj.t_ns.tolist()


def test_read_back_with_rosbags(tmp_path: Path) -> None:
    rng = np.random.default_rng(31)
    traj = estimate(rng, 15, 123)
    path = tmp_path / "result.mcap"
    write_result_mcap(path, {"icp": traj})
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {"/scanloc/icp/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
                         "/scanloc/icp/path": "nav_msgs/msg/Path"}
        conns = [c for c in reader.connections if c.topic == "/scanloc/icp/pose"]
        got = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    assert len(got) == len(traj)
    cov = np.stack([g.pose.covariance.reshape(6, 6) for g in got])
    np.testing.assert_array_equal(cov, ros_covariances(traj))
    np.testing.assert_array_equal([[g.pose.pose.position.x, g.pose.pose.position.y,
                                    g.pose.pose.position.z] for g in got], traj.xyz)


def test_bytes_deterministic(tmp_path: Path) -> None:
    traj = estimate(np.random.default_rng(32), 30, 0)
    write_result_mcap(tmp_path / "a.mcap", {"iekf": traj})
    write_result_mcap(tmp_path / "b.mcap", {"iekf": traj})
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_body_covariance_closed_form() -> None:
    # yaw +90 deg: body x is world y, body y is world -x
    quat = Rotation.from_euler("z", 90, degrees=True).as_quat()[None]
    cov = np.diag([0.01, 0.04, 0.09, 1.0, 4.0, 9.0])[None]  # roll pitch yaw x y z
    traj = Trajectory(np.array([0]), np.zeros((1, 3)), quat, cov=cov)
    np.testing.assert_allclose(np.diag(ros_covariances(traj)[0]),
                               [4.0, 1.0, 9.0, 0.04, 0.01, 0.09], atol=1e-15)
    world = Trajectory(np.array([0]), np.zeros((1, 3)), quat, cov=cov, cov_frame="world")
    np.testing.assert_array_equal(np.diag(ros_covariances(world)[0]),
                                  [1.0, 4.0, 9.0, 0.01, 0.04, 0.09])


def test_body_covariance_matches_perturbed_samples() -> None:
    """Push body-frame error samples through the poses; their spread in ROS terms must match."""
    rng = np.random.default_rng(33)
    R_hat = Rotation.random(random_state=rng)
    a = rng.normal(size=(6, 6)) * 0.2
    xi = rng.multivariate_normal(np.zeros(6), a @ a.T, size=2000)  # (phi, rho) body frame
    R = R_hat * Rotation.from_rotvec(xi[:, :3])  # R = R_hat exp(phi)
    dp = R_hat.apply(xi[:, 3:])  # p - p_hat = R_hat rho
    dtheta = (R * R_hat.inv()).as_rotvec()  # R = exp(dtheta) R_hat
    expected = np.cov(np.hstack([dp, dtheta]).T)
    traj = Trajectory(np.array([0]), np.zeros((1, 3)), R_hat.as_quat()[None],
                      cov=np.cov(xi.T)[None])
    np.testing.assert_allclose(ros_covariances(traj)[0], expected, rtol=0, atol=1e-12)


def test_state_order_permutation_and_no_cov() -> None:
    rng = np.random.default_rng(34)
    a = rng.normal(size=(6, 6))
    cov = a @ a.T
    quat = np.array([[0.0, 0.0, 0.0, 1.0]])
    traj = Trajectory(np.array([0]), np.zeros((1, 3)), quat, cov=cov[None], cov_frame="world")
    np.testing.assert_array_equal(ros_covariances(traj)[0], cov[TO_ROS][:, TO_ROS])
    ros_named = Trajectory(np.array([0]), np.zeros((1, 3)), quat, cov=cov[None],
                           cov_order=("x", "y", "z", "rx", "ry", "rz"), cov_frame="world")
    np.testing.assert_array_equal(ros_covariances(ros_named)[0], cov)
    assert not ros_covariances(Trajectory(np.array([0]), np.zeros((1, 3)), quat)).any()


def test_bad_inputs(tmp_path: Path) -> None:
    traj = estimate(np.random.default_rng(35), 3, 0)
    with pytest.raises(UsageError, match="estimate name 'a/b'"):
        write_result_mcap(tmp_path / "r.mcap", {"a/b": traj})
    bad = Trajectory(traj.t_ns, traj.xyz, traj.quat_xyzw, cov=traj.cov, cov_frame="sensor")
    with pytest.raises(DataError, match="unknown covariance frame 'sensor'"):
        write_result_mcap(tmp_path / "r.mcap", {"a": bad})
    nan_xyz = traj.xyz.copy()
    nan_xyz[1, 0] = np.nan
    with pytest.raises(DataError, match="estimate a: xyz holds NaN"):
        write_result_mcap(tmp_path / "r.mcap", {"a": Trajectory(traj.t_ns, nan_xyz,
                                                               traj.quat_xyzw)})
    odd = Trajectory(traj.t_ns, traj.xyz, traj.quat_xyzw, cov=traj.cov,
                     cov_order=("a", "b", "c", "x", "y", "z"))
    with pytest.raises(DataError, match="state order"):
        write_result_mcap(tmp_path / "r.mcap", {"a": odd})
    assert list(tmp_path.iterdir()) == []


def test_growing_path(tmp_path: Path) -> None:
    n = 22  # 0 s .. 5.25 s every 0.25 s
    traj = Trajectory(t_ns=np.arange(n, dtype=np.int64) * 250_000_000,
                      xyz=np.arange(3 * n, dtype=np.float64).reshape(n, 3),
                      quat_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
    write_result_mcap(tmp_path / "r.mcap", {"odom": traj}, path_period_s=1.0)
    paths = [(t, m) for topic, t, m in messages_mcap(tmp_path / "r.mcap")
             if topic == "/scanloc/odom/path"]
    assert [len(m.poses) for _, m in paths] == [1, 5, 9, 13, 17, 21, 22]
    assert [t for t, _ in paths] == [0, 10**9, 2 * 10**9, 3 * 10**9, 4 * 10**9, 5 * 10**9,
                                     5_250_000_000]
    assert paths[3][1].poses[-1].pose.position.x == traj.xyz[12, 0]
    with pytest.raises(UsageError, match="path period must be > 0"):
        write_result_mcap(tmp_path / "x.mcap", {"odom": traj}, path_period_s=0.0)


def test_a_long_path_is_thinned_evenly_and_every_pose_is_kept(tmp_path: Path) -> None:
    n = 999 * 25 + 1  # 1000 kept poses exactly 25 apart
    traj = Trajectory(t_ns=np.arange(n, dtype=np.int64) * 10_000_000,
                      xyz=np.arange(3 * n, dtype=np.float64).reshape(n, 3),
                      quat_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
    write_result_mcap(tmp_path / "r.mcap", {"odom": traj}, path_max_poses=1000)
    msgs = list(messages_mcap(tmp_path / "r.mcap"))
    poses = [m for topic, _, m in msgs if topic == "/scanloc/odom/pose"]
    (path,) = [m for topic, _, m in msgs if topic == "/scanloc/odom/path"]
    assert len(poses) == n
    xs = np.array([p.pose.position.x for p in path.poses])
    assert len(xs) == 1000 and xs[0] == 0.0 and xs[-1] == traj.xyz[-1, 0]
    steps = np.diff(xs / 3)  # pose indices: evenly spaced (25 per step)
    assert steps.min() == steps.max() == 25
    assert msgs[-1][0] == "/scanloc/odom/path"  # still after the last pose


def test_stamps_going_backwards_are_refused(tmp_path: Path) -> None:
    t = np.array([0, 2, 1], dtype=np.int64)
    traj = Trajectory(t_ns=t, xyz=np.zeros((3, 3)), quat_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    with pytest.raises(DataError, match="stamps go backwards at pose 2"):
        write_result_mcap(tmp_path / "r.mcap", {"a": traj})
    assert not (tmp_path / "r.mcap").exists()


# --- geo tracks: sensor_msgs/NavSatFix per track ------------------------------------------------

def geo_track(rng: np.random.Generator, t_ns: np.ndarray, name: str = "ekfi") -> GeoTrack:
    n = len(t_ns)
    enu = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    return GeoTrack(t_ns=np.asarray(t_ns, dtype=np.int64),
                    lat_deg=48.1 + enu[:, 1] * 9e-6, lon_deg=11.5 + enu[:, 0] * 1.3e-5,
                    height_m=520.0 + enu[:, 2], enu=enu,
                    sigma_enu=rng.uniform(0.01, 5.0, size=(n, 3)),
                    speed_mps=rng.uniform(0, 3, n), heading_deg=rng.uniform(0, 360, n),
                    origin_geodetic=(48.1, 11.5, 520.0), name=name)


def test_geo_tracks_are_navsatfix_streams_in_log_time_order(tmp_path: Path) -> None:
    rng = np.random.default_rng(40)
    trajs = {"iekf": estimate(rng, 5000, 10**18)}  # > one chunk of 4096
    # the fused track shares the estimate's stamps (ties), a second one has stamps of its own
    geo = {"iekf": geo_track(rng, trajs["iekf"].t_ns),
           "ekf_gps": geo_track(rng, 10**18 + np.cumsum(rng.integers(1, 10**8, 4500)))}
    path = tmp_path / "result.mcap"
    write_result_mcap(path, trajs, geo_tracks=geo, fix_frame_id="base_link")

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        schemas = {ch.topic: sch.name for sch, ch, _ in reader.iter_messages()}
    assert schemas == {"/scanloc/iekf/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
                       "/scanloc/iekf/path": "nav_msgs/msg/Path",
                       "/scanloc/iekf/fix": "sensor_msgs/msg/NavSatFix",
                       "/scanloc/ekf_gps/fix": "sensor_msgs/msg/NavSatFix"}
    msgs = messages_mcap(path)
    log_times = [t for _, t, _ in msgs]
    assert log_times == sorted(log_times)  # one stream, merged in log-time order
    order = {"pose": 0, "fix": 1, "path": 2}
    keys = [(t, order[topic.rsplit("/", 1)[1]]) for topic, t, _ in msgs]
    assert keys == sorted(keys)  # at one stamp: pose, then fix, then path

    for name, track in geo.items():
        fixes = [(t, m) for topic, t, m in msgs if topic == f"/scanloc/{name}/fix"]
        assert len(fixes) == len(track)
        for i, (t, m) in enumerate(fixes):
            assert t == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == track.t_ns[i]
            assert m.header.frame_id == "base_link"
            assert (m.status.status, m.status.service) == (0, 1)
            assert (m.latitude, m.longitude, m.altitude) == (
                track.lat_deg[i], track.lon_deg[i], track.height_m[i])
            cov = np.asarray(m.position_covariance)
            assert cov.tolist() == np.diag(track.sigma_enu[i] ** 2).reshape(9).tolist()
            assert m.position_covariance_type == 2
    poses = [m for topic, _, m in msgs if topic == "/scanloc/iekf/pose"]
    assert len(poses) == len(trajs["iekf"])

    with AnyReader([path]) as bag:  # rosbags reads it too
        conns = [c for c in bag.connections if c.topic == "/scanloc/ekf_gps/fix"]
        last = [bag.deserialize(raw, c.msgtype) for c, _, raw in bag.messages(conns)][-1]
    assert last.latitude == geo["ekf_gps"].lat_deg[-1]


def test_without_geo_tracks_the_bytes_are_unchanged(tmp_path: Path) -> None:
    traj = estimate(np.random.default_rng(41), 30, 0)
    write_result_mcap(tmp_path / "a.mcap", {"iekf": traj})
    write_result_mcap(tmp_path / "b.mcap", {"iekf": traj}, geo_tracks={})
    write_result_mcap(tmp_path / "c.mcap", {"iekf": traj}, geo_tracks=None, fix_frame_id="gps")
    a = (tmp_path / "a.mcap").read_bytes()
    assert a == (tmp_path / "b.mcap").read_bytes() == (tmp_path / "c.mcap").read_bytes()
    # a geo track alone (no pose estimate) is fine too, and deterministic
    track = geo_track(np.random.default_rng(42), np.arange(5, dtype=np.int64) * 10**8)
    write_result_mcap(tmp_path / "d.mcap", {}, geo_tracks={"ekfi": track})
    write_result_mcap(tmp_path / "e.mcap", {}, geo_tracks={"ekfi": track})
    assert (tmp_path / "d.mcap").read_bytes() == (tmp_path / "e.mcap").read_bytes()
    topics = [topic for topic, _, _ in messages_mcap(tmp_path / "d.mcap")]
    assert topics == ["/scanloc/ekfi/fix"] * 5


def test_bad_geo_tracks(tmp_path: Path) -> None:
    rng = np.random.default_rng(43)
    track = geo_track(rng, np.arange(4, dtype=np.int64) + 10)
    out = tmp_path / "r.mcap"
    with pytest.raises(UsageError, match="estimate name 'a b'"):
        write_result_mcap(out, {}, geo_tracks={"a b": track})
    sig = track.sigma_enu.copy()
    sig[2, 0] = np.nan
    with pytest.raises(DataError, match="geo track ekfi: track 'ekfi': sample #2: sigma_enu is "
                                        "not finite"):
        write_result_mcap(out, {}, geo_tracks={"ekfi": dataclasses.replace(track,
                                                                           sigma_enu=sig)})
    with pytest.raises(DataError, match="MCAP log times must be >= 0 ns"):
        write_result_mcap(out, {}, geo_tracks={"ekfi": dataclasses.replace(
            track, t_ns=track.t_ns - 11)})
    assert list(tmp_path.iterdir()) == []
