"""The three indoor Kinect scenarios: ``kinect-line``, ``kinect-circle``, ``kinect-corridor``.

Seed 000's experiments (Barczyk et al. 2015, section V): a wheeled robot with a
Kinect drives open loop in a motion-capture area furnished with boxes. Every
number below is repeated in the scenario descriptions and in ``docs/simulate.md``.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from formats import records as r
from pipelines.simulation.base import (
    MAX_MAP_POINTS,
    NON_NEGATIVE,
    POSITIVE,
    RATE,
    Limit,
    PlyMap,
    Scenario,
    SimulatedLog,
    Stream,
    check_budget,
    check_frame,
    check_run,
    parse_options,
    register,
)
from pipelines.simulation.kinect import KinectModel
from pipelines.simulation.kinematics import (
    NS_PER_S,
    DiffDrive,
    EncoderModel,
    FloorSway,
    RobotMotion,
    Segment,
    dead_reckon,
)
from pipelines.simulation.world import Box, World, room_world

START_NS = 1_700_000_000 * NS_PER_S  # first stamp of every indoor log (2023-11-14T22:13:20Z)
TRACK_WIDTH_M = 0.44  # kappa_2
# base_link -> camera_depth_optical_frame: 0.25 m forward, 0.30 m up, level; optical axes
# (z forward, x right, y down) expressed in the body frame are the columns of R_BASE_CAM.
P_BASE_CAM = np.array([0.25, 0.0, 0.30])
R_BASE_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CAMERA_FRAME = "camera_depth_optical_frame"

# Mocap area of kinect-line / kinect-circle: 5 m x 4 m, walls 2 m high, no ceiling.
ROOM_ORIGIN_M = (-0.5, -1.5, 0.0)
ROOM_SIZE_M = (5.0, 4.0, 2.0)
BOXES = (
    Box((2.9, 1.0), (0.5, 0.4, 0.45), 0.3),
    Box((2.8, -0.4), (0.6, 0.4, 0.30), -0.2),
    Box((3.6, 0.3), (0.4, 0.6, 0.80), 0.0),
    Box((0.0, 1.7), (0.5, 0.4, 0.50), 0.5),
    Box((-0.3, -1.2), (0.4, 0.5, 0.60), 0.0),
    Box((2.0, 2.05), (0.5, 0.3, 0.40), 0.0),
)
# kinect-corridor: 15 m long (x), 2 m wide (y in -1..1), 2.4 m high, with ceiling, no boxes.
CORRIDOR_ORIGIN_M = (0.0, -1.0, 0.0)
CORRIDOR_SIZE_M = (15.0, 2.0, 2.4)

CIRCLE_RADIUS_M = 0.75
CIRCLE_CENTRE_XY_M = (1.5, 1.15)
CIRCLE_PERIOD_S = 16.5


@dataclass(frozen=True)
class IndoorOptions:
    """Options of the indoor scenarios (``--set key=value``).

    Attributes:
        depth_as: ``image`` (16UC1 Image + CameraInfo) or ``points`` (organized PointCloud2).
        depth_size: ``WxH`` pixels; field of view stays 57 x 43 degrees.
        depth_rate_hz / odom_rate_hz / mocap_rate_hz: 10, 50, 120.
        counts_per_m: kappa_1 (encoder counts per metre of wheel travel).
        slip_std / scale_std: encoder slip (per sample) and per-wheel scale error.
        sigma_q_per_m / disparity_step_per_m: Kinect inverse-depth noise and quantum.
        map_density_per_m2: prior-map points per square metre of surface.
    """

    depth_as: str = "image"
    depth_size: str = "640x480"
    depth_rate_hz: float = 10.0
    odom_rate_hz: float = 50.0
    mocap_rate_hz: float = 120.0
    counts_per_m: float = 7880.0
    slip_std: float = 0.02
    scale_std: float = 0.005
    sigma_q_per_m: float = 1.43e-3
    disparity_step_per_m: float = 2.5e-3
    map_density_per_m2: float = 1000.0

    # checked by parse_options (every number must also be finite)
    LIMITS: ClassVar[dict[str, Limit]] = {
        "depth_rate_hz": RATE, "odom_rate_hz": RATE, "mocap_rate_hz": RATE,
        "counts_per_m": POSITIVE, "slip_std": NON_NEGATIVE, "scale_std": NON_NEGATIVE,
        "sigma_q_per_m": NON_NEGATIVE, "disparity_step_per_m": NON_NEGATIVE,
        "map_density_per_m2": POSITIVE,
    }

    def kinect(self, scenario: str) -> KinectModel:
        try:
            w, h = (int(s) for s in self.depth_size.lower().split("x"))
        except ValueError as err:
            raise _config_error(scenario, f"depth_size={self.depth_size!r}: expected WxH") from err
        if w < 2 or h < 2:
            raise _config_error(scenario, f"depth_size={self.depth_size!r}: at least 2x2")
        check_frame(scenario, "depth_size", w, h)
        return KinectModel(width_px=w, height_px=h, sigma_q_per_m=self.sigma_q_per_m,
                           disparity_step_per_m=self.disparity_step_per_m)


def _config_error(scenario: str, reason: str) -> Exception:
    from formats.errors import ConfigError

    return ConfigError(f"scenario {scenario}: {reason}")


def _n_stamps(rate_hz: float, duration_s: float) -> int:
    """How many stamps :func:`_stamps_ns` gives (computed without building them)."""
    return int(np.floor(duration_s * rate_hz + 1e-9)) + 1


def _stamps_ns(rate_hz: float, duration_s: float) -> np.ndarray:
    """Sample times ``START_NS + round(k / rate)`` s for every k with k / rate <= duration."""
    n = _n_stamps(rate_hz, duration_s)
    return START_NS + np.rint(np.arange(n) * (NS_PER_S / rate_hz)).astype(np.int64)


# approximate serialised sizes (bytes) of the small messages, for the size check
_SMALL_BYTES = {"/tf_static": 150, "/camera/depth/camera_info": 350, "/wheel_encoders": 100,
                "/odom": 750, "/mocap/pose": 100}


def _check_size(name: str, opt: IndoorOptions, cam: KinectModel, world: World,
                duration_s: float) -> None:
    """Refuse, up front, a log or a map too large to generate (``base.check_budget``)."""
    n_points = world.area_m2 * opt.map_density_per_m2
    if n_points > MAX_MAP_POINTS:
        raise _config_error(name, f"map_density_per_m2={opt.map_density_per_m2:g}: the map "
                            f"would hold {n_points:,.0f} points ({world.area_m2:.0f} m^2 of "
                            f"surface), above the limit of {MAX_MAP_POINTS:,}")
    n_depth = _n_stamps(opt.depth_rate_hz, duration_s)
    n_odom = _n_stamps(opt.odom_rate_hz, duration_s)
    n_mocap = _n_stamps(opt.mocap_rate_hz, duration_s)
    pixels = cam.width_px * cam.height_px
    span = f"for {duration_s:g} s"
    depth = f"depth_rate_hz={opt.depth_rate_hz:g} {span}"
    odom = f"odom_rate_hz={opt.odom_rate_hz:g} {span}"
    streams = [Stream("/tf_static", 1, _SMALL_BYTES["/tf_static"])]
    if opt.depth_as == "points":
        streams.append(Stream("/camera/depth/points", n_depth, 12 * pixels + 200, depth))
    else:
        streams += [Stream("/camera/depth/camera_info", n_depth,
                           _SMALL_BYTES["/camera/depth/camera_info"], depth),
                    Stream("/camera/depth/image_raw", n_depth, 2 * pixels + 100, depth)]
    streams += [Stream("/wheel_encoders", n_odom, _SMALL_BYTES["/wheel_encoders"], odom),
                Stream("/odom", n_odom, _SMALL_BYTES["/odom"], odom),
                Stream("/mocap/pose", n_mocap, _SMALL_BYTES["/mocap/pose"],
                       f"mocap_rate_hz={opt.mocap_rate_hz:g} {span}")]
    check_budget(name, streams)


def _seconds(t_ns: np.ndarray | int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - START_NS) / NS_PER_S


def _tf_static() -> r.TFMessage:
    q = Rotation.from_matrix(R_BASE_CAM).as_quat()
    return r.TFMessage((r.Transform(r.Header(START_NS, "base_link"), CAMERA_FRAME,
                                    P_BASE_CAM.copy(), q),))


def _mocap(motion: RobotMotion, stamps: np.ndarray) -> Iterator[tuple[int, str, Any]]:
    xyz, quat = motion.pose(_seconds(stamps))
    for t, p, q in zip(stamps.tolist(), xyz, quat):
        yield t, "/mocap/pose", r.Pose(r.Header(t, "world"), p, q)


def _wheels(drive: DiffDrive, enc: EncoderModel, stamps: np.ndarray,
            rng: np.random.Generator) -> Iterator[tuple[int, str, Any]]:
    t_s = _seconds(stamps)
    counts = enc.counts(drive, t_s, rng)
    pose, v, w = dead_reckon(counts, t_s, enc.counts_per_m, drive.track_width_m)
    # twist covariance as Barczyk et al. 2015 models odometry noise: sigma_mux = 0.01 m/s,
    # sigma_omegaz = 0.02 rad/s, off-axis variances 0.1x the on-axis ones
    twist_var = np.array([1.0, 0.1, 0.1, 0.1, 0.1, 1.0]) * np.repeat([0.01**2, 0.02**2], 3)
    twist_cov = np.diag(twist_var)
    names = ("left_wheel", "right_wheel")
    for k, t in enumerate(stamps.tolist()):
        yield t, "/wheel_encoders", r.JointState(r.Header(t, "base_link"), names, counts[k].copy(),
                                                 np.zeros(0), np.zeros(0))
        q = Rotation.from_euler("z", pose[k, 2]).as_quat()
        yield t, "/odom", r.Odometry(r.Header(t, "odom"), "base_link",
                                     np.array([pose[k, 0], pose[k, 1], 0.0]), q, np.zeros((6, 6)),
                                     np.array([v[k], 0.0, 0.0]), np.array([0.0, 0.0, w[k]]),
                                     twist_cov)


def camera_pose(motion: RobotMotion, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``T_world_cam`` at ``t_s``: rotation ``(3, 3)`` and position ``(3,)``."""
    xyz, quat = motion.pose(np.array([t_s]))
    R_wb = Rotation.from_quat(quat[0]).as_matrix()
    return R_wb @ R_BASE_CAM, xyz[0] + R_wb @ P_BASE_CAM


