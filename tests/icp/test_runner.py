"""``pipelines.icp.runner``: odometry choice, message dispatch, the start (initial pose, extrinsic)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from formats import records as r
from formats.errors import PipelineError
from pipelines.common.frames import FrameTree
from pipelines.icp.localizer import IcpRunConfig
from pipelines.icp.map import IcpMap
from pipelines.icp.runner import IcpRun, choose_odometry
from pipelines.simulation import indoor


def _random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, translation, quat_xyzw) built with scipy, independent of ``pipelines.lie``."""
    rot = Rotation.random(random_state=rng)
    t = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = rot.as_matrix()
    T[:3, 3] = t
    return T, t, rot.as_quat()


def _tf(parent: str, child: str, t: np.ndarray, q: np.ndarray) -> r.Transform:
    return r.Transform(r.Header(5, parent), child, t, q)


# --- choose_odometry ---------------------------------------------------------------------------


@pytest.mark.parametrize("available,expected", [
    ({"wheel_encoders", "odom", "imu"}, "wheel_encoders"),
    ({"odom", "depth_image"}, "odom"),
    ({"imu", "depth_points"}, "none"),
    (set(), "none"),
])
def test_auto_prefers_encoders_then_odom_then_none(available: set[str], expected: str) -> None:
    assert choose_odometry(IcpRunConfig(), available) == expected


@pytest.mark.parametrize("asked,available", [
    ("odom", {"wheel_encoders", "odom"}),
    ("wheel_encoders", {"wheel_encoders"}),
    ("none", {"wheel_encoders", "odom"}),
    ("none", set()),
])
def test_an_explicit_source_wins_when_present(asked: str, available: set[str]) -> None:
    assert choose_odometry(IcpRunConfig(odometry=asked), available) == asked


@pytest.mark.parametrize("asked", ["odom", "wheel_encoders"])
def test_an_explicit_source_missing_from_the_log_is_an_error(asked: str) -> None:
    with pytest.raises(PipelineError, match=f"odometry={asked!r} requested"):
        choose_odometry(IcpRunConfig(odometry=asked), {"imu", "depth_image"})


# --- IcpRun dispatch on simulated messages -----------------------------------------------------


@pytest.fixture(scope="module")
def line_sim() -> tuple[list[tuple[str, int, object]], IcpMap]:
    """One simulated second of ``kinect-line`` (160×120 depth) and its prior map."""
    log = indoor.make_line(7, 1.0, depth_size="160x120", map_density_per_m2=300)
    messages = list(log.messages)
    ply = log.side_files[".map.ply"]
    return messages, IcpMap.from_points(ply.points, ply.normals, IcpRunConfig().icp.map_voxel_m)


ROLE_OF = {"/camera/depth/image_raw": "depth_image", "/camera/depth/camera_info": "camera_info",
           "/wheel_encoders": "wheel_encoders", "/odom": "odom", "/mocap/pose": "ground_truth",
           "/tf_static": "tf_static"}


def _drive(messages: list[tuple[str, int, object]], prior_map: IcpMap | None, filters=("iekf",),
           cfg: IcpRunConfig | None = None) -> IcpRun:
    roles = {role: topic for topic, role in ROLE_OF.items()}
    tf = FrameTree()
    run = IcpRun(cfg or IcpRunConfig(), roles=roles, prior_map=prior_map, filters=filters,
                 frames=tf)
    for topic, t_ns, rec in messages:
        if topic == "/tf_static":
            tf.add(rec, static=True)  # as the run driver does
        elif ROLE_OF[topic] != "odom":
            assert run.feed(ROLE_OF[topic], t_ns, rec)
    return run


