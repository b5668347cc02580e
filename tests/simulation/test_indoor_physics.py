"""Physics of the indoor simulator: trajectory, encoders, depth geometry and noise, map."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from pipelines.simulation import indoor
from pipelines.simulation.kinect import KinectModel
from pipelines.simulation.kinematics import (
    DiffDrive,
    EncoderModel,
    FloorSway,
    RobotMotion,
    Segment,
    dead_reckon,
)
from pipelines.simulation.world import Box, room_world


def test_circle_truth_is_the_closed_form_circle() -> None:
    log = indoor.make_circle(0, depth_size="8x6")
    drive: DiffDrive = log.truth["drive"]
    cx, cy = log.truth["circle_centre_xy_m"]
    r, period = log.truth["circle_radius_m"], log.truth["circle_period_s"]
    t = np.linspace(1.0, 1.0 + 2 * period, 301)
    xyth, v, w = drive.planar(t)
    phase = 2 * np.pi * (t - 1.0) / period  # CCW from the bottom of the circle
    np.testing.assert_allclose(xyth[:, 0], cx + r * np.sin(phase), atol=1e-9)
    np.testing.assert_allclose(xyth[:, 1], cy - r * np.cos(phase), atol=1e-9)
    np.testing.assert_allclose(xyth[:, 2], phase, atol=1e-9)
    assert 0.5 <= cx - r and cx + r <= 2.5 and 0.3 <= cy - r and cy + r <= 2.0


def test_truth_integrates_commanded_wheel_speeds() -> None:
    segs = (Segment(1.0, 0.0, 0.0), Segment(3.0, 0.2, 0.35), Segment(2.0, 0.3, 0.1),
            Segment(2.0, 0.15, 0.15))
    drive = DiffDrive(segs, 0.44, (0.3, -0.2), 0.7)
    ends = np.cumsum([0.0] + [s.duration_s for s in segs])

    def rhs(t: float, s: np.ndarray) -> np.ndarray:
        k = min(np.searchsorted(ends, t, side="right") - 1, len(segs) - 1)
        vl, vr = segs[k].v_left_mps, segs[k].v_right_mps
        v, w = 0.5 * (vl + vr), (vr - vl) / 0.44
        return np.array([v * np.cos(s[2]), v * np.sin(s[2]), w])

    t_eval = np.linspace(0, ends[-1], 81)
    sol = solve_ivp(rhs, (0, ends[-1]), [0.3, -0.2, 0.7], t_eval=t_eval, rtol=1e-10,
                    atol=1e-12, max_step=0.01)
    np.testing.assert_allclose(drive.planar(t_eval)[0], sol.y.T, atol=1e-6)


def test_floor_sway_bounds_and_pose() -> None:
    sway = FloorSway.random(np.random.default_rng(4))
    xy = np.random.default_rng(5).uniform(-5, 5, size=(20000, 2))
    rph = sway(xy)
    assert np.abs(rph[:, :2]).max() <= np.deg2rad(1.0) + 1e-12
    assert np.abs(rph[:, 2]).max() <= 0.01 + 1e-12
    assert np.abs(rph[:, :2]).max() > np.deg2rad(0.5)  # the sway is really there
    motion = RobotMotion(DiffDrive((Segment(2.0, 0.2, 0.2),), 0.44, (0.0, 0.0), 0.0), sway)
    xyz, quat = motion.pose(np.array([1.0]))
    roll, pitch, heave = sway(xyz[:, :2])[0]
    np.testing.assert_allclose(xyz[0], [0.2, 0.0, heave], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(quat[0]).as_euler("ZYX"), [0, pitch, roll],
                               atol=1e-12)


def test_encoder_counts_reproduce_distance_and_odometry() -> None:
    drive = DiffDrive((Segment(1.0, 0.0, 0.0), Segment(10.0, 0.15, 0.15)), 0.44, (0, 0), 0)
    t = np.arange(0, 551) / 50.0
    exact = EncoderModel(7880.0, slip_std=0.0, scale_std=0.0).counts(
        drive, t, np.random.default_rng(0))
    assert np.all(exact == np.floor(exact))  # integer counts
    np.testing.assert_allclose(exact[-1] / 7880.0, [1.5, 1.5], atol=1 / 7880.0)
    noisy = EncoderModel(7880.0).counts(drive, t, np.random.default_rng(1))
    # slip std 0.02 per sample over 500 samples + scale std 0.005: within 2 %
    np.testing.assert_allclose(noisy[-1] / 7880.0, [1.5, 1.5], rtol=0.02)
    assert not np.array_equal(noisy, exact)
    pose, v, w = dead_reckon(exact, t, 7880.0, 0.44)
    np.testing.assert_allclose(pose[-1], [1.5, 0.0, 0.0], atol=2e-4)
    np.testing.assert_allclose(v[100:], 0.15, atol=50 / 7880.0)


def test_quantisation_counts_per_metre() -> None:
    drive = DiffDrive((Segment(1.0, 0.01, 0.02),), 0.44, (0, 0), 0)
    c = EncoderModel(7880.0, 0.0, 0.0).counts(drive, np.array([0.0, 1.0]),
                                               np.random.default_rng(0))
    np.testing.assert_array_equal(c[-1], [np.floor(78.8), np.floor(157.6)])


def _box_scene() -> tuple[KinectModel, np.ndarray, np.ndarray, Box]:
    box = Box((2.0, -0.4), (0.6, 0.8, 0.7), 0.25)
    world = room_world((10.0, 10.0, 3.0), (-5.0, -5.0, 0.0), (box,), with_ceiling=True)
    cam = KinectModel(width_px=160, height_px=120)
    R_wc = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return cam, R_wc, np.array([0.0, 0.0, 0.4]), box, world  # type: ignore[return-value]


def test_noise_free_scan_of_box_lands_on_box_planes() -> None:
    cam, R_wc, p_wc, box, world = _box_scene()  # type: ignore[misc]
    z, cos_inc, surface = cam.true_depth(world, R_wc, p_wc)
    depth = cam.measure(z, cos_inc, None, surface=surface, noise=False, quantise=False)
    pts_w = cam.points(depth).reshape(-1, 3).astype(np.float64) @ R_wc.T + p_wc
    pts_w = pts_w[np.all(np.isfinite(pts_w), axis=1)]
    # analytic box: in its own frame (corner at origin, yaw 0.25) points on a face have one
    # coordinate at 0 or the size, the others inside
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    local = (pts_w - [*box.corner_xy, 0.0]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    size = np.asarray(box.size_m)
    inside = np.all((local > -1e-3) & (local < size + 1e-3), axis=1)
    on_box = local[inside]
    assert on_box.shape[0] > 500
    gap = np.min(np.abs(np.concatenate([on_box, on_box - size], axis=1)), axis=1)
    assert gap.max() < 1e-3  # float32 points: within 1 mm of a face plane
    assert np.abs(on_box[:, 0]).min() < 1e-3  # the front face (x0) is seen


def test_depth_noise_std_and_quantisation_step() -> None:
    cam = KinectModel(width_px=400, height_px=300)
    z = np.full((300, 400), 2.0)
    cos_inc = np.ones_like(z)
    rng = np.random.default_rng(11)
    noisy = cam.measure(z, cos_inc, rng, quantise=False).astype(np.float64)
    std = np.nanstd(noisy)
    assert std == pytest.approx(1.43e-3 * 2.0**2, rel=0.10)  # sigma_z = 1.43e-3 z^2
    assert np.nanmean(noisy) == pytest.approx(2.0, abs=1e-3)
    quant = cam.measure(z, cos_inc, rng, quantise=True).astype(np.float64)
    levels = np.unique(np.round(1.0 / quant[np.isfinite(quant)] / 2.5e-3, 6))
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-3)  # inverse depth on the grid
    steps = np.diff(np.unique(quant[np.isfinite(quant)]))
    # depth step near 2 m = 2.5e-3 z^2 = 1 cm
    assert np.median(steps) == pytest.approx(0.01, rel=0.05)


def test_holes_at_range_grazing_and_edges() -> None:
    cam, R_wc, p_wc, box, world = _box_scene()  # type: ignore[misc]
    z, cos_inc, surface = cam.true_depth(world, R_wc, p_wc)
    holes = cam.holes(z, cos_inc, surface)
    assert np.all(holes[z > 5.0]) and np.all(holes[cos_inc < np.cos(np.deg2rad(80))])
    jumps = np.abs(np.diff(np.where(np.isfinite(z), z, 1e6), axis=1)) > 0.3
    assert np.all(holes[:, 1:][jumps]) and np.all(holes[:, :-1][jumps])
    assert 0.02 < holes.mean() < 0.9


def test_map_points_lie_on_world_surfaces() -> None:
    log = indoor.make_line(3, depth_size="8x6", map_density_per_m2=50)
    world = log.truth["world"]
    m = log.side_files[".map.ply"]
    assert m.points.shape[0] == pytest.approx(world.area_m2 * 50, rel=0.02)
    assert world.distance_to_surfaces(m.points).max() < 1e-9
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0)
    lo, hi = world.bounds_lo, world.bounds_hi
    # wall normals face into the room: a step along the normal stays inside
    inner = m.points + 0.01 * m.normals
    assert np.all((inner >= lo - 1e-9) & (inner <= hi + 1e-9))


def test_corridor_sees_only_walls_and_floor() -> None:
    log = indoor.make_corridor(0, depth_size="80x60")
    world, motion, cam = log.truth["world"], log.truth["motion"], log.truth["kinect"]
    seen: set[str] = set()
    for t in np.linspace(0, 22, 12):
        R_wc, p_wc = indoor.camera_pose(motion, float(t))
        rays = cam.pixel_rays().reshape(-1, 3) @ R_wc.T
        tt, idx = world.raycast(p_wc, rays)
        valid = ~cam.holes(tt.reshape(60, 80), np.ones((60, 80))).reshape(-1)
        seen |= {world.quads[i].name for i in np.unique(idx[valid])}
    assert seen == {"floor", "wall_y0", "wall_y1"}


def test_messages_in_time_order_with_expected_rates() -> None:
    log = indoor.make_line(2, 2.0, depth_size="16x12")
    counts: dict[str, int] = {}
    last = 0
    for topic, t_ns, rec in log.messages:
        assert t_ns >= last
        last = t_ns
        counts[topic] = counts.get(topic, 0) + 1
        if topic == "/mocap/pose":
            xyz, quat = log.truth["motion"].pose(np.array([(t_ns - indoor.START_NS) / 1e9]))
            np.testing.assert_allclose(rec.position, xyz[0], atol=1e-12)
    assert counts == {"/tf_static": 1, "/camera/depth/camera_info": 21,
                      "/camera/depth/image_raw": 21, "/wheel_encoders": 101, "/odom": 101,
                      "/mocap/pose": 241}


@pytest.mark.parametrize("make", [indoor.make_line, indoor.make_circle])
def test_boxes_are_in_view_as_landmarks(make) -> None:  # type: ignore[no-untyped-def]
    log = make(0, depth_size="80x60")
    world, motion, cam = log.truth["world"], log.truth["motion"], log.truth["kinect"]
    for t in np.linspace(0, log.truth["duration_s"], 8):
        R_wc, p_wc = indoor.camera_pose(motion, float(t))
        tt, idx = world.raycast(p_wc, cam.pixel_rays().reshape(-1, 3) @ R_wc.T)
        names = {world.quads[i].name for i in np.unique(idx[(idx >= 0) & (tt < 5.0)])}
        assert any(n.startswith("box") for n in names), t


def test_same_seed_same_messages_other_seed_differs() -> None:
    def frames(seed: int) -> list[np.ndarray]:
        return [rec.depth_m for topic, _, rec in indoor.make_line(seed, 0.5, depth_size="32x24")
                .messages if topic == "/camera/depth/image_raw"]

    a, b, c = frames(7), frames(7), frames(8)
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, c))