def _depth(motion: RobotMotion, world: World, cam: KinectModel, stamps: np.ndarray,
           seed: int, as_points: bool) -> Iterator[tuple[int, str, Any]]:
    K = cam.K
    P = np.hstack([K, np.zeros((3, 1))])
    for k, t in enumerate(stamps.tolist()):
        R_wc, p_wc = camera_pose(motion, float(_seconds(t)))
        z_true, cos_inc, surface = cam.true_depth(world, R_wc, p_wc)
        depth = cam.measure(z_true, cos_inc, np.random.default_rng([seed, 2, k]), surface=surface)
        header = r.Header(t, CAMERA_FRAME)
        if as_points:
            xyz = cam.points(depth)
            fields = {name: np.ascontiguousarray(xyz[..., i]) for i, name in enumerate("xyz")}
            yield t, "/camera/depth/points", r.PointCloud(header, cam.height_px, cam.width_px,
                                                          fields, False)
        else:
            yield t, "/camera/depth/camera_info", r.CameraInfo(
                header, cam.height_px, cam.width_px, "plumb_bob", np.zeros(5), K, np.eye(3), P)
            yield t, "/camera/depth/image_raw", r.DepthImage(header, "16UC1", depth)


# tie-break order for equal stamps
_TOPIC_ORDER = {"/tf_static": 0, "/camera/depth/camera_info": 1, "/camera/depth/image_raw": 2,
                "/camera/depth/points": 2, "/wheel_encoders": 3, "/odom": 4, "/mocap/pose": 5}


