"""Drive the line tracker from decoded log messages (``scanloc run --pipeline lines``).

The caller (the run driver) feeds the messages of the roles below in time order; this module
turns each scan into the tracker's samples (:class:`~pipelines.lines.tracker.ScanSamples`) and
keeps what the writer needs in the run's row stores, so memory stays flat in log length.

====================== ===================================================================
role                   use
====================== ===================================================================
``scan``               LaserScan -> one :meth:`LineTracker.step`: θ_p = angle_min +
                       k · angle_increment, sample k taken k · time_increment after the
                       header stamp (0: the beams taken as simultaneous, with a note),
                       intensities for the range σ (Appendix B) when present
``odom``               nav_msgs/Odometry body twist -> V_R, θ̇_R (time average over the
                       span from the previous scan's last sample to this scan's last;
                       ``odom_twist``: instantaneous or the mean since the last message)
``wheel_encoders``     cumulative counts of the joints ``*left*`` / ``*right*`` -> the same,
                       with κ1, κ2 (Berrabah et al. 2011, eq. 10)
``head_joints``        JointState of the head -> θ_h at every sample's time (interpolated)
``ground_truth``       any pose message: the true pose at each scan, to score the features
                       against ``<log stem>.segments.json`` and draw the truth
====================== ===================================================================

Frames: the features are in ``body_frame`` at each scan's last sample; the odometry frame
(``odom``) is the dead reckoning of the same V_R, θ̇_R the tracker is given, from the first
``/odom`` pose (wheel encoders: from the origin), so the world-frame line map is the tracker's
features composed with the motion it assumed. The sensor offsets l, e, r₀, φ₀ and the head's
zero direction come from TF (``body_frame`` -> ``head_mount_frame``, ``head_frame`` -> the
scan's frame; a fixed scanner: ``body_frame`` -> the scan's frame), each ``sensor_*`` key
overrides its value, and without either the value is 0 with a note saying so.

A scan is processed once the odometry (and the head angle) cover its last sample, or
``motion_wait_s`` of message time later with the last values held (counted).
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from formats import records as r
from formats.errors import ConfigError, DataError, PipelineError, TopicError
from pipelines import lie
from pipelines.common.frames import STATIC_UNTIL_NS, FrameTree
from pipelines.common.odometry import OdometryTwist
from pipelines.common.rows import Columns, RowsFactory
from pipelines.common.startup import replaying
from pipelines.common.wheels import MAX_RATE_RADPS, MAX_SPEED_MPS, WheelEncoders
from pipelines.lines.deadreckoning import DeadReckoningCovariance
from pipelines.lines.model import wrap_angle
from pipelines.lines.motion import (
    AngleHistory,
    PlanarPoses,
    TwistHistory,
    compose_planar,
    planar_of,
)
from pipelines.lines.runconfig import LinesRunConfig
from pipelines.lines.tracker import (
    OPS,
    STATES,
    LineTracker,
    ScanReport,
    ScanSamples,
    SensorGeometry,
)
from pipelines.registry import RunContext, RunnerAdapter, RunResult

MAX_SCAN_DURATION_S = 10.0  # samples × time_increment beyond this is not a scan
MAX_SCAN_TILT_DEG = 5.0  # a fixed scanner's scan plane tilted more than this: degraded
HELD_MOUNT_MAX_M = 0.01  # a fixed scanner's /tf mount that moves more than this is said
HELD_MOUNT_MAX_RAD = math.radians(0.5)
MAX_RANGE_M = 1e5  # a range_max beyond this is taken as "no limit" for scoring's ray cast
PLOT_SCANS_DEFAULT = (0.15, 0.4, 0.65, 0.9)  # fractions of the run drawn when plot_scans is empty
TF_HEAD_POINTS = 9  # head-angle lookups per scan in head = tf mode (interpolated between)
STATE_CODE = {s: i for i, s in enumerate(STATES)}

TRACK_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "scan": ((), np.int64), "t_ns": ((), np.int64), "feature_id": ((), np.int64),
    "state": ((), np.int8), "rho": ((), np.float64), "phi": ((), np.float64),
    "cov": ((2, 2), np.float64), "ray_rho": ((2,), np.float64), "ray_phi": ((2,), np.float64),
    "ends": ((2, 2), np.float64), "ends_world": ((2, 2), np.float64),
    "rho_world": ((), np.float64), "phi_world": ((), np.float64),
    "cov_world": ((2, 2), np.float64), "length": ((), np.float64),
    "age": ((), np.int64), "n_matched": ((), np.int64), "n_updates": ((), np.int64),
    "segment": ((), np.int64), "rho_error": ((), np.float64), "phi_error": ((), np.float64),
    "nees": ((), np.float64),
}
SCAN_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "scan": ((), np.int64), "t0_ns": ((), np.int64), "t_ns": ((), np.int64),
    "n_samples": ((), np.int64), "v": ((), np.float64), "w": ((), np.float64),
    "odom": ((3,), np.float64), "odom_cov": ((3, 3), np.float64), "gt": ((3,), np.float64),
    "n_live": ((), np.int64),
    "n_confirmed": ((), np.int64), "samples_invalid": ((), np.int64),
    "samples_matched": ((), np.int64), "nis_sum": ((), np.float64), "nis_n": ((), np.int64),
    "step_s": ((), np.float64), "motion_covered": ((), np.bool_),
    "laser": ((3,), np.float64),  # laser pose (x, y, yaw) in body_frame at sample 0
}
EVENT_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "scan": ((), np.int64), "sample": ((), np.int64), "t_ns": ((), np.int64),
    "op": ((), np.int8), "id_a": ((), np.int64), "id_b": ((), np.int64),
    "reason": ((), np.int64),
}


def choose_odometry(cfg: LinesRunConfig, available: Mapping[str, str]) -> str:
    """``odom``, ``wheel_encoders`` (``auto``: ``odom`` first: its twist needs no κ1, κ2) or
    ``none`` (a still platform, asked for by name only)."""
    if cfg.odometry == "none":
        return "none"
    if cfg.odometry != "auto":
        if cfg.odometry not in available:
            raise TopicError(f"odometry={cfg.odometry!r} requested but the log has no "
                             f"{cfg.odometry} topic; use --topic {cfg.odometry}=/name")
        return cfg.odometry
    for role in ("odom", "wheel_encoders"):
        if role in available:
            return role
    raise TopicError("no odometry topic: need nav_msgs/Odometry (role odom) or wheel encoders "
                     "(role wheel_encoders); use --topic odom=/name")


def check_scan(scan: r.LaserScan, max_beams: int) -> None:
    """A LaserScan no scanner can give is a data error (skipped and counted with --skip-bad)."""
    n = int(np.asarray(scan.ranges).shape[0]) if np.ndim(scan.ranges) == 1 else -1
    if n < 0:
        raise DataError("LaserScan ranges is not a 1-D array")
    if n == 0:
        raise DataError("LaserScan holds no ranges")
    if n > max_beams:
        raise DataError(f"LaserScan holds {n} ranges, above max_beams = {max_beams}")
    # a negative increment is a clockwise sweep (angle_min > angle_max): read as it is, the
    # tracker follows the sweep's direction
    inc, a0, a1 = float(scan.angle_increment), float(scan.angle_min), float(scan.angle_max)
    if not (math.isfinite(inc) and inc != 0):
        raise DataError(f"LaserScan angle_increment must be a finite non-zero angle, got {inc!r}")
    if not (math.isfinite(a0) and math.isfinite(a1)):
        raise DataError(f"LaserScan angle_min / angle_max must be finite, got {a0!r}, {a1!r}")
    if (n - 1) * abs(inc) > 2 * math.pi + abs(inc):
        raise DataError(f"LaserScan of {n} samples every {abs(inc):g} rad spans more than a turn")
    expect = (a1 - a0) / inc + 1.0
    if abs(expect - n) > 1.5 + 1e-3 * n:
        raise DataError(f"LaserScan holds {n} ranges but angle_min..angle_max every "
                        f"angle_increment gives {expect:.1f}")
    k = np.asarray(scan.intensities)
    if k.size and k.shape != (n,):
        raise DataError(f"LaserScan holds {n} ranges but {k.size} intensities")
    ti = float(scan.time_increment)  # negative: the beams listed last-taken first (in_time_order)
    if not math.isfinite(ti) or n * abs(ti) > MAX_SCAN_DURATION_S:
        raise DataError(f"LaserScan time_increment must be finite and cover at most "
                        f"{MAX_SCAN_DURATION_S:g} s over the scan, got {ti!r}")
    rmin, rmax = float(scan.range_min), float(scan.range_max)
    if not (math.isfinite(rmin) and rmin >= 0) or not (rmax >= rmin) or math.isnan(rmax):
        raise DataError(f"LaserScan range_min / range_max must be 0 <= min <= max, got "
                        f"{rmin!r}, {rmax!r}")


def in_time_order(scan: r.LaserScan, t_ns: int) -> tuple[r.LaserScan, int]:
    """A scan whose ``time_increment`` is negative — its beams listed from the last one taken,
    the stamp that of the first listed (some drivers of scanners mounted or turning the other
    way) — as the same beams in the order they were taken: reversed, ``angle_increment`` and
    ``time_increment`` negated, stamped at the earliest beam. Any other scan as it is."""
    ti = float(scan.time_increment)
    if not ti < 0:
        return scan, t_ns
    n = int(np.asarray(scan.ranges).shape[0])
    t0 = int(t_ns) + int(round((n - 1) * ti * 1e9))
    first = float(scan.angle_min) + (n - 1) * float(scan.angle_increment)
    k = np.asarray(scan.intensities)
    return replace(scan, header=replace(scan.header, stamp_ns=t0), angle_min=first,
                   angle_max=float(scan.angle_min), angle_increment=-float(scan.angle_increment),
                   time_increment=-ti, ranges=np.asarray(scan.ranges)[::-1].copy(),
                   intensities=k[::-1].copy() if k.size else k), t0


@dataclass
class PlotScan:
    """What the scan figures need of one chosen scan (kept in memory: a few scans)."""

    scan: int
    t_ns: int
    angle: np.ndarray  # (N,) beam direction in body_frame (θ_h + θ_p)
    origin: np.ndarray  # (N, 2) O_p in body_frame
    theta_p: np.ndarray
    ranges: np.ndarray
    r_hat: np.ndarray
    S: np.ndarray
    matched: np.ndarray  # (N,) feature id (-1 none)
    valid: np.ndarray
    feature_id: np.ndarray
    state: np.ndarray
    ends: np.ndarray  # (K, 2, 2) body_frame at the last sample
    gate_sigma: float
    gt: np.ndarray | None = None  # (3,) true pose of body_frame at the last sample


@dataclass
class LinesResult:
    """What the writer needs beside the trajectory."""

    tracks: Columns
    scans: Columns
    events: Columns
    reasons: list[str]
    ranges: Columns | None  # per scan, for --export-mcap (None: not kept)
    plot_scans: list[PlotScan]
    world_frame: str
    body_frame: str
    laser_frame: str
    geometry: dict[str, Any]
    head_mode: str
    truth: Any = None  # pipelines.lines.scoring.TrueSegments
    truth_path: str | None = None
    score: Any = None  # pipelines.lines.scoring.ScoreReport
    T_world_odom: np.ndarray | None = None  # (3,) odom frame in the truth's world (x, y, yaw)
    counts: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    options: dict[str, Any] = field(default_factory=dict)
    tracker_s: float = 0.0
    config: Any = None


@dataclass
class _Pending:
    index: int
    t_ns: int
    scan: r.LaserScan

    @property
    def end_ns(self) -> int:
        n = int(np.asarray(self.scan.ranges).shape[0])
        return self.t_ns + round((n - 1) * float(self.scan.time_increment) * 1e9)


@dataclass
class _Done:
    """A processed scan waiting for the ground truth to cover it (for scoring)."""

    index: int
    t0_ns: int
    t_ns: int
    report: ScanReport
    odom: np.ndarray
    odom_cov: np.ndarray  # (3, 3) of the dead-reckoned pose (x, y, yaw)
    v: float
    w: float
    step_s: float
    covered: bool
    laser: np.ndarray
    angle: np.ndarray
    origin: np.ndarray
    max_range: float
    n: int
    plot: PlotScan | None


class LinesRun:
    """Feed messages one at a time (:meth:`feed`), then take :meth:`result`."""

    def __init__(self, cfg: LinesRunConfig, *, roles: Mapping[str, str], frames: FrameTree,
                 rows: RowsFactory | None = None, role_counts: Mapping[str, int] | None = None,
                 log_path: Path | None = None, options: Mapping[str, Any] | None = None) -> None:
        self.cfg = cfg
        self.frames = frames
        self.options = dict(options or {})
        self.odometry_source = choose_odometry(cfg, roles)
        self.head_mode = cfg.head
        if cfg.head == "joint" and "head_joints" not in roles:
            raise TopicError("head=joint but the log has no head JointState (role head_joints); "
                             "use --topic head_joints=/name, or --set head=fixed")
        if cfg.head == "auto" and "head_joints" in roles:
            self.head_mode = "joint"
        self.counts: Counter[str] = Counter()
        self.notes: list[str] = []
        self.degraded: list[str] = []
        self.truth, self.truth_path = self._load_truth(cfg, log_path)
        self.use_gt = "ground_truth" in roles and self.truth is not None
        self.roles_read = tuple(k for k in roles if k == "scan" or k == self.odometry_source
                                or (k == "head_joints" and self.head_mode == "joint")
                                or (k == "ground_truth" and self.use_gt))
        if self.truth is not None and "ground_truth" not in roles:
            self.notes.append(f"true segments {self.truth_path} but no ground-truth poses in the "
                              "log: nothing scored")
        self.tracker = LineTracker(cfg.tracker)
        self.tracks = Columns(TRACK_COLUMNS, rows)
        self.scans = Columns(SCAN_COLUMNS, rows)
        self.events = Columns(EVENT_COLUMNS, rows)
        self.reasons: list[str] = []
        self._reason_ids: dict[str, int] = {}
        self.export = bool(self.options.get("export_mcap"))
        self._rows = rows
        self.ranges: Columns | None = None
        self.twist = TwistHistory()
        self.head = AngleHistory()
        self.gt = PlanarPoses()
        self._pending: deque[_Pending] = deque()
        self._done: deque[_Done] = deque()
        self._latest_ns = -(2**62)
        self._n_scans_in = 0
        self._t_last_ns: int | None = None  # the tracker's time: the last scan's last sample
        self._odom_pose: np.ndarray | None = None
        self._dead_reckoning = DeadReckoningCovariance(
            *((0.0,) * 5 if self.odometry_source == "none" else
              (cfg.odom_noise_v, cfg.odom_noise_omega, cfg.odom_scale_sigma,
               cfg.odom_yaw_scale_sigma, cfg.odom_drift_sigma_radpm)))
        self._odom_t_ns: int | None = None
        self._odom_initial: tuple[int, np.ndarray] | None = None
        self.world_frame = "odom"
        self._odom_twist = OdometryTwist()
        self._wheels = WheelEncoders(cfg.kappa1_counts_per_m, cfg.kappa2_track_m,
                                     "kappa1_counts_per_m", type(cfg).kappa1_counts_per_m,
                                     cfg.wheel_signs, "wheel_signs")
        self._head_idx: int | None = None
        self._geom: dict[str, Any] | None = None
        self._held_mount: tuple[float, float, float] | None = None  # a fixed scanner's /tf mount
        self.laser_frame = ""
        self._scorer: Any = None
        if self.use_gt:
            from pipelines.lines.scoring import SegmentScorer

            self._scorer = SegmentScorer(self.truth)
        self._T_world_odom: np.ndarray | None = None
        n_scans = int((role_counts or {}).get("scan", 0))
        self._plot_set = set(cfg.plot_scans) if cfg.plot_scans else {
            int(round(f * (n_scans - 1))) for f in PLOT_SCANS_DEFAULT} if n_scans else {0}
        self.plot_scans: list[PlotScan] = []
        self.tracker_s = 0.0

    # --- inputs -----------------------------------------------------------------------------
    @staticmethod
    def _load_truth(cfg: LinesRunConfig, log_path: Path | None) -> tuple[Any, str | None]:
        from pipelines.lines.scoring import load_true_segments

        if cfg.segments is not None:
            path = Path(cfg.segments)
            if not path.is_file():
                raise TopicError(f"segments={cfg.segments!r}: no such file")
        elif log_path is not None:
            stem = log_path.name if log_path.is_dir() else log_path.stem
            path = log_path.parent / f"{stem}.segments.json"
            if not path.is_file():
                return None, None
        else:
            return None, None
        return load_true_segments(path), str(path)

    def feed(self, role: str, t_ns: int, record: Any) -> bool:
        """Use one message; returns False if it was not usable (the caller counts it)."""
        if role not in self.roles_read:
            return False
        used = True
        if role == "scan":
            check_scan(record, self.cfg.max_beams)
            if record.time_increment < 0:
                record, t_ns = in_time_order(record, t_ns)
                self.counts["scans_reversed_in_time"] += 1
            if self.odometry_source == "none":
                self._still_until(int(t_ns), record)
            self._pending.append(_Pending(self._n_scans_in, int(t_ns), record))
            self._n_scans_in += 1
            self.counts["scans"] += 1
        elif role == "odom":
            used = self._odom(t_ns, record)
        elif role == "wheel_encoders":
            used = self._wheels(t_ns, record)
        elif role == "head_joints":
            used = self._head(t_ns, record)
        elif role == "ground_truth":
            used = self._truth_pose(record)
        self._latest_ns = max(self._latest_ns, int(t_ns))
        self._process(final=False)
        return used

    def _still_until(self, t_ns: int, scan: r.LaserScan) -> None:
        """``odometry = none``: the platform stands still through this scan's last sample."""
        n = int(np.asarray(scan.ranges).shape[0])
        end = t_ns + round(max(n - 1, 0) * max(float(scan.time_increment), 0.0) * 1e9)
        if self._odom_initial is None:
            self._odom_initial = (t_ns, np.zeros(3))
        until = self.twist.until_ns  # still since then: the gap between scans is covered too
        self.twist.add_interval(t_ns - 1 if until is None else min(until, t_ns - 1), end,
                                0.0, 0.0)

    def _odom(self, t_ns: int, rec: r.Odometry) -> bool:
        tw = self._odom_twist.twist(int(t_ns), rec)  # from the poses when the twist is zero
        v, w = float(tw.v[0]), float(tw.omega[2])
        if not (abs(v) <= MAX_SPEED_MPS and abs(w) <= MAX_RATE_RADPS):
            raise DataError(f"odometry speed {v:g} m/s / rate {w:g} rad/s is not plausible")
        if self._odom_initial is None:
            q = np.asarray(rec.quat_xyzw, dtype=float)
            p = np.asarray(rec.position, dtype=float)
            if np.all(np.isfinite(q)) and np.all(np.isfinite(p)) and np.all(np.abs(q) <= 2) \
                    and np.linalg.norm(q) > 0.5:
                x, y, z, qw = q / np.linalg.norm(q)
                yaw = math.atan2(2 * (qw * z + x * y), 1 - 2 * (y * y + z * z))
                self._odom_initial = (int(t_ns), np.array([p[0], p[1], yaw]))
            else:
                self._odom_initial = (int(t_ns), np.zeros(3))
            self.world_frame = rec.header.frame_id or "odom"
        if tw.from_pose:  # the mean over the interval between the two poses
            self.twist.add_interval(tw.t_prev_ns, int(t_ns), v, w)
        else:
            self.twist.add_sample(int(t_ns), v, w,
                                  interval_mean=self.cfg.odom_twist == "interval")
        self.counts["odometry_samples"] += 1
        return True

    def _wheels(self, t_ns: int, rec: r.JointState) -> bool:
        counts = self._wheels.counts(rec)
        if counts is None:
            raise DataError(f"wheel encoders: {rec.position.shape[0]} positions for joints "
                            f"{list(rec.name)}")
        step = self._wheels.interval(int(t_ns), *counts)
        if self._odom_initial is None:
            self._odom_initial = (int(t_ns), np.zeros(3))
        if step is None:
            return True
        t0, v, w = step
        self.twist.add_interval(t0, int(t_ns), v, w)
        self.counts["odometry_samples"] += 1
        return True

    def _head(self, t_ns: int, rec: r.JointState) -> bool:
        if self._head_idx is None:
            names = list(rec.name)
            want = self.cfg.head_joint
            if want:
                if want not in names:
                    raise PipelineError(f"head_joint={want!r}: the head JointState has joints "
                                        f"{names}")
                self._head_idx = names.index(want)
            elif len(names) == 1:
                self._head_idx = 0
            else:
                like = [i for i, n in enumerate(names) if "head" in n.lower()]
                if len(like) != 1:
                    raise PipelineError(f"head joints {names}: cannot tell which is the head; "
                                        "use --set head_joint=NAME")
                self._head_idx = like[0]
            self.notes.append(f"head angle from joint {names[self._head_idx]!r}")
        pos = np.asarray(rec.position, dtype=float)
        if pos.shape[0] <= self._head_idx:
            raise DataError(f"head JointState: {pos.shape[0]} positions for joints {list(rec.name)}")
        a = float(pos[self._head_idx])
        if not (math.isfinite(a) and abs(a) <= 100.0):
            raise DataError(f"head joint angle must be a finite angle, got {a!r}")
        if not self.head.add(int(t_ns), a):
            return False
        self.counts["head_samples"] += 1
        return True

    def _truth_pose(self, record: Any) -> bool:
        from formats.poses import poses_of

        for p in poses_of(record):
            q = np.asarray(p.quat_xyzw, dtype=float)
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(p.xyz)) and np.all(np.abs(q) <= 2)) \
                    or np.linalg.norm(q) < 0.5:
                return False
            x, y, z, qw = q / np.linalg.norm(q)
            self.gt.add(int(p.stamp_ns), float(p.xyz[0]), float(p.xyz[1]),
                        math.atan2(2 * (qw * z + x * y), 1 - 2 * (y * y + z * z)))
        return True

    # --- scans ------------------------------------------------------------------------------
    def _ready(self, p: _Pending) -> bool:
        end = p.end_ns
        until = self.twist.until_ns
        if until is None or until < end:
            return False
        if self.head_mode == "joint":
            h = self.head.until_ns
            return h is not None and h >= end
        if self.head_mode == "tf" and self._geom is not None:
            avail = self.frames.available_until(self.cfg.body_frame, self.cfg.head_frame)
            return avail is not None and avail >= end
        return True

    def _process(self, final: bool) -> None:
        wait_ns = round(self.cfg.motion_wait_s * 1e9)
        while self._pending:
            p = self._pending[0]
            if not (final or self._ready(p) or self._latest_ns - p.end_ns > wait_ns):
                break
            self._pending.popleft()
            with replaying("scan", p.t_ns):  # an error names this scan, not the message being fed
                self._step(p)
        self._flush(final)

    def _geometry(self, frame: str, t_ns: int) -> dict[str, Any]:
        """The sensor offsets (TF, config, or assumed), resolved at the first scan."""
        cfg, fr = self.cfg, self.frames
        body = cfg.body_frame
        mode = self.head_mode
        if mode == "auto":
            # a turning head is the documented chain body -> head_frame (moving) -> scan frame;
            # a scanner whose transform is only on /tf (ROS 1 static_transform_publisher, a
            # recording without /tf_static) but has no head frame is a fixed scanner
            until = fr.available_until(body, cfg.head_frame) if frame else None
            mode = "tf" if until is not None and until != STATIC_UNTIL_NS \
                and fr.lookup(cfg.head_frame, frame) is not None else "fixed"
            self.head_mode = mode
        tf: dict[str, float] = {}
        upside_down = bool(cfg.sensor_upside_down)
        if mode == "fixed":
            T = fr.lookup(body, frame, t_ns) if frame else None
            if T is None and frame:
                T = fr.lookup(body, frame)
            if T is not None:
                x, y, yaw = planar_of(T)
                tf = {"l_m": x, "e_m": y, "r0_m": 0.0, "phi0_rad": 0.0, "yaw_rad": yaw}
                if fr.available_until(body, frame) != STATIC_UNTIL_NS:
                    self._held_mount = (x, y, yaw)
                    self.notes.append(
                        f"{body} -> {frame} is on /tf, not /tf_static: read at the first scan "
                        "and held (a fixed scanner; a head that turns needs head = tf and its "
                        "head_frame)")
                # the scan plane: the scanner's z axis in body_frame (the beams turn about it)
                z_up = float(T[2, 2])
                if cfg.sensor_upside_down is None:
                    upside_down = z_up < 0.0
                tilt = lie.angle_from_z_deg(T[:3, 2] if z_up >= 0.0 else -T[:3, 2])
                if tilt > MAX_SCAN_TILT_DEG:
                    self.degraded.append(
                        f"the scan plane of {frame} is tilted {tilt:.1f}° from {body}'s (TF): "
                        "the tracker takes every beam as horizontal")
            missing = f"{body} -> {frame or '(no frame id)'}"
        else:
            T_mount = fr.lookup(body, cfg.head_mount_frame) if mode == "joint" else \
                fr.lookup(body, cfg.head_frame, t_ns)
            T_laser = fr.lookup(cfg.head_frame, frame) if frame else None
            if T_mount is not None:
                x, y, yaw_m = planar_of(T_mount)
                tf.update(l_m=x, e_m=y, yaw_rad=yaw_m if mode == "joint" else 0.0)
            if T_laser is not None:
                dx, dy, yaw_l = planar_of(T_laser)
                c, s = math.cos(yaw_l), math.sin(yaw_l)
                # O_p in the laser's own orientation (the beams' angles are in that frame)
                g = SensorGeometry.from_planar_mount((0.0, 0.0), (c * dx + s * dy, -s * dx + c * dy))
                tf.update(r0_m=g.r0_m, phi0_rad=g.phi0_rad)
                tf["yaw_rad"] = tf.get("yaw_rad", 0.0) + yaw_l
            mount = cfg.head_mount_frame if mode == "joint" else cfg.head_frame
            missing = f"{body} -> {mount}, {cfg.head_frame} -> {frame or '(no frame id)'}"
            for T, parent, child in ((T_mount, body, mount), (T_laser, cfg.head_frame, frame)):
                # the head turns about its mount's z and the beams about the laser's: both
                # vertical, or the planar model does not hold
                if T is None:
                    continue
                if T[2, 2] < 0.0:
                    self.degraded.append(
                        f"{child} is upside down in {parent} (TF: its z axis points down): a "
                        "turned-over laser on a rotating head is not mirrored; the tracker "
                        "takes its beams as upright")
                elif (tilt := lie.angle_from_z_deg(T[:3, 2])) > MAX_SCAN_TILT_DEG:
                    self.degraded.append(
                        f"{child} is tilted {tilt:.1f}° from {parent}'s plane (TF): the tracker "
                        "takes every beam as horizontal")
        keys = {"l_m": cfg.sensor_l_m, "e_m": cfg.sensor_e_m, "r0_m": cfg.sensor_r0_m,
                "phi0_rad": cfg.sensor_phi0_rad, "yaw_rad": cfg.sensor_yaw_rad}
        values, source = {}, {}
        for k, over in keys.items():
            if over is not None:
                values[k], source[k] = float(over), "config"
            elif k in tf:
                values[k], source[k] = tf[k], "tf"
            else:
                values[k], source[k] = 0.0, "assumed"
        assumed = [k for k, s in source.items() if s == "assumed"]
        if assumed:
            what = f"the scanner at the origin of {body}, facing forward" if mode == "fixed" \
                else "O_p on the head axis at the origin" if len(assumed) == 5 else "those offsets 0"
            self.notes.append(f"no transform {missing} and no config keys "
                              f"{', '.join('sensor_' + k for k in assumed)}: assumed {what}")
            if not fr.empty and frame:
                # the log has TF, but not to the scans' frame: a broken chain (e.g. a head joint
                # published only as JointState, not read), not a scanner at the body origin
                self.degraded.append(
                    f"the log's TF does not reach the scans' frame "
                    f"({fr.describe(body, frame)}); sensor offsets {', '.join(assumed)} were "
                    "assumed: give the head's joint states, the transform or the sensor_* keys")
            elif frame and (which := [k for k in assumed
                                      if mode != "fixed" or k in ("l_m", "e_m", "yaw_rad")]):
                # no TF at all: where the scanner sits and where it faces is a guess, and a
                # scanner mounted backwards tracks a world turned by π (as ICP's camera at its
                # default pose is degraded)
                self.degraded.append(
                    f"the log has no TF and the config no {', '.join('sensor_' + k for k in which)}"
                    f": {what} was assumed; give the transform ({body} -> {frame}) or those keys")
        over = [k for k, s in source.items() if s == "config"]
        if over and tf:
            self.notes.append(f"sensor offsets {', '.join(over)} from the config, not TF")
        if mode == "fixed" and values["r0_m"] != 0.0:
            self.notes.append("head=fixed with sensor_r0_m != 0: the beams leave r0 from the "
                              "mount point at the fixed yaw")
        if upside_down and mode != "fixed":
            raise ConfigError("sensor_upside_down is for a fixed scanner (head = fixed), "
                              f"this run's head is {mode}")
        if upside_down:
            why = "config" if cfg.sensor_upside_down else "TF: its z axis points down"
            self.notes.append(f"the scanner is mounted upside down ({why}): its beam angles "
                              f"are mirrored into {body}")
        geom = SensorGeometry(values["l_m"], values["r0_m"], values["phi0_rad"], values["e_m"])
        self.tracker.geometry = geom
        self.notes.append(
            f"sensor: head {mode}; l = {values['l_m']:.4g} m, e = {values['e_m']:.4g} m, "
            f"r0 = {values['r0_m']:.4g} m, phi0 = {values['phi0_rad']:.4g} rad, yaw = "
            f"{values['yaw_rad']:.4g} rad ({', '.join(sorted(set(source.values())))})")
        return {"head": mode, **values, "upside_down": upside_down, "source": source,
                "frame": frame}

    def _check_held_mount(self, frame: str, t_ns: int) -> None:
        """A fixed scanner's mount read from /tf at the first scan must not move later: the
        first scan that finds it moved (1 cm, 0.5°) is said once, as a degraded run."""
        T = self.frames.lookup(self.cfg.body_frame, frame, t_ns)
        if T is None:
            return
        x, y, yaw = planar_of(T)
        x0, y0, yaw0 = self._held_mount
        d, dyaw = math.hypot(x - x0, y - y0), abs(wrap_angle(yaw - yaw0))
        if d > HELD_MOUNT_MAX_M or dyaw > HELD_MOUNT_MAX_RAD:
            self.degraded.append(
                f"{self.cfg.body_frame} -> {frame} (on /tf) moved {d * 100:.1f} cm and "
                f"{math.degrees(dyaw):.1f}° after the first scan, held fixed by head = fixed: "
                "for a turning head give head = tf and its head_frame")
            self._held_mount = None

    def _head_angles(self, t: np.ndarray, t0: int, end: int) -> tuple[np.ndarray, bool]:
        """θ_h per sample (without the zero direction), and whether the data covered it."""
        if self.head_mode == "joint":
            return self.head.at(t)
        if self.head_mode == "tf":
            ts = np.linspace(t0, end, TF_HEAD_POINTS).round().astype(np.int64) if end > t0 \
                else np.array([t0], dtype=np.int64)
            yaws, ok = [], True
            for tk in ts.tolist():
                T = self.frames.lookup(self.cfg.body_frame, self.cfg.head_frame, tk)
                if T is None:
                    T = self.frames.lookup(self.cfg.body_frame, self.cfg.head_frame)
                    ok = False
                if T is None:
                    return np.zeros(t.shape), False
                yaws.append(planar_of(T)[2])
            yaws_u = np.unwrap(np.asarray(yaws))
            if ts.size == 1:
                return np.full(t.shape, yaws_u[0]), ok
            return np.interp((t - t0).astype(float), (ts - t0).astype(float), yaws_u), ok
        return np.zeros(t.shape), True

    def _resolve_range_sigma(self, scan: r.LaserScan) -> None:
        """``tracker.range_sigma = "auto"``: the detector-signal calibration of Appendix B for
        a scanner on an articulated head (the paper's sensor), a fixed σ for an ordinary 2-D
        scanner, whose intensities are in its driver's units (said in a note when it has
        them)."""
        tcfg = self.tracker.config
        if tcfg.range_sigma != "auto":
            if tcfg.range_sigma == "intensity" and not len(scan.intensities):
                fb = (f"{tcfg.sigma_fixed_m:g} m (tracker.sigma_fixed_m)"
                      if tcfg.range_sigma_fallback == "fixed" else
                      f"a + b r + c r², {tcfg.sigma_quadratic} (tracker.sigma_quadratic)")
                self.notes.append(f"tracker.range_sigma = intensity, but the scans carry no "
                                  f"intensities: range σ {fb}, the range_sigma_fallback")
            return
        model = "fixed" if self.head_mode == "fixed" else "intensity"
        self.tracker.config = replace(tcfg, range_sigma=model)
        if model == "fixed" and len(scan.intensities):
            self.notes.append(
                f"a fixed 2-D scanner: range σ {tcfg.sigma_fixed_m:g} m for every sample "
                "(tracker.sigma_fixed_m); its intensities are in the driver's units and are not "
                "used (tracker.range_sigma=intensity with tracker.intensity_gain_m calibrated "
                "for this scanner uses them)")

    def _step(self, p: _Pending) -> None:
        scan = p.scan
        if self._geom is None:
            self.laser_frame = scan.header.frame_id
            self._geom = self._geometry(scan.header.frame_id, p.t_ns)
            self._resolve_range_sigma(scan)
            if float(scan.time_increment) == 0.0:
                self.notes.append("LaserScan time_increment is 0: each scan's beams are taken "
                                  "as simultaneous (at its header stamp)")
        geom = self._geom
        if self._held_mount is not None:
            self._check_held_mount(scan.header.frame_id, p.t_ns)
        ranges = np.asarray(scan.ranges, dtype=np.float64)
        n = ranges.shape[0]
        ti_ns = float(scan.time_increment) * 1e9
        t = p.t_ns + np.round(np.arange(n) * ti_ns).astype(np.int64)
        end = int(t[-1])
        with np.errstate(invalid="ignore"):
            self.counts["ranges_nan"] += int(np.count_nonzero(np.isnan(ranges)))
            self.counts["ranges_inf"] += int(np.count_nonzero(np.isinf(ranges)))
        prev = self._t_last_ns
        if prev is not None and p.t_ns < prev:
            self.counts["scans_overlapping"] += 1
        dt0 = 0.0 if prev is None else max(0.0, (p.t_ns - prev) * 1e-9)
        a = p.t_ns if prev is None else min(prev, p.t_ns)
        v, w, covered = self.twist.mean(a, end)
        head, head_ok = self._head_angles(t, p.t_ns, end)
        if not (covered and head_ok):
            self.counts["scans_motion_extrapolated"] += 1
        theta_h = head + geom["yaw_rad"]
        dt = np.empty(n)
        dt[0] = dt0
        dt[1:] = np.diff(t) * 1e-9
        theta_p = float(scan.angle_min) + float(scan.angle_increment) * np.arange(n)
        if geom["upside_down"]:
            theta_p = -theta_p  # the beam at laser angle θ points along −θ in body_frame
        inten = np.asarray(scan.intensities, dtype=np.float64)
        # each sample gets the odometry over its own dt (the scan's mean v, w is kept for the
        # outputs and the odometry dead reckoning, which integrate the same twist)
        edges = np.concatenate([[t[0] - round(dt0 * 1e9)], t])
        v_k, w_k = self.twist.interval_means(edges)
        span_s = (end - int(edges[0])) * 1e-9
        var_v, var_w = self.twist.interpolation_var(int(edges[0]), end)
        samples = ScanSamples(dt, theta_p, theta_h, ranges, v_k, w_k,
                              q_v_extra=var_v / span_s if span_s > 0 else 0.0,
                              q_omega_extra=var_w / span_s if span_s > 0 else 0.0,
                              intensities=inten if inten.size == n else None,
                              range_min_m=float(scan.range_min), range_max_m=float(scan.range_max))
        record = p.index in self._plot_set
        t_start = time.perf_counter()
        report = self.tracker.step(samples, p.index, p.t_ns * 1e-9, record=record)
        step_s = time.perf_counter() - t_start
        self.tracker_s += step_s
        # the odometry pose at the scan's last sample, dead-reckoned with the same V_R, θ̇_R
        # and its covariance (the odometry-frame line map's share of the pose's uncertainty)
        if self._odom_pose is None:
            t_init, pose0 = self._odom_initial if self._odom_initial is not None else (p.t_ns, np.zeros(3))
            v0, w0, _ = self.twist.mean(min(t_init, p.t_ns), end)
            dt_s = max(0.0, (end - t_init) * 1e-9)
            self._dead_reckoning.step(pose0, v0, w0, dt_s)
            self._odom_pose = compose_planar(pose0, v0, w0, dt_s)
        else:
            dt_s = max(0.0, (end - prev) * 1e-9)
            self._dead_reckoning.step(self._odom_pose, v, w, dt_s)
            self._odom_pose = compose_planar(self._odom_pose, v, w, dt_s)
        self._t_last_ns = max(end, prev or end)
        self.twist.prune(self._t_last_ns - round(2e9))
        self.head.prune(self._t_last_ns - round(2e9))
        angle = theta_h + theta_p
        origin = self.tracker.geometry.projection_centre(theta_h)
        laser_xy = origin[0]
        rmax = float(scan.range_max)
        plot = None
        if record and report.record is not None:
            rec = report.record
            plot = PlotScan(p.index, end, angle, origin, theta_p, ranges, rec.r_hat, rec.S,
                            rec.feature_id, rec.valid, report.feature_id, report.state,
                            report.endpoints, self.cfg.tracker.gate_sigma)
        self._done.append(_Done(p.index, p.t_ns, end, report, self._odom_pose.copy(),
                                self._dead_reckoning.pose_cov, v, w, step_s,
                                covered and head_ok,
                                np.array([laser_xy[0], laser_xy[1], float(theta_h[0])]),
                                angle, origin, rmax if math.isfinite(rmax) and rmax < MAX_RANGE_M
                                else MAX_RANGE_M, n, plot))
        if self.export:
            self._keep_ranges(scan, p.index)

    def _keep_ranges(self, scan: r.LaserScan, index: int) -> None:
        n = int(np.asarray(scan.ranges).shape[0])
        if self.ranges is None:
            self.ranges = Columns({"scan": ((), np.int64), "ranges": ((n,), np.float32),
                                   "intensities": ((n,), np.float32),
                                   "header": ((6,), np.float64)}, self._rows)
        if self.ranges.ranges.shape[1:] != (n,):
            self.counts["export_scans_other_size"] += 1
            return
        k = np.asarray(scan.intensities, dtype=np.float32)
        self.ranges.append_row({
            "scan": index, "ranges": np.asarray(scan.ranges, dtype=np.float32),
            "intensities": k if k.shape == (n,) else np.zeros(n, np.float32),
            "header": [scan.angle_min, scan.angle_max, scan.angle_increment, scan.time_increment,
                       scan.range_min, scan.range_max]})

    # --- outputs of each scan ---------------------------------------------------------------
    def _flush(self, final: bool) -> None:
        while self._done:
            d = self._done[0]
            gt = None
            if self.use_gt:
                until = self.gt.until_ns
                if not final and (until is None or until < d.t_ns):
                    break
                gt = self.gt.at(d.t_ns)
            self._done.popleft()
            self._write(d, gt)
            if self.use_gt:
                self.gt.prune(d.t_ns - round(1e9))

    def _reason(self, text: str) -> int:
        k = self._reason_ids.get(text)
        if k is None:
            k = self._reason_ids[text] = len(self.reasons)
            self.reasons.append(text)
        return k

    def _write(self, d: _Done, gt: np.ndarray | None) -> None:
        from pipelines.lines.scoring import ScanDetections, line_to_world, points_to_world

        rep = d.report
        m = rep.feature_id.shape[0]
        ends_w = points_to_world(rep.endpoints, d.odom) if m else np.zeros((0, 2, 2))
        rho_w, phi_w, cov_w = line_to_world(rep.rho, rep.phi, rep.cov, d.odom, d.odom_cov) \
            if m else (np.zeros(0), np.zeros(0), np.zeros((0, 2, 2)))
        seg = np.full(m, -1, dtype=np.int64)
        drho = np.full(m, np.nan)
        dphi = np.full(m, np.nan)
        nees = np.full(m, np.nan)
        if gt is not None and self._T_world_odom is None:
            # the odom frame in the truth's world, from the first scored scan
            c, s = math.cos(gt[2] - d.odom[2]), math.sin(gt[2] - d.odom[2])
            x, y = d.odom[0], d.odom[1]
            self._T_world_odom = np.array([gt[0] - (c * x - s * y), gt[1] - (s * x + c * y),
                                           math.remainder(gt[2] - d.odom[2], 2 * math.pi)])
        if gt is not None and self._scorer is not None and d.index % self.cfg.score_every == 0:
            conf = np.flatnonzero((rep.state == "confirmed")
                                  & np.all(np.isfinite(rep.endpoints.reshape(m, 4)), axis=1)
                                  & np.all(np.isfinite(rep.cov.reshape(m, 4)), axis=1))
            det = ScanDetections(gt, rep.rho[conf], rep.phi[conf], rep.cov[conf],
                                 rep.endpoints[conf], d.angle, d.origin, d.max_range,
                                 rep.feature_id[conf])
            res = self._scorer.add_scan(det)
            seg[conf] = res.segment
            drho[conf], dphi[conf], nees[conf] = res.rho_error, res.phi_error, res.nees
            self.counts["scans_scored"] += 1
        state = np.array([STATE_CODE[s] for s in rep.state.tolist()], dtype=np.int8)
        for i in range(m):
            self.tracks.append_row({
                "scan": d.index, "t_ns": d.t_ns, "feature_id": rep.feature_id[i],
                "state": state[i], "rho": rep.rho[i], "phi": rep.phi[i], "cov": rep.cov[i],
                "ray_rho": rep.ray_rho[i], "ray_phi": rep.ray_phi[i], "ends": rep.endpoints[i],
                "ends_world": ends_w[i], "rho_world": rho_w[i], "phi_world": phi_w[i],
                "cov_world": cov_w[i],
                "length": rep.length_m[i], "age": rep.age_scans[i], "n_matched": rep.n_matched[i],
                "n_updates": rep.n_updates[i], "segment": seg[i], "rho_error": drho[i],
                "phi_error": dphi[i], "nees": nees[i]})
        for e in rep.events:
            self.events.append_row({
                "scan": e.scan_index, "sample": e.sample_index,
                "t_ns": round(e.stamp_s * 1e9) if e.sample_index >= 0 else d.t_ns,
                "op": OPS.index(e.op), "id_a": e.feature_ids[0],
                "id_b": e.feature_ids[1] if len(e.feature_ids) > 1 else -1,
                "reason": self._reason(e.reason)})
            self.counts[f"events_{e.op}"] += 1
        for k, c in rep.counts.items():
            self.counts[k] += c
        live = state != STATE_CODE["deleted"]
        self.scans.append_row({
            "scan": d.index, "t0_ns": d.t0_ns, "t_ns": d.t_ns, "n_samples": d.n, "v": d.v,
            "w": d.w, "odom": d.odom, "odom_cov": d.odom_cov, "gt": gt if gt is not None else np.full(3, np.nan),
            "n_live": int(live.sum()), "n_confirmed": int((state == STATE_CODE["confirmed"]).sum()),
            "samples_invalid": rep.counts.get("samples_invalid", 0),
            "samples_matched": rep.counts.get("samples_matched", 0),
            "nis_sum": float(np.sum(rep.nis)), "nis_n": int(rep.nis.shape[0]),
            "step_s": d.step_s, "motion_covered": d.covered, "laser": d.laser})
        if d.plot is not None:
            d.plot.gt = gt
            self.plot_scans.append(d.plot)

    # --- result -----------------------------------------------------------------------------
    def finish(self) -> None:
        self._process(final=True)

    def result(self) -> LinesResult:
        self.finish()
        if not len(self.scans):
            raise PipelineError(f"lines: no scan was processed ({self.counts['scans']} read)")
        self._odom_twist.report(self.counts, self.notes)
        counts = dict(sorted(self.counts.items()))
        score = self._scorer.report() if self._scorer is not None and counts.get("scans_scored") \
            else None
        geom = dict(self._geom or {})
        return LinesResult(
            tracks=self.tracks, scans=self.scans, events=self.events, reasons=list(self.reasons),
            ranges=self.ranges, plot_scans=sorted(self.plot_scans, key=lambda s: s.scan),
            world_frame=self.world_frame, body_frame=self.cfg.body_frame,
            laser_frame=self.laser_frame, geometry=geom, head_mode=self.head_mode,
            truth=self.truth, truth_path=self.truth_path, score=score,
            T_world_odom=self._T_world_odom, counts=counts, notes=list(self.notes),
            options=self.options, tracker_s=self.tracker_s, config=self.cfg)

    def close(self) -> None:
        pass


