"""Scenario ``laser-building``: a fixed 2-D laser scanner on a robot touring a building.

World: one storey of a building, 32 m x 18 m, cut by a horizontal scan plane: a corridor along
x with rooms north and south of it, a hall with pillars, doorways, wall pilasters and boxes.
Walls are 0.2 m thick, so a doorway shows its jambs; every surface is a vertical face, so the
scene is a set of 2-D line segments (``<stem>.segments.json``, the ``laser-lines`` format).

Robot: differential drive through a closed tour of the building (straight legs joined by
circular arcs of ``turn_radius_m``, driven at ``speed_mps``; ``laps`` times), still for 1 s
before and after. Truth ``/mocap/pose`` is the closed-form pose of ``base_link``.

Sensor: a SICK/Hokuyo-like scanner (ROS ``sensor_msgs/LaserScan``) on ``base_link`` at a fixed
offset and yaw (``/tf_static`` ``base_link`` -> ``laser``). Its mirror turns once per scan, so
beam ``i`` of a scan is taken ``i * time_increment`` after the first,
``time_increment = angle_step / (360 deg * scan_rate)``, and is ray cast from the pose at that
time. Range noise ``sigma(r) = sigma_near + (sigma_far - sigma_near) r / range_max``;
intensity ``I = I_max * reflectivity * cos(incidence) / (1 + (r / 10 m)^2)``, rounded.

Odometry drifts as configured (``/odom``): the wheels report the true mean speed and yaw rate
over each sample interval (from the commanded wheel travel), distorted while the wheels turn as
``v_odo = (1 + odom_scale_error) v + n_v`` and
``w_odo = (1 + odom_yaw_scale_error) w + odom_yaw_bias_rads + n_w`` (white ``n``), and are
dead-reckoned by :class:`~pipelines.simulation.imu.PlanarOdometry`. A still robot reports zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from formats.errors import ConfigError
from formats.records import Header, LaserScan, TFMessage, Transform
from pipelines.simulation.base import (
    NON_NEGATIVE,
    POSITIVE,
    RATE,
    Limit,
    Scenario,
    SimulatedLog,
    Stream,
    check_budget,
    check_run,
    parse_options,
    register,
)
from pipelines.simulation.imu import (
    NS_PER_S,
    START_NS,
    Message,
    PlanarOdometry,
    merge_streams,
    quat_from_yaw,
    sample_times_ns,
)
from pipelines.simulation.kinematics import DiffDrive, Segment
from pipelines.simulation.laser import LineWorld, cast_rays, planar_mocap_stream

NAME = "laser-building"
MAX_BEAMS = 16384  # beams a scan (ray casting holds ~50 bytes per beam and segment)
BUILDING_M = (32.0, 18.0)  # outer size; the outer walls' corner is the world origin
WALL_M = 0.2  # wall thickness
INTENSITY_RANGE_M = 10.0  # range at which the return has fallen to half
STILL_S = 1.0  # the robot stands still this long before and after the tour
REFLECTIVITY = {"wall": 0.8, "pillar": 0.6, "box": 0.35}

# --- floor plan (metres, world frame; x east, y north) --------------------------------------
# Corridor: y 8.0..10.4 along the whole building. North of it rooms N1..N4 (x split at 8, 16,
# 24), south of it the hall (x < 16, three pillars) and rooms S2, S3 (x split at 24).
CORRIDOR_Y = (7.8, 8.0, 10.4, 10.6)  # south wall y0, y1; north wall y0, y1
DOORS_SOUTH = ((1.0, 2.6), (11.2, 12.8), (19.0, 20.0), (27.5, 28.5))  # hall x2, S2, S3
DOORS_NORTH = ((5.0, 6.0), (11.5, 12.5), (19.0, 20.0), (27.5, 28.5))  # N1..N4
PARTITIONS = (  # x0, y0, y1, doors along y
    (8.0, 10.6, 17.8, ()), (16.0, 10.6, 17.8, ((15.0, 16.0),)), (24.0, 10.6, 17.8, ()),
    (16.0, 0.2, 7.8, ((1.5, 2.5),)), (24.0, 0.2, 7.8, ((1.5, 2.5),)),
)
PILLARS = ((5.0, 4.5), (8.5, 4.5), (12.0, 4.5))  # 0.4 m square, centres
PILASTERS = ((8.0, 8.0, 8.4, 8.2), (24.0, 8.0, 24.4, 8.2), (16.0, 10.2, 16.4, 10.4))
BOXES = (  # centre, size (along its own x, y), yaw deg
    ((3.5, 14.2), (1.0, 0.6), 20.0), ((14.2, 12.8), (0.8, 0.5), -10.0),
    ((22.0, 13.0), (1.2, 0.6), 30.0), ((20.0, 5.0), (0.8, 0.8), 35.0),
    ((30.0, 5.0), (1.2, 0.5), -15.0), ((9.0, 1.5), (1.0, 0.6), 15.0),
)
# Closed tour of base_link (starts and ends at the first point heading +x): N1 loop, N2 -> N3
# through their side door, N4 loop, straight across the corridor into S3, west through S2 into
# the hall, around the pillars, back to the corridor.
TOUR = (
    (3.0, 9.2), (5.5, 9.2), (5.5, 16.5), (1.5, 16.5), (1.5, 12.0), (5.5, 12.0), (5.5, 9.2),
    (12.0, 9.2), (12.0, 15.5), (19.5, 15.5), (19.5, 9.2), (28.0, 9.2), (28.0, 16.5),
    (25.5, 16.5), (25.5, 12.0), (28.0, 12.0), (28.0, 2.0), (14.0, 2.0), (14.0, 6.5),
    (1.8, 6.5), (1.8, 9.2), (3.0, 9.2),
)


@dataclass(frozen=True)
class _Rect:
    """An axis-aligned solid (wall piece, pillar): ``x0 < x1``, ``y0 < y1``."""

    name: str
    kind: str
    x0: float
    y0: float
    x1: float
    y1: float


def _wall(name: str, lo: float, hi: float, across: tuple[float, float],
          doors: tuple[tuple[float, float], ...], along_x: bool) -> list[_Rect]:
    """Pieces of a wall from ``lo`` to ``hi`` (along x or y) with ``doors`` cut out."""
    cuts = [lo, *[v for d in sorted(doors) for v in d], hi]
    out = []
    for k in range(0, len(cuts), 2):
        a, b = cuts[k], cuts[k + 1]
        tag = f"{name}_{k // 2}" if doors else name
        out.append(_Rect(tag, "wall", a, across[0], b, across[1]) if along_x
                   else _Rect(tag, "wall", across[0], a, across[1], b))
    return out


def _solids() -> list[_Rect]:
    w = WALL_M
    sx, sy = BUILDING_M
    rects = [
        _Rect("outer_south", "wall", 0.0, 0.0, sx, w),
        _Rect("outer_north", "wall", 0.0, sy - w, sx, sy),
        _Rect("outer_west", "wall", 0.0, w, w, sy - w),
        _Rect("outer_east", "wall", sx - w, w, sx, sy - w),
    ]
    ys = CORRIDOR_Y
    rects += _wall("corridor_south", w, sx - w, (ys[0], ys[1]), DOORS_SOUTH, True)
    rects += _wall("corridor_north", w, sx - w, (ys[2], ys[3]), DOORS_NORTH, True)
    for x0, y0, y1, doors in PARTITIONS:
        side = "n" if y0 > ys[1] else "s"
        rects += _wall(f"partition_{side}_x{x0:g}", y0, y1, (x0, x0 + w), doors, False)
    for i, (cx, cy) in enumerate(PILLARS):
        rects.append(_Rect(f"pillar{i}", "pillar", cx - 0.2, cy - 0.2, cx + 0.2, cy + 0.2))
    for i, (x0, y0, x1, y1) in enumerate(PILASTERS):
        rects.append(_Rect(f"pilaster{i}", "wall", x0, y0, x1, y1))
    return rects


def _exposed_faces(rects: list[_Rect]) -> list[tuple[str, str, np.ndarray]]:
    """Faces of the union of ``rects``: each face minus where another solid lies against it,
    collinear touching pieces merged. ``(name, kind, (2, 2) start/end)``, free side on the
    left of start -> end."""
    eps = 1e-9
    pieces: dict[tuple[int, float, int], list[tuple[float, float, str, str]]] = {}
    for r in rects:
        # (axis the face is normal to, coordinate, outward sign, span lo, span hi, side name)
        for axis, c, sgn, lo, hi, side in ((1, r.y0, -1, r.x0, r.x1, "s"), (1, r.y1, 1, r.x0, r.x1, "n"),
                                           (0, r.x0, -1, r.y0, r.y1, "w"), (0, r.x1, 1, r.y0, r.y1, "e")):
            spans = [(lo, hi)]
            for o in rects:
                if o is r:
                    continue
                olo, ohi = (o.y0, o.y1) if axis == 1 else (o.x0, o.x1)  # across the face
                slo, shi = (o.x0, o.x1) if axis == 1 else (o.y0, o.y1)  # along the face
                # the point just outside the face lies in o
                inside = (olo < c - eps and ohi >= c - eps) if sgn < 0 else (olo <= c + eps < ohi)
                if not inside:
                    continue
                spans = [(a, b) for s0, s1 in spans
                         for a, b in ((s0, min(s1, slo)), (max(s0, shi), s1)) if b - a > eps]
            # faces on the outside of the building are never seen
            mid = 0.5 * (lo + hi)
            probe = (mid, c + sgn * 1e-6) if axis == 1 else (c + sgn * 1e-6, mid)
            if not (0.0 < probe[0] < BUILDING_M[0] and 0.0 < probe[1] < BUILDING_M[1]):
                continue
            for a, b in spans:
                pieces.setdefault((axis, round(c, 9), sgn), []).append((a, b, f"{r.name}_{side}",
                                                                       r.kind))
    faces = []
    for (axis, c, sgn), spans in sorted(pieces.items()):
        spans.sort()
        merged = [list(spans[0])]
        for a, b, name, kind in spans[1:]:
            if a <= merged[-1][1] + eps:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b, name, kind])
        count: dict[str, int] = {}
        for _, _, name, _ in merged:
            count[name] = count.get(name, 0) + 1
        seen: dict[str, int] = {}
        for a, b, name, kind in merged:
            label = name
            if count[name] > 1:
                label = f"{name}{seen.get(name, 0)}"
                seen[name] = seen.get(name, 0) + 1
            # free side (outward normal) on the left: left of +x is +y, left of +y is -x
            lo_hi = (a, b) if (sgn > 0) == (axis == 1) else (b, a)
            pts = [[t, c] if axis == 1 else [c, t] for t in lo_hi]
            faces.append((label, kind, np.array(pts, dtype=float)))
    return faces


def building_world() -> tuple[LineWorld, np.ndarray]:
    """The building's faces as a :class:`LineWorld` and each face's reflectivity ``(S,)``."""
    faces = _exposed_faces(_solids())
    for i, ((cx, cy), (sx, sy), yaw_deg) in enumerate(BOXES):
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        # clockwise corners, so the outside is on the left of each face
        corners = [np.array([cx + c * u - s * v, cy + s * u + c * v])
                   for u, v in ((-sx / 2, -sy / 2), (-sx / 2, sy / 2), (sx / 2, sy / 2),
                                (sx / 2, -sy / 2))]
        faces += [(f"box{i}_face{k}", "box", np.stack([corners[k], corners[(k + 1) % 4]]))
                  for k in range(4)]
    names = tuple(n for n, _, _ in faces)
    if len(set(names)) != len(names):
        raise AssertionError("laser-building: face names are not unique")
    return (LineWorld(names, np.stack([f for _, _, f in faces])),
            np.array([REFLECTIVITY[k] for _, k, _ in faces]))


def tour_phases(points: tuple[tuple[float, float], ...], speed_mps: float,
                radius_m: float) -> list[tuple[float, float, float]]:
    """``(duration_s, v, omega)`` phases driving the polyline ``points`` at ``speed_mps``,
    each corner rounded by a circular arc of ``radius_m`` (tangent length ``R tan(|turn|/2)``).

    Raises:
        ConfigError: a leg is too short for the arcs at its ends.
    """
    p = np.asarray(points, dtype=float)
    d = np.diff(p, axis=0)
    length = np.linalg.norm(d, axis=1)
    head = np.arctan2(d[:, 1], d[:, 0])
    turn = (np.diff(head) + math.pi) % (2 * math.pi) - math.pi  # at interior points
    tangent = radius_m * np.tan(np.abs(turn) / 2)
    phases: list[tuple[float, float, float]] = []
    for j in range(len(length)):
        straight = length[j] - (tangent[j - 1] if j > 0 else 0.0) - (tangent[j] if j < len(turn) else 0.0)
        if straight < -1e-9:
            raise ConfigError(f"scenario {NAME}: option turn_radius_m={radius_m:g}: too large "
                              f"for the tour (leg {j} is {length[j]:g} m)")
        if straight > 1e-9:
            phases.append((straight / speed_mps, speed_mps, 0.0))
        if j < len(turn) and abs(turn[j]) > 1e-12:
            phases.append((radius_m * abs(turn[j]) / speed_mps, speed_mps,
                           math.copysign(speed_mps / radius_m, turn[j])))
    return phases


@dataclass(frozen=True)
class LaserBuildingOptions:
    """Options of ``laser-building`` (``--set key=value``); see ``docs/simulate.md``.

    Attributes:
        fov_deg, angle_step_deg: field of view (centred on the ``laser`` x axis) and beam
            spacing; ``floor(fov / step) + 1`` beams from ``-fov / 2``.
        clockwise: the mirror turns the other way: beams from ``+fov / 2`` down, published
            with ``angle_min > angle_max`` and a negative ``angle_increment`` (as drivers of
            scanners mounted or configured that way do).
        scan_rate_hz: scans (mirror turns) per second.
        range_min_m, range_max_m: valid span (REP 117: -inf too close, +inf too far or no hit).
        sigma_near_m, sigma_far_m: range noise std at 0 m and at ``range_max_m`` (linear).
        dropout_prob: chance a valid return is lost (NaN); grazing returns
            (``cos(incidence) < min_cos_incidence``) are NaN too.
        intensity_max: intensity of a perfect reflector at normal incidence, short range.
        laser_x_m, laser_y_m, laser_z_m, laser_yaw_deg: ``base_link`` -> ``laser``.
        speed_mps, turn_radius_m, track_width_m, laps: the tour.
        odom_rate_hz, odom_scale_error, odom_yaw_scale_error, odom_yaw_bias_rads,
            odom_sigma_v_mps, odom_sigma_w_rads: odometry and its drift (module docstring).
        mocap_rate_hz: ground-truth rate.
        noise: ``false`` gives exact ranges, no dropouts and drift-only odometry.
    """

    fov_deg: float = 180.0
    angle_step_deg: float = 0.25
    clockwise: bool = False
    scan_rate_hz: float = 40.0
    range_min_m: float = 0.1
    range_max_m: float = 30.0
    sigma_near_m: float = 0.01
    sigma_far_m: float = 0.03
    dropout_prob: float = 0.002
    min_cos_incidence: float = 0.05
    intensity_max: float = 1000.0
    laser_x_m: float = 0.20
    laser_y_m: float = 0.05
    laser_z_m: float = 0.30
    laser_yaw_deg: float = 1.0
    speed_mps: float = 0.6
    turn_radius_m: float = 0.6
    track_width_m: float = 0.40
    laps: int = 1
    odom_rate_hz: float = 50.0
    odom_scale_error: float = 0.02
    odom_yaw_scale_error: float = 0.01
    odom_yaw_bias_rads: float = 0.001
    odom_sigma_v_mps: float = 0.005
    odom_sigma_w_rads: float = 0.005
    mocap_rate_hz: float = 120.0
    noise: bool = True

    LIMITS: ClassVar[dict[str, Limit]] = {
        "fov_deg": Limit(0.0, 360.0, lo_open=True), "angle_step_deg": POSITIVE,
        "scan_rate_hz": RATE, "range_min_m": NON_NEGATIVE, "range_max_m": POSITIVE,
        "sigma_near_m": NON_NEGATIVE, "sigma_far_m": NON_NEGATIVE,
        "dropout_prob": Limit(0.0, 1.0), "min_cos_incidence": Limit(0.0, 1.0),
        "intensity_max": POSITIVE, "laser_x_m": Limit(-1.0, 1.0), "laser_y_m": Limit(-1.0, 1.0),
        "laser_yaw_deg": Limit(-180.0, 180.0), "speed_mps": Limit(0.0, 3.0, lo_open=True),
        "turn_radius_m": Limit(0.0, 1.0, lo_open=True), "track_width_m": POSITIVE,
        "laps": Limit(1, 1000), "odom_rate_hz": RATE,
        "odom_scale_error": Limit(-0.5, 0.5), "odom_yaw_scale_error": Limit(-0.5, 0.5),
        "odom_yaw_bias_rads": Limit(-0.5, 0.5), "odom_sigma_v_mps": NON_NEGATIVE,
        "odom_sigma_w_rads": NON_NEGATIVE, "mocap_rate_hz": RATE,
    }

    @property
    def n_beams(self) -> int:
        return int(math.floor(self.fov_deg / self.angle_step_deg + 1e-9)) + 1

    @property
    def angles_rad(self) -> np.ndarray:
        """``(n_beams,)`` beam angles in the ``laser`` frame, in the order they are taken."""
        a = math.radians(-0.5 * self.fov_deg) + math.radians(self.angle_step_deg) * np.arange(
            self.n_beams)
        return -a if self.clockwise else a

    @property
    def time_increment_s(self) -> float:
        """Time between beams: the mirror turns 360 deg per scan."""
        return self.angle_step_deg / 360.0 / self.scan_rate_hz

    def range_sigma_m(self, range_m: np.ndarray) -> np.ndarray:
        """Range noise std at true range ``range_m``."""
        r = np.asarray(range_m, dtype=float)
        return self.sigma_near_m + (self.sigma_far_m - self.sigma_near_m) * r / self.range_max_m

    def intensity(self, range_m: np.ndarray, cos_incidence: np.ndarray,
                  reflectivity: np.ndarray) -> np.ndarray:
        """Reported intensity (whole counts) of a return."""
        r = np.asarray(range_m, dtype=float)
        return np.round(self.intensity_max * reflectivity * cos_incidence
                        / (1.0 + (r / INTENSITY_RANGE_M) ** 2))

    def drive(self) -> DiffDrive:
        """The true motion: still, ``laps`` x the tour, still (from :data:`TOUR`)."""
        half = 0.5 * self.track_width_m
        tour = tour_phases(TOUR, self.speed_mps, self.turn_radius_m) * self.laps
        phases = [(STILL_S, 0.0, 0.0), *tour, (STILL_S, 0.0, 0.0)]
        return DiffDrive(tuple(Segment(t, v - w * half, v + w * half) for t, v, w in phases),
                         self.track_width_m, TOUR[0], 0.0)

    def odometry_drive(self) -> DiffDrive:
        """What noise-free odometry dead-reckons, in the ``odom`` frame (the start pose): every
        moving phase with ``v (1 + scale)`` and ``w (1 + yaw_scale) + yaw_bias``."""
        true = self.drive()
        half = 0.5 * self.track_width_m
        segs = []
        for s in true.segments:
            v = 0.5 * (s.v_left_mps + s.v_right_mps)
            w = (s.v_right_mps - s.v_left_mps) / self.track_width_m
            if v != 0.0 or w != 0.0:
                v = v * (1.0 + self.odom_scale_error)
                w = w * (1.0 + self.odom_yaw_scale_error) + self.odom_yaw_bias_rads
            segs.append(Segment(s.duration_s, v - w * half, v + w * half))
        return DiffDrive(tuple(segs), self.track_width_m, (0.0, 0.0), 0.0)


class LaserBuildingModel:
    """Noise-free geometry of every scan; the generator adds noise to it."""

    def __init__(self, opt: LaserBuildingOptions) -> None:
        self.opt = opt
        self.world, self.reflectivity = building_world()
        self._face_a = self.world.segments[:, 0]
        e = self.world.segments[:, 1] - self._face_a
        self._normal = np.column_stack([-e[:, 1], e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
        self.drive = opt.drive()
        self.scan_period_ns = round(NS_PER_S / opt.scan_rate_hz)
        self.angles_rad = opt.angles_rad
        self.beam_offsets_ns = np.round(np.arange(opt.n_beams) * opt.time_increment_s
                                        * NS_PER_S).astype(np.int64)

    def scan_start_ns(self, k: int) -> int:
        return START_NS + k * self.scan_period_ns

    def n_scans(self, duration_s: float) -> int:
        """Scans whose last beam falls inside the log."""
        last = int(self.beam_offsets_ns[-1])
        return max(0, int((duration_s * NS_PER_S - last - 1) // self.scan_period_ns) + 1)

    def exact_scan(self, k: int) -> dict[str, np.ndarray]:
        """Noise-free scan ``k``, each beam cast from the laser's pose at its own time.

        Returns:
            dict with ``t_ns`` ``(n,)`` int64, ``origin_xy`` ``(n, 2)`` and
            ``angle_world_rad`` of the beams, ``range_m`` (inf: no surface), ``segment``
            (index, -1 none), ``cos_incidence`` and the ``base_link`` pose ``xy_yaw`` ``(n, 3)``.
        """
        opt = self.opt
        t_ns = self.scan_start_ns(k) + self.beam_offsets_ns
        xyth, _, _ = self.drive.planar((t_ns - START_NS) / NS_PER_S)
        c, s = np.cos(xyth[:, 2]), np.sin(xyth[:, 2])
        origin = np.column_stack([xyth[:, 0] + c * opt.laser_x_m - s * opt.laser_y_m,
                                  xyth[:, 1] + s * opt.laser_x_m + c * opt.laser_y_m])
        ang = xyth[:, 2] + math.radians(opt.laser_yaw_deg) + self.angles_rad
        # a face seen from behind is never the first hit (the laser is in free space): cast
        # only against faces whose free side holds the laser (5 cm margin: exact, ~2x faster)
        front = np.flatnonzero(np.einsum("sk,sk->s", origin[0] - self._face_a, self._normal)
                               > -0.05)
        rng, seg, cos_inc = cast_rays(origin, ang, self.world.segments[front])
        seg = np.where(seg >= 0, front[np.maximum(seg, 0)], -1)
        return {"t_ns": t_ns, "origin_xy": origin, "angle_world_rad": ang, "range_m": rng,
                "segment": seg, "cos_incidence": cos_inc, "xy_yaw": xyth}

    def measure(self, exact: dict[str, np.ndarray],
                rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
        """Reported ``(ranges, intensities)`` float32 per REP 117 (noise drawn from ``rng``)."""
        opt = self.opt
        r, ci, seg = exact["range_m"], exact["cos_incidence"], exact["segment"]
        n = r.shape[0]
        eps = rng.standard_normal(n) if rng is not None else np.zeros(n)
        lost = rng.random(n) < opt.dropout_prob if rng is not None else np.zeros(n, bool)
        hit = np.isfinite(r) & (r <= opt.range_max_m)
        seen = hit & (ci >= opt.min_cos_incidence)
        r_safe = np.where(hit, r, 1.0)
        meas = np.where(seen, r_safe + opt.range_sigma_m(r_safe) * eps,
                        np.where(hit, np.nan, np.inf))
        # out of the span, decided on the true range and on the noisy draw alike
        meas = np.where((meas > opt.range_max_m) | ~hit, np.inf, meas)
        meas = np.where(hit & ((r < opt.range_min_m) | (meas < opt.range_min_m)), -np.inf, meas)
        meas = np.where(np.isfinite(meas) & lost, np.nan, meas)
        valid = np.isfinite(meas)
        refl = self.reflectivity[np.where(seg >= 0, seg, 0)]
        inten = np.where(valid, opt.intensity(r_safe, ci, refl), 0.0)
        return meas.astype(np.float32), inten.astype(np.float32)


def _scan_stream(model: LaserBuildingModel, n_scans: int,
                 rng: np.random.Generator | None) -> Iterator[Message]:
    opt, angles = model.opt, model.angles_rad
    for k in range(n_scans):
        exact = model.exact_scan(k)
        ranges, inten = model.measure(exact, rng)
        stamp = int(exact["t_ns"][0])  # ROS: the header stamp is the first beam's time
        scan = LaserScan(Header(stamp, "laser"), float(angles[0]), float(angles[-1]),
                         (-1.0 if opt.clockwise else 1.0) * math.radians(opt.angle_step_deg),
                         opt.time_increment_s,
                         1.0 / opt.scan_rate_hz, opt.range_min_m, opt.range_max_m, ranges, inten)
        yield "/scan", int(exact["t_ns"][-1]), scan  # published after the last beam


def odometry_rates(drive: DiffDrive, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True mean forward speed and yaw rate over each interval ending at ``t_ns`` (0 at the
    first), from the commanded wheel travel: ``v = ds / dt``, ``w = (d_r - d_l) / (b dt)``."""
    dl, dr = drive.wheel_distance((t_ns - START_NS) / NS_PER_S)
    ds = np.diff(0.5 * (dl + dr), prepend=0.5 * (dl[0] + dr[0]))
    dth = np.diff((dr - dl) / drive.track_width_m, prepend=(dr[0] - dl[0]) / drive.track_width_m)
    dt = np.diff(t_ns, prepend=t_ns[0]) / NS_PER_S
    safe = np.where(dt > 0, dt, 1.0)
    return np.where(dt > 0, ds / safe, 0.0), np.where(dt > 0, dth / safe, 0.0)