def _merge(*streams: Iterator[tuple[int, str, Any]]) -> Iterator[tuple[str, int, Any]]:
    # heapq.merge needs each input sorted; each stream is, so merge them lazily
    iters = [(((t, _TOPIC_ORDER[topic]), topic, rec) for t, topic, rec in s) for s in streams]
    for (t, _), topic, rec in heapq.merge(*iters, key=lambda item: item[0]):
        yield topic, t, rec


def _build(name: str, world: World, drive: DiffDrive, seed: int, duration_s: float,
           options: dict[str, Any], extra_truth: dict[str, Any]) -> SimulatedLog:
    check_run(name, seed, duration_s)
    opt = parse_options(IndoorOptions, options, scenario=name)
    if opt.depth_as not in ("image", "points"):
        raise _config_error(name, f"depth_as={opt.depth_as!r}: expected image or points")
    cam = opt.kinect(name)
    _check_size(name, opt, cam, world, duration_s)
    sway = FloorSway.random(np.random.default_rng([seed, 0]))
    motion = RobotMotion(drive, sway)
    enc = EncoderModel(opt.counts_per_m, opt.slip_std, opt.scale_std)
    points, normals = world.sample_surface(opt.map_density_per_m2, np.random.default_rng([seed, 3]))

    def messages() -> Iterator[tuple[str, int, Any]]:
        tf = iter([(START_NS, "/tf_static", _tf_static())])
        yield from _merge(
            tf,
            _depth(motion, world, cam, _stamps_ns(opt.depth_rate_hz, duration_s), seed,
                   opt.depth_as == "points"),
            _wheels(drive, enc, _stamps_ns(opt.odom_rate_hz, duration_s),
                    np.random.default_rng([seed, 1])),
            _mocap(motion, _stamps_ns(opt.mocap_rate_hz, duration_s)),
        )

    truth = {"world": world, "drive": drive, "motion": motion, "kinect": cam, "encoder": enc,
             "options": opt, "start_ns": START_NS, "duration_s": duration_s,
             "commanded_wheel_speeds_mps": [(s.duration_s, s.v_left_mps, s.v_right_mps)
                                            for s in drive.segments],
             "R_base_cam": R_BASE_CAM, "p_base_cam_m": P_BASE_CAM, **extra_truth}
    return SimulatedLog(messages(), {".map.ply": PlyMap(points, normals)}, truth)