def test_depth_image_before_or_after_its_camera_info_gives_the_same_track(line_sim) -> None:
    messages, prior_map = line_sim
    info_first = sorted(messages, key=lambda m: (m[1], m[0] != "/camera/depth/camera_info"))
    image_first = sorted(messages, key=lambda m: (m[1], m[0] != "/camera/depth/image_raw"))
    a = _drive(info_first, prior_map).result()
    b = _drive(image_first, prior_map).result()
    n_scans = sum(topic == "/camera/depth/image_raw" for topic, _, _ in messages)
    assert a.counts["scans"] == b.counts["scans"] == n_scans
    assert a.odometry_source == "wheel_encoders" and a.notes == []
    ta, tb = a.trajectory("iekf"), b.trajectory("iekf")
    np.testing.assert_array_equal(ta.t_ns, tb.t_ns)
    np.testing.assert_array_equal(ta.xyz, tb.xyz)
    np.testing.assert_array_equal(ta.cov, tb.cov)


@pytest.mark.parametrize("prior", [True, False])
def test_scans_prepared_in_a_worker_process_give_identical_outputs(line_sim, prior: bool) -> None:
    messages, prior_map = line_sim
    runs = {}
    for workers in (0, 1):
        run = _drive(messages, prior_map if prior else None, filters=("iekf", "mekf"),
                     cfg=IcpRunConfig(scan_workers=workers))
        if workers and (os.cpu_count() or 1) > 1:
            assert run._worker is not None  # the worker really ran (not on one core)
        runs[workers] = run.result()
        assert run._worker is None  # result() stops it
    a, b = runs[0], runs[1]
    assert a.counts == b.counts and a.counts["scans_used"] > 0
    for name in ("iekf", "mekf"):
        ta, tb = a.trajectory(name), b.trajectory(name)
        np.testing.assert_array_equal(ta.xyz, tb.xyz)
        np.testing.assert_array_equal(ta.cov, tb.cov)
        np.testing.assert_array_equal(a.tracks[name].K, b.tracks[name].K)
    np.testing.assert_array_equal(a.diagnostics.n_kept, b.diagnostics.n_kept)
    np.testing.assert_array_equal(a.diagnostics.cov_body, b.diagnostics.cov_body)


def test_odom_is_not_used_when_encoders_are_the_source(line_sim) -> None:
    messages, prior_map = line_sim
    run = IcpRun(IcpRunConfig(), roles={"odom": "/odom", "wheel_encoders": "/wheel_encoders",
                                        "depth_image": "/d"}, prior_map=prior_map)
    odom = next(rec for topic, _, rec in messages if topic == "/odom")
    assert run.odometry_source == "wheel_encoders"
    assert run.feed("odom", odom.header.stamp_ns, odom) is False


def test_unorganized_cloud_and_unnamed_wheels_are_pipeline_errors(line_sim) -> None:
    _, prior_map = line_sim
    run = IcpRun(IcpRunConfig(), roles={"depth_points": "/p", "wheel_encoders": "/w"},
                 prior_map=prior_map)
    flat = r.PointCloud(r.Header(10, "camera"), 1, 3,
                        {k: np.ones(3, np.float32) for k in "xyz"}, True)
    with pytest.raises(PipelineError, match="unorganized point clouds are not supported"):
        run.feed("depth_points", 10, flat)
    js = r.JointState(r.Header(10), ("wheel_a", "wheel_b"), np.zeros(2), np.zeros(0), np.zeros(0))
    with pytest.raises(PipelineError, match=r"need joints named \*left\* and \*right\*"):
        run.feed("wheel_encoders", 10, js)


def test_a_run_without_any_input_has_no_result() -> None:
    run = IcpRun(IcpRunConfig(), roles={"depth_image": "/d"}, prior_map=None)
    assert run.odometry_source == "none"
    assert any("no odometry" in n for n in run.notes) and any("no ground truth" in n for n in run.notes)
    with pytest.raises(PipelineError, match="no depth scans or odometry"):
        run.result()