def trajectory(res: LinesResult) -> r.Trajectory:
    """The odometry pose at each scan's last sample (planar, z = 0)."""
    s = res.scans
    odom = np.asarray(s.odom)
    yaw = odom[:, 2]
    quat = np.column_stack([np.zeros(len(yaw)), np.zeros(len(yaw)), np.sin(0.5 * yaw),
                            np.cos(0.5 * yaw)])
    return r.Trajectory(t_ns=np.asarray(s.t_ns), xyz=np.column_stack([odom[:, :2],
                                                                      np.zeros(len(yaw))]),
                        quat_xyzw=quat, frame_id=res.world_frame,
                        meta={"estimate": "odometry dead reckoning at each scan's last sample"})


class LinesPipeline(RunnerAdapter):
    """The run as the driver's :class:`~pipelines.registry.Runner`."""

    run: LinesRun

    def result(self) -> RunResult:
        res = self.run.result()
        counts = res.counts
        notes = list(res.notes)
        degraded = list(self.run.degraded)
        n = counts.get("scans", 0)
        ext = counts.get("scans_motion_extrapolated", 0)
        if ext:
            notes.append(f"{ext} of {n} scans had odometry or head angles that did not cover "
                         "them: the last values were held")
            if ext > 0.2 * max(1, n):
                degraded.append(f"{ext} of {n} scans without odometry / head angles covering them")
        if counts.get("scans_overlapping"):
            notes.append(f"{counts['scans_overlapping']} scans started before the previous one "
                         "ended (header stamps going back, or scans overlapping in time): taken "
                         "in stamp order, the motion between them from the previous scan's end")
        if counts.get("scans_reversed_in_time"):
            notes.append(f"{counts['scans_reversed_in_time']} scans had a negative time_increment "
                         "(beams listed from the last one taken): read in the order taken")
        inv, tot = counts.get("samples_invalid", 0), counts.get("samples_total", 0)
        if inv:
            notes.append(f"{inv} of {tot} range samples invalid (NaN {counts.get('ranges_nan', 0)}, "
                         f"inf {counts.get('ranges_inf', 0)}, the rest outside range_min..range_max)")
        summary = None
        if res.score is not None:
            from pipelines.lines.outputs import score_summary

            summary = score_summary(res)
            notes.append(summary["text"])
        manifest: dict[str, Any] = {
            "odometry_source": self.run.odometry_source, "head": res.head_mode,
            "sensor_geometry": {k: v for k, v in res.geometry.items()},
            "segments": res.truth_path, "tracker_time_s": round(res.tracker_s, 3),
        }
        if summary is not None:
            manifest["lines_score"] = {k: v for k, v in summary.items() if k != "text"}
        from pipelines.lines.outputs import marker_stream, scan_stream

        return RunResult(trajectories={"odom": trajectory(res)}, world_frame=res.world_frame,
                         counts=counts, notes=notes, manifest=manifest, data=res,
                         degraded=degraded,
                         extra_streams=[scan_stream(res), marker_stream(res)]
                         if self.run.export else [])


def make_runner(ctx: RunContext) -> LinesPipeline:
    cfg: LinesRunConfig = ctx.cfg
    return LinesPipeline(LinesRun(cfg, roles=ctx.roles, frames=ctx.frames, rows=ctx.rows,
                                  role_counts=ctx.role_counts, log_path=ctx.log_path,
                                  options=ctx.options))