def mocap_room() -> World:
    """The 5 m x 4 m area of ``kinect-line`` and ``kinect-circle`` with its six boxes."""
    return room_world(ROOM_SIZE_M, ROOM_ORIGIN_M, BOXES, with_ceiling=False)


def corridor() -> World:
    return room_world(CORRIDOR_SIZE_M, CORRIDOR_ORIGIN_M, (), with_ceiling=True)


def _duration(duration_s: float | None, scenario: Scenario) -> float:
    return scenario.default_duration_s if duration_s is None else duration_s


def _still_go_still(speed_mps: float, distance_m: float) -> tuple[Segment, ...]:
    return (Segment(1.0, 0.0, 0.0), Segment(distance_m / speed_mps, speed_mps, speed_mps),
            Segment(1.0, 0.0, 0.0))


def make_line(seed: int, duration_s: float | None = None, **options: Any) -> SimulatedLog:
    """``kinect-line``: still 1 s, 1.8 m straight at 0.15 m/s towards the far wall, still 1 s."""
    drive = DiffDrive(_still_go_still(0.15, 1.8), TRACK_WIDTH_M, (0.0, 0.5), 0.0)
    return _build("kinect-line", mocap_room(), drive, seed, _duration(duration_s, LINE),
                  options, {})


def circle_wheel_speeds() -> tuple[float, float]:
    """Left and right wheel speeds (m/s) of the circle: v -+ omega kappa_2 / 2."""
    v = 2 * np.pi * CIRCLE_RADIUS_M / CIRCLE_PERIOD_S
    half = 0.5 * TRACK_WIDTH_M * 2 * np.pi / CIRCLE_PERIOD_S
    return float(v - half), float(v + half)


def make_circle(seed: int, duration_s: float | None = None, **options: Any) -> SimulatedLog:
    """``kinect-circle``: still 1 s, two CCW circles (r 0.75 m, 16.5 s each), still 1 s."""
    v_left, v_right = circle_wheel_speeds()
    segs = (Segment(1.0, 0.0, 0.0), Segment(2 * CIRCLE_PERIOD_S, v_left, v_right),
            Segment(1.0, 0.0, 0.0))
    cx, cy = CIRCLE_CENTRE_XY_M
    drive = DiffDrive(segs, TRACK_WIDTH_M, (cx, cy - CIRCLE_RADIUS_M), 0.0)
    return _build("kinect-circle", mocap_room(), drive, seed,
                  _duration(duration_s, CIRCLE), options,
                  {"circle_centre_xy_m": CIRCLE_CENTRE_XY_M, "circle_radius_m": CIRCLE_RADIUS_M,
                   "circle_period_s": CIRCLE_PERIOD_S, "circle_start_s": 1.0})


def make_corridor(seed: int, duration_s: float | None = None, **options: Any) -> SimulatedLog:
    """``kinect-corridor``: still 1 s, 5 m along the corridor axis at 0.25 m/s, still 1 s."""
    drive = DiffDrive(_still_go_still(0.25, 5.0), TRACK_WIDTH_M, (4.0, 0.0), 0.0)
    return _build("kinect-corridor", corridor(), drive, seed,
                  _duration(duration_s, CORRIDOR), options, {})