def test_degenerate_scans_are_counted_once_per_scan_whatever_the_prealignment() -> None:
    log = indoor.make_corridor(3, 0.6, depth_size="160x120", map_density_per_m2=300)
    messages = list(log.messages)
    ply = log.side_files[".map.ply"]
    prior = IcpMap.from_points(ply.points, ply.normals, IcpRunConfig().icp.map_voxel_m)
    counts = {}
    for prealign in ("shared", "per_filter"):
        run = _drive(messages, prior, filters=("iekf", "mekf"),
                     cfg=IcpRunConfig(prealign=prealign, scan_workers=0))
        counts[prealign] = run.result().counts
    for c in counts.values():  # the corridor is degenerate along its axis in every scan
        assert c["scans_used"] > 0 and c["scans_degenerate"] == c["scans"]
    assert counts["shared"]["scans_degenerate"] == counts["per_filter"]["scans_degenerate"]


# --- the start: initial pose and extrinsic from messages that may come late --------------------


def _tf_extrinsic(messages) -> np.ndarray:
    tf = FrameTree()
    tf.add(next(rec for topic, _, rec in messages if topic == "/tf_static"))
    T = tf.lookup("base_link", "camera_depth_optical_frame")
    assert T is not None
    return T


def _tracks_equal(a, b) -> None:
    ta, tb = a.trajectory("iekf"), b.trajectory("iekf")
    np.testing.assert_array_equal(ta.t_ns, tb.t_ns)
    np.testing.assert_array_equal(ta.xyz, tb.xyz)
    np.testing.assert_array_equal(ta.cov, tb.cov)


def test_odometry_before_the_first_depth_frame_keeps_the_tf_extrinsic(line_sim) -> None:
    """Depth #0 and its CameraInfo dropped: odometry now starts the run, yet the extrinsic is
    the /tf_static one, taken at the first scan (it used to fall back to camera_xyz_rpy)."""
    messages, prior_map = line_sim
    first_depth = next(t for topic, t, _ in messages if topic == "/camera/depth/image_raw")
    dropped = [m for m in messages if not (m[0].startswith("/camera/depth") and m[1] == first_depth)]
    run = _drive(dropped, prior_map)
    res = run.result()
    np.testing.assert_allclose(run.localizer.T_body_sensor, _tf_extrinsic(messages), atol=1e-12)
    assert res.notes == [] and res.counts["scans"] == sum(
        topic == "/camera/depth/image_raw" for topic, _, _ in dropped)