def _odom_stream(model: LaserBuildingModel, duration_s: float,
                 rng: np.random.Generator | None) -> Iterator[Message]:
    opt = model.opt
    t_ns = sample_times_ns(START_NS, opt.odom_rate_hz, duration_s)
    if t_ns.size == 0:
        return
    v, w = odometry_rates(model.drive, t_ns)
    moving = (v != 0.0) | (w != 0.0)
    v = v * (1.0 + opt.odom_scale_error)
    w = w * (1.0 + opt.odom_yaw_scale_error) + opt.odom_yaw_bias_rads
    if rng is not None:
        v = v + rng.normal(0.0, opt.odom_sigma_v_mps, v.shape)
        w = w + rng.normal(0.0, opt.odom_sigma_w_rads, w.shape)
    v, w = np.where(moving, v, 0.0), np.where(moving, w, 0.0)
    odo = PlanarOdometry(opt.odom_sigma_v_mps, opt.odom_sigma_w_rads)
    for i, t in enumerate(t_ns.tolist()):
        yield "/odom", t, odo.step(t, float(v[i]), float(w[i]))


def _mocap_stream(model: LaserBuildingModel, duration_s: float) -> Iterator[Message]:
    return planar_mocap_stream(model.drive, model.opt.mocap_rate_hz, duration_s)