_SENSORS = """\
Frames: world (z up); base_link (x forward, z up) on the floor; camera_depth_optical_frame
(z forward, x right, y down) 0.25 m forward and 0.30 m above base_link, level, on /tf_static.
Truth: /mocap/pose (PoseStamped, world, 120 Hz), exact pose of base_link incl. floor sway.
Floor: roll and pitch sway within +-1 deg and heave within +-1 cm, smooth in position
(sums of two plane waves, wavelengths 0.6-1.8 m, random per seed).
Wheels: /wheel_encoders (JointState left_wheel, right_wheel; cumulative integer counts as float)
at 50 Hz, kappa_1 = 7880 counts/m, kappa_2 = 0.44 m track; the wheels turn by the commanded
distance times (1 + scale + slip), scale ~ N(0, 0.005) per wheel and run, slip ~ N(0, 0.02) per
sample. /odom (nav_msgs/Odometry, odom -> base_link, 50 Hz): dead reckoning from the counts
(midpoint rule), twist in the body frame, twist covariance diag(1e-4, 1e-5, 1e-5, 4e-5, 4e-5,
4e-4). Depth: Kinect model at 10 Hz, 57 x 43 deg FOV (default 640x480, option depth_size),
0.5-5 m; inverse-depth noise sigma 1.43e-3 1/m, i.e. sigma_z = 1.43e-3 z^2 (5.7 mm at 2 m);
disparity quantised in steps of 2.5e-3 1/m (depth step 2.5e-3 z^2: 1 cm at 2 m); holes beyond
80 deg incidence and at depth edges between surfaces (jump > max(5 cm, 4 % z)); as /camera/depth/image_raw
(16UC1 mm) + /camera/depth/camera_info, or (depth_as=points) organized /camera/depth/points.
Map side file <stem>.map.ply: points drawn uniformly on every surface (1000 per m^2, option
map_density_per_m2) with normals facing the visible side. First stamp 1700000000 s.
Options (--set key=value): depth_as, depth_size, depth_rate_hz, odom_rate_hz, mocap_rate_hz,
counts_per_m, slip_std, scale_std, sigma_q_per_m, disparity_step_per_m, map_density_per_m2."""

_ROOM = ("World: 5 m x 4 m area (x -0.5..4.5, y -1.5..2.5), floor and four 2 m walls, no "
         "ceiling, six boxes 0.3-0.8 m high as landmarks.")

LINE = register(Scenario(
    "kinect-line", "Kinect + wheel odometry, 1.8 m straight line in a 5 m x 4 m room with boxes",
    f"{_ROOM}\nTrajectory (14 s): still 1 s at (0, 0.5) facing +x, 1.8 m straight at 0.15 m/s "
    "towards the far wall (both wheels 0.15 m/s), still 1 s.\n"
    f"{_SENSORS}\nTests: scan matching against the map on a linear trajectory, where IEKF and "
    "MEKF should agree (Barczyk et al. 2015, first experiment).",
    14.0, make_line))

CIRCLE = register(Scenario(
    "kinect-circle", "Kinect + wheel odometry, two counter-clockwise circles (r 0.75 m)",
    f"{_ROOM}\nTrajectory (35 s): still 1 s at (1.5, 0.4) facing +x, then two identical "
    "counter-clockwise circles of radius 0.75 m about (1.5, 1.15), 16.5 s each (constant wheel "
    "speeds left {:.4f}, right {:.4f} m/s), still 1 s.\n".format(*circle_wheel_speeds()) +
    f"{_SENSORS}\nTests: a nonlinear trajectory where the IEKF should beat the MEKF "
    "(Barczyk et al. 2015, second experiment).",
    35.0, make_circle))

CORRIDOR = register(Scenario(
    "kinect-corridor", "Kinect in a 15 m featureless corridor: ICP unconstrained along its axis",
    "World: corridor 15 m long (x 0..15), 2 m wide (y -1..1), 2.4 m high: floor, ceiling, two "
    "side walls and two end walls, no boxes.\nTrajectory (22 s): still 1 s at (4, 0) facing +x, "
    "5 m along the axis at 0.25 m/s, still 1 s; the end walls stay beyond the 5 m range, the "
    "ceiling beyond the vertical field of view, so only the side walls and the floor are seen.\n"
    f"{_SENSORS}\nTests: the degenerate case: the ICP covariance must be (near) infinite along x.",
    22.0, make_corridor))

__all__ = ["IndoorOptions", "make_line", "make_circle", "make_corridor", "mocap_room",
           "corridor", "camera_pose", "circle_wheel_speeds"]