def test_a_late_static_transform_is_waited_for(line_sim) -> None:
    """/tf_static arriving 0.5 s into the log: the inputs before it are held and replayed, so the
    result equals the run that had it first."""
    messages, prior_map = line_sim
    tf_msg = next(m for m in messages if m[0] == "/tf_static")
    rest = [m for m in messages if m[0] != "/tf_static"]
    late = rest[: len(rest) // 2] + [tf_msg] + rest[len(rest) // 2:]
    a, b = _drive(messages, prior_map).result(), _drive(late, prior_map).result()
    assert b.notes == []
    _tracks_equal(a, b)


def test_a_transform_that_never_comes_falls_back_with_a_note_or_fails(line_sim) -> None:
    messages, prior_map = line_sim
    no_tf = [m for m in messages if m[0] != "/tf_static"]
    run = _drive(no_tf, prior_map)  # the log has a /tf_static role but no transform
    res = run.result()
    assert any("no transform base_link -> camera_depth_optical_frame in the log's TF" in n
               and "camera_xyz_rpy" in n for n in res.notes)
    assert any("left at its default" in d for d in run.degraded)  # the default was used
    chosen = _drive(no_tf, prior_map, cfg=IcpRunConfig(camera_xyz_rpy=(0.1, 0, 0.3, -1.5708, 0,
                                                                       -1.5708)))
    assert chosen.result().notes and chosen.degraded == []  # the user's own value: a note only
    with pytest.raises(PipelineError, match="camera_extrinsic=tf"):
        _drive(no_tf, prior_map, cfg=IcpRunConfig(camera_extrinsic="tf")).result()
    run = _drive(messages, prior_map, cfg=IcpRunConfig(camera_extrinsic="config",
                                                       camera_xyz_rpy=(0.1, 0, 0, 0, 0, 0)))
    res = run.result()
    np.testing.assert_allclose(run.localizer.T_body_sensor[:3, 3], [0.1, 0, 0])
    assert any("camera_extrinsic=config" in n for n in res.notes)


def test_a_log_without_any_tf_and_the_default_extrinsic_is_degraded(line_sim) -> None:
    """No TF topic at all (common in third-party bags): the default ``camera_xyz_rpy`` is a
    guess without a lever arm, so the result is marked degraded, naming how to fix it."""
    messages, prior_map = line_sim
    roles = {role: topic for topic, role in ROLE_OF.items() if role != "tf_static"}
    run = IcpRun(IcpRunConfig(), roles=roles, prior_map=prior_map, filters=("iekf",),
                 frames=FrameTree())
    for topic, t_ns, rec in messages:
        if topic != "/tf_static" and ROLE_OF[topic] != "odom":
            assert run.feed(ROLE_OF[topic], t_ns, rec)
    res = run.result()
    assert any(n.startswith("no TF in the log: camera_xyz_rpy") for n in res.notes)
    assert run.degraded == ["the log has no TF and camera_xyz_rpy is left at its default (the "
                            "optical frame at the body origin, no lever arm): publish the "
                            "transform or set camera_xyz_rpy"]


def test_inputs_before_the_first_ground_truth_pose_are_not_used(line_sim) -> None:
    messages, prior_map = line_sim
    t_first = messages[0][1]
    t_gt = t_first + 300_000_000  # mocap starts 0.3 s late
    late_gt = [m for m in messages if m[0] != "/mocap/pose" or m[1] >= t_gt]
    res = _drive(late_gt, prior_map).result()
    traj = res.trajectory("iekf")
    assert traj.t_ns[0] >= t_gt and res.counts["inputs_before_start"] > 0
    assert any("before the first ground-truth pose" in n for n in res.notes)
    gt0 = next(rec for topic, t, rec in late_gt if topic == "/mocap/pose")
    assert np.linalg.norm(traj.xyz[0] - gt0.position) < 0.02  # started at the late pose


def test_depth_images_keep_the_decoders_checks(line_sim) -> None:
    """A depth image travels as itself (``DepthScan``); the checks of ``depth_to_cloud`` stay:
    size against CameraInfo, positive focal lengths, one row is an unorganized cloud."""
    from dataclasses import replace

    from formats.decode import DecodeError, depth_to_cloud
    from pipelines.icp.runner import depth_scan

    messages, _ = line_sim
    depth = next(rec for topic, _, rec in messages if topic == "/camera/depth/image_raw")
    info = next(rec for topic, _, rec in messages if topic == "/camera/depth/camera_info")
    scan = depth_scan(depth, info)
    np.testing.assert_array_equal(scan.cloud(), depth_to_cloud(depth, info).xyz)
    with pytest.raises(DecodeError, match="depth image is 160x120 but CameraInfo says 161x120"):
        depth_scan(depth, replace(info, width=161))
    with pytest.raises(DecodeError, match="non-positive focal lengths fx=0.0"):
        depth_scan(depth, replace(info, K=np.diag([0.0, 1.0, 1.0])))
    one_row = r.DepthImage(depth.header, depth.encoding, depth.depth_m[:1])
    run = _drive([m for m in messages if m[0] != "/camera/depth/image_raw"], None)
    run.feed("camera_info", messages[-1][1] + 1, replace(info, height=1))
    with pytest.raises(PipelineError, match="unorganized point clouds are not supported"):
        run.feed("depth_image", messages[-1][1] + 2, one_row)
    run.close()