def static_transform(opt: LaserBuildingOptions, stamp_ns: int = START_NS) -> TFMessage:
    """``base_link -> laser``: the scanner's offset and yaw."""
    return TFMessage((Transform(Header(stamp_ns, "base_link"), "laser",
                                np.array([opt.laser_x_m, opt.laser_y_m, opt.laser_z_m]),
                                quat_from_yaw(math.radians(opt.laser_yaw_deg))),))


def _check_options(opt: LaserBuildingOptions) -> None:
    """Refuse options that contradict each other (each alone is checked by its Limit)."""
    if isinstance(opt.laps, bool) or not isinstance(opt.laps, int):
        raise ConfigError(f"scenario {NAME}: option laps={opt.laps!r}: expected int")
    if opt.range_max_m <= opt.range_min_m:
        raise ConfigError(f"scenario {NAME}: option range_max_m={opt.range_max_m:g}: must be "
                          f"above range_min_m={opt.range_min_m:g}")
    if opt.angle_step_deg > opt.fov_deg:
        raise ConfigError(f"scenario {NAME}: option angle_step_deg={opt.angle_step_deg:g}: "
                          f"must be at most fov_deg={opt.fov_deg:g}")
    if opt.n_beams > MAX_BEAMS:
        raise ConfigError(f"scenario {NAME}: fov_deg / angle_step_deg gives {opt.n_beams:,} "
                          f"beams a scan, above the limit of {MAX_BEAMS:,}")


def _check_size(opt: LaserBuildingOptions, duration_s: float, n_scans: int) -> None:
    """Refuse, up front, a log too large to generate (``base.check_budget``)."""
    def n(rate_hz: float) -> int:  # len(sample_times_ns(START_NS, rate_hz, duration_s))
        return max(0, math.ceil(duration_s * rate_hz - 1e-9))

    span = f"for {duration_s:g} s"
    check_budget(NAME, [
        Stream("/tf_static", 1, 300),
        Stream("/scan", n_scans, 8 * opt.n_beams + 200, f"scan_rate_hz={opt.scan_rate_hz:g} {span}"),
        Stream("/odom", n(opt.odom_rate_hz), 750, f"odom_rate_hz={opt.odom_rate_hz:g} {span}"),
        Stream("/mocap/pose", n(opt.mocap_rate_hz), 100,
               f"mocap_rate_hz={opt.mocap_rate_hz:g} {span}"),
    ])


def make(seed: int, duration_s: float | None = None, **options: Any) -> SimulatedLog:
    """Build the ``laser-building`` log.

    Args:
        seed: seeds every noise stream (``numpy.random.default_rng`` children: scans, odometry).
        duration_s: log length; default: the tour (``laps`` of it) plus 1 s still at each end.
        **options: any :class:`LaserBuildingOptions` field, typed or as text.

    Returns:
        The lazy message stream, the ``.segments.json`` side file and ``truth`` with
        ``segments`` ``(S, 2, 2)``, ``segment_names``, ``reflectivity``, ``options``, ``model``
        (:class:`LaserBuildingModel`, ``exact_scan(k)``), ``pose_at`` (``base_link`` in world),
        ``odom_pose_at`` (noise-free odometry in ``odom``), ``n_scans``, ``start_ns``,
        ``driven_m`` (path length, all laps), ``motion_end_s``.
    """
    opt = parse_options(LaserBuildingOptions, dict(options), scenario=NAME)
    _check_options(opt)
    model = LaserBuildingModel(opt)
    duration = model.drive.motion_end_s if duration_s is None else duration_s
    check_run(NAME, seed, duration)
    duration = float(duration)
    n_scans = model.n_scans(duration)
    _check_size(opt, duration, n_scans)
    scan_rng, odom_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    noisy = opt.noise

    def messages() -> Iterator[Message]:
        yield "/tf_static", START_NS, static_transform(opt)
        yield from merge_streams(
            _mocap_stream(model, duration),
            _odom_stream(model, duration, odom_rng if noisy else None),
            _scan_stream(model, n_scans, scan_rng if noisy else None),
        )

    odo_drive = opt.odometry_drive()

    def pose_at(t_ns: np.ndarray) -> np.ndarray:
        return model.drive.planar((np.asarray(t_ns) - START_NS) / NS_PER_S)[0]

    def odom_pose_at(t_ns: np.ndarray) -> np.ndarray:
        return odo_drive.planar((np.asarray(t_ns) - START_NS) / NS_PER_S)[0]

    pose_fn: Callable[[np.ndarray], np.ndarray] = pose_at
    odom_fn: Callable[[np.ndarray], np.ndarray] = odom_pose_at
    driven = sum(s.duration_s * 0.5 * (s.v_left_mps + s.v_right_mps) for s in model.drive.segments)
    return SimulatedLog(
        messages=messages(),
        side_files={".segments.json": model.world.as_json()},
        truth={"segments": model.world.segments.copy(), "segment_names": model.world.names,
               "reflectivity": model.reflectivity.copy(), "options": opt, "model": model,
               "pose_at": pose_fn, "odom_pose_at": odom_fn, "n_scans": n_scans,
               "start_ns": START_NS, "driven_m": float(driven),
               "motion_end_s": model.drive.motion_end_s},
    )


def _default_duration_s() -> float:
    return LaserBuildingOptions().drive().motion_end_s


SCENARIO = register(Scenario(
    name=NAME,
    summary="Fixed 180 deg 2-D scanner on a diff-drive robot touring a building; drifting /odom",
    description=(
        "World: one storey, 32 m x 18 m, 0.2 m walls: a corridor (y 8-10.4) with four rooms north,\n"
        "a hall with three 0.4 m pillars and two rooms south, 1-1.6 m doorways, wall pilasters and\n"
        "six boxes; ground-truth faces in <log>.segments.json (world frame, endpoints, free side on\n"
        "the left). Robot: diff drive, a closed 116 m tour through five rooms at 0.6 m/s, 0.6 m\n"
        "arcs at the corners, still 1 s at each end; /mocap/pose (120 Hz) is base_link's pose.\n"
        "Sensor: /scan LaserScan in frame laser (tf_static base_link -> laser at (0.2, 0.05,\n"
        "0.3) m, yaw 1 deg), 180 deg FOV in 0.25 deg steps (721 beams) at 40 Hz, time_increment\n"
        "= step / (360 deg * rate), each beam cast from its own pose; 0.1-30 m (REP 117: -inf\n"
        "near, +inf far or no hit, NaN grazing or a 0.2 % dropout); sigma = 1 cm + 2 cm * r/30 m;\n"
        "intensity = 1000 reflectivity cos(incidence) / (1 + (r/10 m)^2) (walls 0.8, pillars\n"
        "0.6, boxes 0.35). /odom (50 Hz) drifts: distance +2 %, yaw rate x1.01 + 0.001 rad/s\n"
        "while moving, white noise 0.005. Options: fov_deg, angle_step_deg, clockwise, scan_rate_hz,\n"
        "range_max_m, sigma_near_m, sigma_far_m, odom_scale_error, odom_yaw_bias_rads, laps, ...\n"
        "Tests: line extraction and tracking at LIDAR density, odometry correction, loop closure."
    ),
    default_duration_s=_default_duration_s(),
    make=make,
))
