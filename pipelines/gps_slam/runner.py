"""Drive the integration filter EKF-I from decoded log messages (``scanloc run --pipeline gps-slam``).

The caller (the run driver) feeds the messages of the roles below in time order; this module
turns each into the filter's inputs (``pipelines.gps_slam.ins``) and gathers the result.

====================== ===================================================================
role                   use
====================== ===================================================================
``gps``                NavSatFix -> ENU position update (``gnss.to_fix``: no-fix, NaN and bad
                       covariances rejected and counted; the innovation gate counted)
``imu``                gyro and specific force, rotated into the body frame (TF
                       ``body_frame`` -> the IMU's frame) -> strapdown at the IMU rate
``wheel_encoders``     cumulative counts of the joints ``*left*`` / ``*right*`` -> forward
                       speed and yaw rate (Berrabah et al. 2011, eq. 10) -> body-velocity
                       update (+ the non-holonomic constraint); without IMU: dead reckoning
``odom``               nav_msgs/Odometry body twist, the same way
``gnss_raw``           scanloc_msgs/GnssEpoch pseudo-ranges -> tightly coupled update with the
                       receiver clock bias and drift in the state (``pseudorange``; config
                       ``gnss``); the fixes are then recorded as the GPS-alone reference only
====================== ===================================================================

Frames: the filter's position is the IMU's; the antenna lever arm (``body_frame`` -> the fix's
frame) and the wheel axle (the body origin) are taken relative to it from TF; the written pose
is the body frame's. The local ENU frame is tangent at ``--origin``, else at the first valid
fix.

The start (one pass, no second read): inputs are held (bounded, ``start_wait_s``) until the first
valid fix gives the position, the IMU's first ``align_window_s`` the roll, pitch and gyro bias
(a start at rest), and the heading is known — ``initial_yaw_deg``, an IMU orientation, or the
direction of the first ``heading_min_travel_m`` of GPS motion, carried back to the start with the
yaw turned meanwhile (gyro or wheels). Then the held inputs after the first fix are replayed.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formats import records as r
from formats.errors import ConfigError, DataError, PipelineError, TopicError, UsageError
from pipelines import lie
from pipelines.common.frames import FrameTree, same_frame
from pipelines.common.odometry import OdometryTwist
from pipelines.common.rows import Columns, RowsFactory
from pipelines.common.startup import StartHold, replaying
from pipelines.common.wheels import MAX_RATE_RADPS, MAX_SPEED_MPS, WheelEncoders, wheel_twist
from pipelines.geodesy import LocalTangentPlane, ecef_to_geodetic, normal_gravity_ms2
from pipelines.gps_slam import gnss, pseudorange
from pipelines.gps_slam.config import chi2_ppf
from pipelines.gps_slam.imu_check import ImuYawCheck
from pipelines.gps_slam.ins import (
    ErrorStateIns,
    InsState,
    align_stationary,
    gps_white_covariance,
    initial_covariance,
)
from pipelines.gps_slam.runconfig import GpsSlamRunConfig
from pipelines.lie import pose_from_xyz_rpy
from pipelines.registry import RunContext, RunnerAdapter, RunResult

TRACK_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "t_ns": ((), np.int64), "xyz": ((3,), np.float64), "quat_xyzw": ((4,), np.float64),
    "P_body": ((6, 6), np.float64), "v_enu": ((3,), np.float64),
    "sigma_enu": ((3,), np.float64), "b_g": ((3,), np.float64), "b_a": ((3,), np.float64),
    "b_gps": ((3,), np.float64), "sigma_b": ((9,), np.float64),
}
FIX_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "t_ns": ((), np.int64), "enu": ((3,), np.float64), "cov": ((3, 3), np.float64),
    "lla": ((3,), np.float64),
}
MAX_INPUT_GAP_NS = 60_000_000_000  # inputs further apart than this are not integrated
UNKNOWN_ROTATION_VAR = math.pi ** 2  # a fix says nothing about the attitude: 1σ = 180°
MAX_SPECIFIC_FORCE_MPS2 = 400.0  # about 40 g: beyond any IMU's range
MAX_START_TILT_DEG = 30.0  # a wheeled robot starts near level: more is a rotated, untransformed IMU
STANDARD_GRAVITY_MPS2 = 9.80665  # 1 g (the unit of an IMU driver that reports in g)
ACCEL_UNIT_TOLERANCE = 0.2  # imu_accel_unit=auto: |f| at the start within 20 % of 1 g or of 1
# gnss=none: the start defines the frame, so its position (and an assumed heading) are exact; a
# tiny variance (1 mm², 1 mrad²) keeps the NEES defined
NO_GPS_START_VAR_M2 = 1e-6


def check_input(role: str, record: Any) -> None:
    """A sample no sensor can give is a data error (skipped and counted with ``--skip-bad``)."""
    if role == "imu":
        w = np.abs(np.asarray(record.angular_velocity, dtype=np.float64))
        f = np.abs(np.asarray(record.linear_acceleration, dtype=np.float64))
        if not (w.max() <= MAX_RATE_RADPS and f.max() <= MAX_SPECIFIC_FORCE_MPS2):
            raise DataError(f"IMU rate {w.max():g} rad/s / specific force {f.max():g} m/s² is "
                            f"not plausible (limits {MAX_RATE_RADPS:g}, "
                            f"{MAX_SPECIFIC_FORCE_MPS2:g})")
    elif role == "odom":
        v, w = abs(float(record.linear[0])), abs(float(record.angular[2]))
        if not (v <= MAX_SPEED_MPS and w <= MAX_RATE_RADPS):
            raise DataError(f"odometry speed {v:g} m/s / rate {w:g} rad/s is not plausible")


def choose_gnss(cfg: GpsSlamRunConfig, available: Mapping[str, str]) -> str:
    """``fix``, ``pseudorange`` or ``none`` (config ``gnss``; ``auto``: pseudo-ranges when the log
    has them, else the fixes; a log with neither needs ``gnss=none`` said explicitly)."""
    need = {"fix": "gps", "pseudorange": "gnss_raw"}
    if cfg.gnss == "none":
        return "none"
    if cfg.gnss == "auto" and not any(k in available for k in need.values()):
        raise TopicError("no gps topic: need sensor_msgs/NavSatFix fixes or raw GNSS epochs "
                         "(scanloc_msgs/GnssEpoch); use --topic gps=/name, or --set gnss=none "
                         "for a run without GPS (--origin is then where the robot starts)")
    if cfg.gnss != "auto":
        if need[cfg.gnss] not in available:
            what = "NavSatFix fixes" if cfg.gnss == "fix" else "raw GNSS epochs (role gnss_raw)"
            raise TopicError(f"gnss={cfg.gnss!r} requested but the log has no {what}")
        return cfg.gnss
    return "pseudorange" if "gnss_raw" in available else "fix"


def choose_odometry(cfg: GpsSlamRunConfig, available: Mapping[str, str]) -> str:
    if cfg.odometry != "auto":
        if cfg.odometry != "none" and cfg.odometry not in available:
            raise TopicError(f"odometry={cfg.odometry!r} requested but the log has no such topic")
        return cfg.odometry
    return next((k for k in ("wheel_encoders", "odom") if k in available), "none")


@dataclass
class GpsSlamResult:
    """What the writer needs beside the trajectories."""

    track: Columns
    fixes: Columns
    dropped: Columns
    origin: tuple[float, float, float]
    outages_ns: list[tuple[int, int]]
    t0_ns: int
    notes: list[str] = field(default_factory=list)


class GpsSlamRun:
    """Feed messages one at a time (:meth:`feed`), then take :meth:`result`."""

    def __init__(self, cfg: GpsSlamRunConfig, *, roles: Mapping[str, str], frames: FrameTree,
                 rows: RowsFactory | None = None,
                 origin: tuple[float, float, float] | None = None,
                 outages_s: list[tuple[float, float]] | None = None) -> None:
        self.cfg = cfg
        self.frames = frames
        self.odometry_source = choose_odometry(cfg, roles)
        self.gnss_mode = choose_gnss(cfg, roles)
        self.use_imu = cfg.use_imu and "imu" in roles
        if self.gnss_mode == "none" and not self.use_imu and self.odometry_source == "none":
            raise TopicError("gps-slam: gnss=none needs an IMU or odometry to dead-reckon on; the "
                             "log has neither (name them with --topic imu=/name or odom=/name)")
        self.roles_read = tuple(k for k in roles if (k == "gps" and self.gnss_mode != "none")
                                or (k == "imu" and self.use_imu)
                                or (k == "gnss_raw" and self.gnss_mode == "pseudorange")
                                or k == self.odometry_source)
        self._has_fixes = "gps" in roles
        p = cfg.ins.gps_gate_probability
        self._pr_gate = math.inf if p is None else chi2_ppf(p, 1)
        # the start's frame before the run has one: tangent at the first valid position seen
        # (every held fix in one frame, so the first metres of motion give the heading)
        self._peek_ltp: LocalTangentPlane | None = None
        self._solutions: dict[int, tuple[r.GnssEpoch, tuple]] = {}  # held epochs, solved once
        self.origin = origin
        self.ltp = LocalTangentPlane(*origin) if origin is not None else None
        self.outages = gnss.OutageWindows(outages_s or [])
        self.hold = StartHold(cfg.start_wait_s)
        self.ins: ErrorStateIns | None = None
        self.counts: Counter[str] = Counter()
        self.notes: list[str] = []
        self.degraded: list[str] = []  # why the result should not be trusted as it is
        self._imu_assumed_aligned = False  # no TF for the IMU's frame: identity taken
        self._imu_tilted = False  # its gravity off its z axis at the start (flagged there)
        # linear_acceleration × this is m/s² (imu_accel_unit; auto: decided at the start)
        self._accel_scale = STANDARD_GRAVITY_MPS2 if cfg.imu_accel_unit == "g" else 1.0
        self.track = Columns(TRACK_COLUMNS, rows)
        self.fixes = Columns(FIX_COLUMNS, rows)
        self.dropped = Columns(FIX_COLUMNS, rows)
        self._imu_last: tuple[np.ndarray, np.ndarray] | None = None
        self._odom_twist = OdometryTwist()
        self._wheels = WheelEncoders(cfg.kappa1_counts_per_m, cfg.kappa2_track_m,
                                     "kappa1_counts_per_m", GpsSlamRunConfig.kappa1_counts_per_m,
                                     cfg.wheel_signs, "wheel_signs")
        self._twist_last = (0.0, 0.0)  # the odometry held between samples (no IMU)
        self._imu_yaw = ImuYawCheck() if (self.use_imu and self.odometry_source != "none"
                                          and cfg.imu_yaw_check_deg is not None) else None
        self._R_body_imu: np.ndarray | None = None
        self._l_imu = np.zeros(3)  # IMU position in the body frame
        self._l_gps: dict[str, np.ndarray] = {}
        self._next_out_ns: int | None = None
        self._t_first: int | None = None
        # coupling with the visual SLAM (pipelines.gps_slam.coupled); None when run alone
        self.velocity_aid: Callable[[int], tuple[float, float, float, float] | None] | None = None
        self.fix_listener: Callable[[gnss.Fix, np.ndarray], None] | None = None
        if not self.use_imu:
            self.notes.append("no IMU used: the filter dead-reckons on the odometry"
                              if self.odometry_source != "none" else
                              "neither IMU nor odometry: the fixes alone, with a random-walk model")
        if self.odometry_source == "none" and self.use_imu:
            self.notes.append("no wheel odometry: the IMU alone between fixes")

    # --- frames ----------------------------------------------------------------------------
    def _imu_extrinsic(self, frame: str) -> np.ndarray:
        """``R_body_imu`` (and the IMU's position ``_l_imu``): TF, ``imu_xyz_rpy`` or identity
        (``imu_extrinsic``), resolved at the first IMU sample."""
        if self._R_body_imu is None:
            cfg = self.cfg
            body = cfg.body_frame
            T = None
            own = bool(frame) and not same_frame(frame, body)  # else it says it is the body
            if cfg.imu_extrinsic != "config" and own:
                T = self.frames.lookup(body, frame)
                if T is None and cfg.imu_extrinsic == "tf":
                    raise PipelineError(f"gps-slam: no transform {body} -> {frame} in the log "
                                        f"(imu_extrinsic=tf): {self.frames.describe(body, frame)}")
            if T is None and cfg.imu_xyz_rpy is not None:
                T = pose_from_xyz_rpy(cfg.imu_xyz_rpy)
                self.notes.append(f"IMU pose in {body} from the configuration: imu_xyz_rpy "
                                  f"{list(cfg.imu_xyz_rpy)}")
            if T is None:
                T = np.eye(4)
                if own:
                    self.notes.append(f"no transform {body} -> {frame}: the IMU is taken as "
                                      "aligned with the body frame (set imu_xyz_rpy if it is not)")
                self._imu_assumed_aligned = True  # in its own frame, the body's, or none
            self._R_body_imu, self._l_imu = T[:3, :3], T[:3, 3]
        return self._R_body_imu

    def _judge_imu_yaw(self) -> None:
        """The IMU's yaw against the odometry (:mod:`.imu_check`), once decided: a note; turned
        beyond ``imu_yaw_check_deg`` with the IMU taken as aligned (no transform, nothing
        configured), a ``ConfigError`` saying what to set; with a transform or ``imu_xyz_rpy``
        that says otherwise, ``degraded``."""
        assert self._imu_yaw is not None and self.cfg.imu_yaw_check_deg is not None
        if self._imu_tilted:
            return  # its x, y are not the body's horizontal plane: the start check said so
        res = self._imu_yaw.result
        if res is None:
            self.notes.append("the IMU's yaw against the wheel odometry was not checked: the "
                              "robot never accelerated enough")
            return
        self.notes.append(f"IMU yaw against the wheel odometry: {res.yaw_deg:+.1f}° (agreement "
                          f"{res.agreement:.2f} over {res.seconds:.0f} s of driving)")
        turned = self._imu_yaw.turned(float(self.cfg.imu_yaw_check_deg))
        if turned is None:
            return
        body = self.cfg.body_frame
        R = self._R_body_imu if self._R_body_imu is not None else np.eye(3)
        # the data fit a ≈ Rz(ψ) R f_imu: the IMU's pose in the body is Rz(ψ) R
        rpy = [*self._l_imu, *lie.matrix_to_rpy(
            lie.so3_exp(np.array([0.0, 0.0, math.radians(turned.yaw_deg)])) @ R)]
        fix = f"imu_xyz_rpy=[{', '.join(f'{x + 0.0:.3g}' for x in rpy)}]"
        what = (f"the IMU's horizontal axes are turned {turned.yaw_deg:+.0f}° about z against "
                f"the wheel odometry's (its specific force against the odometry's acceleration "
                f"over {turned.seconds:.0f} s of driving, agreement {turned.agreement:.2f})")
        if self._imu_assumed_aligned:
            raise ConfigError(f"gps-slam: {what}, and the log has no transform {body} -> the "
                              f"IMU's frame: publish it on /tf_static or set {fix} "
                              f"(imu_yaw_check_deg=none skips this check)")
        self.degraded.append(f"{what}, against the IMU pose in use (TF or imu_xyz_rpy): "
                             f"check it ({fix} would turn it)")

    def _gps_lever(self, frame: str) -> np.ndarray:
        """The antenna's position relative to the IMU, body frame."""
        if frame not in self._l_gps:
            T = self.frames.lookup(self.cfg.body_frame, frame) if frame else None
            if T is None and frame and frame != self.cfg.body_frame:
                self.notes.append(f"no transform {self.cfg.body_frame} -> {frame}: the antenna "
                                  "is taken at the body origin")
            self._l_gps[frame] = (np.zeros(3) if T is None else T[:3, 3]) - self._l_imu
        return self._l_gps[frame]

    # --- feeding ----------------------------------------------------------------------------
    def feed(self, role: str, t_ns: int, record: Any) -> bool:
        """Use one message; returns False if it was not usable (the caller counts it)."""
        if role not in self.roles_read:
            return False
        check_input(role, record)
        if self._t_first is None:
            self._t_first = t_ns
            self.outages.start(t_ns)
        if role == "gps":
            self.counts["fixes"] += 1
            if self.outages.inside(t_ns):
                self._drop_fix(t_ns, record)
                return True
        elif role == "gnss_raw":
            self.counts["gnss_epochs"] += 1
            if self.outages.inside(t_ns):
                k = self.cfg.outage_satellites
                if k == 0 or self.gnss_mode != "pseudorange":
                    self.counts["gnss_epochs_dropped_outage"] += 1
                    return True
                record = pseudorange.keep_satellites(record, k)  # a partial outage
                self.counts["gnss_epochs_partial_outage"] += 1
        if self.ins is None:
            self.hold.push(role, t_ns, record)
            # only a fix, an IMU orientation or a full hold can change whether the run starts
            # (re-scanning the hold on every IMU sample made the start quadratic)
            if role in ("gps", "gnss_raw") or self.hold.full() or (
                    role == "imu" and record.orientation_cov[0, 0] >= 0) or (
                    self.gnss_mode == "none" and role in ("imu", self.odometry_source)):
                self._try_start()
            return True
        return self._dispatch(role, t_ns, record)

    def _drop_fix(self, t_ns: int, record: r.NavSatFix) -> None:
        self.counts["fixes_dropped_outage"] += 1
        if self.ltp is not None:
            fix = gnss.to_fix(record, t_ns, self.ltp, self.cfg.ins.gps_fallback_sigma_m)
            if isinstance(fix, gnss.Fix):
                self.dropped.append_row({"t_ns": t_ns, "enu": fix.enu, "cov": fix.cov_enu,
                                         "lla": (fix.lat_deg, fix.lon_deg, fix.height_m)})

    def _fix(self, t_ns: int, record: r.NavSatFix) -> gnss.Fix | None:
        assert self.ltp is not None  # set at the start
        fix = gnss.to_fix(record, t_ns, self.ltp, self.cfg.ins.gps_fallback_sigma_m)
        if isinstance(fix, str):
            self.counts[f"fixes_{fix}"] += 1
            return None
        if not fix.cov_reported:
            self.counts["fixes_fallback_covariance"] += 1
        if fix.horizontal_only:
            self.counts["fixes_2d"] += 1
        return fix

    # --- start --------------------------------------------------------------------------------
    def _try_start(self, final: bool = False) -> None:
        if self.gnss_mode == "none":
            self._try_start_without_gps(final)
            return
        items = self.hold.items()
        first = None
        # tightly coupled, the start is an epoch's solution (its clock bias comes with it)
        source = "gnss_raw" if self.gnss_mode == "pseudorange" else "gps"
        for k, (role, t, rec) in enumerate(items):
            fix = self._position_peek(role, t, rec) if role == source else None
            if fix is not None:
                first = (k, fix)
                break
        if first is None:
            while self.hold.full():
                self.hold.drop_oldest()
            if final and items:
                raise PipelineError(self._no_fix_message())
            return
        k0, fix0 = first
        yaw = self._initial_yaw(items, k0, fix0, final)
        if yaw is None:
            if self.hold.full() or final:
                raise PipelineError(
                    f"gps-slam: no initial heading within {self.cfg.start_wait_s:g} s: the IMU has "
                    "no orientation and the fixes did not move "
                    f"{self.cfg.ins.heading_min_travel_m:g} m; set --set initial_yaw_deg=DEG")
            return
        self._start(items, k0, fix0, yaw)

    def _try_start_without_gps(self, final: bool) -> None:
        """``gnss=none``: start at the first IMU (else odometry) sample, at ``initial_enu_m`` in
        the frame tangent at ``--origin``, once the IMU's ``align_window_s`` is held (roll,
        pitch, gyro bias); heading from ``initial_yaw_deg``, else the IMU orientation, else 0
        (east), noted. The frame is the start's: its position (and an assumed heading) are exact
        by definition."""
        items = self.hold.items()
        k0 = next((k for k, (role, _, _) in enumerate(items) if role == "imu" or
                   (role == self.odometry_source and not self.use_imu)), None)
        if k0 is None:
            if final and items:
                raise PipelineError("gps-slam: gnss=none and no IMU or odometry sample to start "
                                    "from")
            return
        t0 = items[k0][1]
        window_ns = int(self.cfg.ins.align_window_s * 1e9)
        if self.use_imu and not final and not self.hold.full() and items[-1][1] < t0 + window_ns:
            return  # the alignment window is not held yet
        yaw, yaw_known = 0.0, True
        if self.cfg.initial_yaw_deg is not None:
            yaw = math.radians(self.cfg.initial_yaw_deg)
        else:
            imu_yaw = self._imu_orientation_yaw(items)
            if imu_yaw is not None:
                yaw, yaw_known = imu_yaw, False
            else:
                self.notes.append("no GPS and no heading: the run starts heading east (yaw 0); "
                                  "set --set initial_yaw_deg=DEG to place it")
        P0 = initial_covariance(self.cfg.ins)
        P0[0:3, 0:3] = np.eye(3) * NO_GPS_START_VAR_M2
        if yaw_known:  # assumed or given: the frame's own heading
            P0[8, 8] = NO_GPS_START_VAR_M2
        self.notes.append("no GPS (gnss=none): dead reckoning from the start at initial_enu_m "
                          f"{list(self.cfg.initial_enu_m)} in the frame tangent at --origin")
        self._start_filter(items, k0, t0, np.asarray(self.cfg.initial_enu_m, float), P0, yaw)
        self._finish_start(items, k0)

    def _odometry_yaw_rate(self, items: list, t_from: int, t_to: int) -> float | None:
        """Mean yaw rate (rad/s) of the held odometry over ``[t_from, t_to]``: the counts
        turned from the first to the last encoder sample, or the mean Odometry twist."""
        odo = [(t, rec) for role, t, rec in items
               if role == self.odometry_source and t_from <= t <= t_to]
        if len(odo) < 2:
            return None
        if self.odometry_source == "odom":  # the mean twist, or from the poses (all zero)
            twists = OdometryTwist()
            return float(np.mean([twists.twist(t, rec).omega[2] for t, rec in odo]))
        wheels = WheelEncoders(self.cfg.kappa1_counts_per_m, self.cfg.kappa2_track_m,
                               signs=self.cfg.wheel_signs)
        c0, c1 = wheels.counts(odo[0][1]), wheels.counts(odo[-1][1])
        dt = (odo[-1][0] - odo[0][0]) * 1e-9
        if c0 is None or c1 is None or dt <= 0:
            return None
        return wheel_twist(c1[0] - c0[0], c1[1] - c0[1], dt, self.cfg.kappa1_counts_per_m,
                           self.cfg.kappa2_track_m)[1]

    def _imu_orientation_yaw(self, items: list) -> float | None:
        for role, _, rec in items:
            if role == "imu" and rec.orientation_cov[0, 0] >= 0 and np.any(rec.quat_xyzw):
                R = lie.quat_to_matrix(np.asarray(rec.quat_xyzw)) @ self._imu_extrinsic(
                    rec.header.frame_id).T
                self.notes.append("initial heading from the IMU orientation")
                return math.atan2(R[1, 0], R[0, 0])
        return None

    def _position_peek(self, role: str, t_ns: int, record: Any) -> gnss.Fix | None:
        """A start position from a fix or (tight coupling) an epoch's single-point solution."""
        if role == "gps":
            return self._fix_peek(t_ns, record)
        if role == "gnss_raw":
            return self._epoch_fix(t_ns, record)[0]
        return None

    def _frame(self, lla: tuple[float, float, float]) -> LocalTangentPlane:
        """The run's ENU frame, or before the start the provisional one (tangent at ``lla``,
        the first valid position, when there is none yet)."""
        if self.ltp is not None:
            return self.ltp
        if self._peek_ltp is None:
            lat, lon, h = lla
            if not math.isfinite(h):  # a 2-D fix: no height to be tangent at
                h = 0.0
                self.notes.append("the first valid fix is 2-D (altitude NaN): the ENU frame is "
                                  "tangent at height 0 m; --origin LAT,LON,ALT sets it")
            self._peek_ltp = LocalTangentPlane(lat, lon, h)
        return self._peek_ltp

    def _epoch_fix(self, t_ns: int, epoch: r.GnssEpoch) -> tuple[gnss.Fix | None, np.ndarray]:
        """The epoch's single-point solution as a fix in the run's frame and its (4, 4)
        covariance [E, N, U, clock bias]; an epoch held for the start is solved once."""
        if self.ins is None and id(epoch) in self._solutions:
            return self._solutions[id(epoch)][1]
        out: tuple[gnss.Fix | None, np.ndarray] = (None, np.zeros((4, 4)))
        sol = pseudorange.epoch_solution(epoch)
        if not isinstance(sol, str):
            lat, lon, h = (float(v) for v in ecef_to_geodetic(sol.x))
            ltp = self._frame((lat, lon, h))
            Rot = np.eye(4)
            Rot[:3, :3] = ltp.R_enu_ecef
            cov = Rot @ sol.cov @ Rot.T
            out = (gnss.Fix(t_ns, ltp.ecef_to_enu(sol.x), cov[:3, :3], lat, lon, h, True,
                            clock_bias_m=sol.b), cov)
        if self.ins is None:
            self._solutions[id(epoch)] = (epoch, out)  # the epoch kept: its id stays its own
        return out

    def _fix_peek(self, t_ns: int, record: r.NavSatFix) -> gnss.Fix | None:
        lla = gnss.fix_position(record)
        if isinstance(lla, str):
            return None
        fix = gnss.to_fix(record, t_ns, self._frame(lla), self.cfg.ins.gps_fallback_sigma_m)
        return fix if isinstance(fix, gnss.Fix) else None

    def _no_fix_message(self) -> str:
        bad = {k[6:]: v for k, v in self.counts.items() if k.startswith("fixes_") and v}
        return (f"gps-slam: no valid GPS fix to start from ({self.counts['fixes']} fixes read"
                + (f"; rejected: {bad}" if bad else "") + ")")

    def _yaw_turned(self, items: list, t_from: int, t_to: int) -> float:
        """Yaw turned between two times, from the held gyro (else wheel) samples, rad."""
        turned, last_t = 0.0, None
        for role, t, rec in items:
            if not (t_from <= t <= t_to):
                continue
            if role == "imu" and self.use_imu:
                w = self._imu_extrinsic(rec.header.frame_id) @ np.asarray(rec.angular_velocity)
                if last_t is not None:
                    turned += float(w[2]) * (t - last_t) * 1e-9
                last_t = t
        return turned

    def _initial_yaw(self, items: list, k0: int, fix0: gnss.Fix, final: bool) -> float | None:
        if self.cfg.initial_yaw_deg is not None:
            return math.radians(self.cfg.initial_yaw_deg)
        yaw = self._imu_orientation_yaw(items)
        if yaw is not None:
            return yaw
        need = self.cfg.ins.heading_min_travel_m
        for role, t, rec in items[k0 + 1:]:
            if role != items[k0][0]:  # the same source as the start position
                continue
            fix = self._position_peek(role, t, rec)
            if fix is None:
                continue
            d = fix.enu[:2] - fix0.enu[:2]
            if float(np.hypot(*d)) >= need:
                t_mid = (fix0.t_ns + t) // 2
                yaw = math.atan2(d[1], d[0]) - self._yaw_turned(items, fix0.t_ns, t_mid)
                self.notes.append(f"initial heading {math.degrees(yaw):.1f}° from the first "
                                  f"{float(np.hypot(*d)):.1f} m of GPS motion")
                return yaw
        return None

    def _start(self, items: list, k0: int, fix0: gnss.Fix, yaw: float) -> None:
        if self.ltp is None:  # the frame is tangent at the first valid position
            assert self._peek_ltp is not None  # fix0 was placed in it
            self.ltp = self._peek_ltp
            self.origin = (self.ltp.lat0_deg, self.ltp.lon0_deg, self.ltp.alt0_m)
            self.notes.append(f"local ENU frame tangent at the first valid position {list(self.origin)} "
                              "(lat, lon deg, height m)")
        lever = self._gps_lever(items[k0][2].header.frame_id)
        tight = self.gnss_mode == "pseudorange"
        P0 = self._initial_P(fix0)
        clock = None
        if tight:
            b_clk, d_clk, P0 = self._initial_clock(items, fix0, P0)
            clock = (b_clk, d_clk)
        self._start_filter(items, k0, fix0.t_ns, fix0.enu, P0, yaw, lever, clock,
                           lat_alt=(fix0.lat_deg, fix0.height_m))
        from_epoch = items[k0][0] == "gnss_raw"
        self.counts["gnss_epochs_used" if from_epoch else "fixes_used"] += 1
        if fix0.horizontal_only:
            self.counts["fixes_2d"] += 1
        if not fix0.cov_reported and not from_epoch:
            self.counts["fixes_fallback_covariance"] += 1  # as _fix counts the later ones
        if not from_epoch or not self._has_fixes:
            self._record_fix(fix0)
        self._finish_start(items, k0)

    def _start_filter(self, items: list, k0: int, t0_ns: int, p_ant: np.ndarray, P0: np.ndarray,
                      yaw: float, lever: np.ndarray | None = None,
                      clock: tuple[float, float] | None = None,
                      lat_alt: tuple[float, float] = (0.0, 0.0)) -> None:
        """The filter at ``t0_ns``: the antenna (or, without GPS, the body origin) at ``p_ant``,
        roll, pitch and gyro bias from the IMU's first ``align_window_s``, heading ``yaw``."""
        cfg = self.cfg
        assert self.ltp is not None  # a fix's frame, or --origin (make_runner needs it without GPS)
        imu = [(t, rec) for role, t, rec in items if role == "imu" and self.use_imu
               and t <= t0_ns + int(cfg.ins.align_window_s * 1e9)]
        roll = pitch = 0.0
        b_g = np.zeros(3)
        lat, _, alt = self.origin if self.origin is not None else (lat_alt[0], 0.0, lat_alt[1])
        gravity = float(normal_gravity_ms2(lat, alt))
        if imu:
            R_bi = self._imu_extrinsic(imu[0][1].header.frame_id)
            f = np.array([R_bi @ np.asarray(rec.linear_acceleration) for _, rec in imu])
            if cfg.imu_accel_unit == "auto":
                self._accel_scale = self._accel_unit(f, gravity)
            f = self._accel_scale * f
            w = np.array([R_bi @ np.asarray(rec.angular_velocity) for _, rec in imu])
            roll, pitch, b_g = align_stationary(f, w)
            # a robot that is already turning in the window would leave its turn rate in the
            # gyro bias (only the fixes, if any, would see it, slowly, as a heading drift): the
            # odometry's yaw rate over the window is taken out (the x/y rates are small on
            # wheels)
            w_odo = self._odometry_yaw_rate(items, imu[0][0], imu[-1][0])
            if w_odo is not None:
                b_g = np.array([b_g[0], b_g[1], b_g[2] - w_odo])
            g_dir = np.mean(f, axis=0)  # at rest the specific force points up the body z axis
            tilt = lie.angle_from_z_deg(g_dir)
            self._imu_tilted = tilt > MAX_START_TILT_DEG
            if self._imu_assumed_aligned and self._imu_tilted:
                frame = imu[0][1].header.frame_id
                where = f"the log has no transform {cfg.body_frame} -> {frame}" \
                    if frame and not same_frame(frame, cfg.body_frame) else \
                    f"its samples are stamped in {frame or '(no frame_id)'}"
                self.degraded.append(
                    f"the IMU's gravity is {tilt:.0f}° off its z axis at the start and {where}: "
                    "the IMU is probably mounted rotated; publish its transform on /tf_static or "
                    "set imu_xyz_rpy")
        R0 = (lie.so3_exp(np.array([0.0, 0.0, yaw])) @ lie.so3_exp(np.array([0.0, pitch, 0.0]))
              @ lie.so3_exp(np.array([roll, 0.0, 0.0])))
        if lever is None:  # no antenna (gnss=none): p_ant is the body origin's position
            lever = -self._l_imu
        state = InsState(t_ns=t0_ns, p_enu=p_ant - R0 @ lever, v_enu=np.zeros(3),
                         R_enu_body=R0, b_g=np.asarray(b_g, dtype=np.float64), b_a=np.zeros(3),
                         b_gps=np.zeros(3))
        if clock is not None:
            state.b_clk, state.d_clk = clock
        self.ins = ErrorStateIns(cfg.ins, state, P0, clock=clock is not None,
                                 gravity_ms2=gravity)
        self._next_out_ns = t0_ns

    def _accel_unit(self, f: np.ndarray, gravity_ms2: float) -> float:
        """``imu_accel_unit = auto``: the scale that makes the start window's specific force
        ``f`` (N, 3) m/s². At rest, or driving as a wheeled robot does, its mean magnitude is
        gravity's (REP 145: gravity included); a driver that reports in g gives about 1, a
        gravity-free "free acceleration" topic about 0."""
        mag = float(np.mean(np.linalg.norm(f, axis=1)))
        if abs(mag - 1.0) <= ACCEL_UNIT_TOLERANCE:
            self.notes.append(f"the IMU's specific force at the start is {mag:.3g}: taken as g "
                              f"(×{STANDARD_GRAVITY_MPS2} m/s²; imu_accel_unit=g says so, "
                              "mps2 refuses it)")
            return STANDARD_GRAVITY_MPS2
        if abs(mag - gravity_ms2) <= ACCEL_UNIT_TOLERANCE * gravity_ms2:
            return 1.0
        what = ("no gravity in it: a gravity-free (free-acceleration) topic? choose the IMU's "
                "own topic with --topic imu=/name, or set use_imu=false") if mag < 2.0 else \
            "neither m/s² nor g: set imu_accel_unit=mps2 or g if it is one of them"
        raise ConfigError(f"gps-slam: the IMU's specific force at the start is {mag:.3g} "
                          f"(gravity {gravity_ms2:.3f} m/s², REP 145), {what} "
                          "(imu_accel_unit=auto)")

    def _finish_start(self, items: list, k0: int) -> None:
        self._record()
        # the held inputs after the first fix are replayed; the ones before it only aligned
        self.counts["inputs_before_start"] += k0
        for role, t, rec in items[k0 + 1:]:
            with replaying(role, t):
                self._dispatch(role, t, rec)
        while self.hold:
            self.hold.pop()
        self._solutions.clear()

    def _initial_P(self, fix0: gnss.Fix) -> np.ndarray:
        """P0 of a start at the first fix: the position error is that fix's error, bias included,
        so it is correlated with the bias state: ``δp = −(b + n)``, ``δb = b`` (b̂ = 0) gives
        ``P_pp = σ_b² + σ_n²`` and ``P_pb = −σ_b²``."""
        ins = self.cfg.ins
        P = initial_covariance(ins)
        var_b = np.square(np.asarray(ins.gps_bias_sigma_m, dtype=np.float64))
        # a receiver's fix covariance may hold the bias's variance; a single-point solution's
        # (from the epoch's white sigmas) does not
        spp = math.isfinite(fix0.clock_bias_m)
        white = gps_white_covariance(fix0.cov_enu, ins.gps_bias_sigma_m) \
            if ins.gps_covariance_includes_bias and not spp else fix0.cov_enu
        P[0:3, 0:3] = white + np.diag(var_b)
        P[0:3, 15:18] = P[15:18, 0:3] = -np.diag(var_b)
        return P

    def _initial_clock(self, items: list, fix0: gnss.Fix,
                       P18: np.ndarray) -> tuple[float, float, np.ndarray]:
        """Clock bias from the first single-point solution, drift from the change of the bias
        over the held epochs (first to last), and ``P0`` (20, 20): the position–clock-bias
        correlation of the solution kept (``δp = −e_x``, ``δb = −e_b``: ``P_pb = C_xb``)."""
        ins = self.cfg.ins
        sols = [(t, self._epoch_fix(t, rec)) for role, t, rec in items
                if role == "gnss_raw" and t >= fix0.t_ns]
        sols = [(t, f, c) for t, (f, c) in sols if f is not None]
        P = np.zeros((20, 20))
        P[:18, :18] = P18
        if not sols:  # started from a fix: nothing known of the clock but its prior
            P[18, 18] = ins.initial_clock_bias_sigma_m ** 2
            P[19, 19] = ins.initial_clock_drift_sigma_mps ** 2
            return 0.0, 0.0, P
        t0, f0, c0 = sols[0]
        P[18, 18] = c0[3, 3]
        P[0:3, 18] = P[18, 0:3] = c0[:3, 3]
        b0, d0, var_d = float(f0.clock_bias_m), 0.0, ins.initial_clock_drift_sigma_mps ** 2
        t1, f1, c1 = sols[-1]
        if t1 - t0 >= 1e9:  # at least a second apart: drift = Δb / Δt
            dt = (t1 - t0) * 1e-9
            d0 = (float(f1.clock_bias_m) - b0) / dt
            var_d = (c0[3, 3] + c1[3, 3]) / dt ** 2 + ins.clock_drift_psd_m2_s3 * dt
            self.notes.append(f"receiver clock at the start: bias {b0:.1f} m, drift {d0:.2f} m/s "
                              f"(from {len(sols)} epochs' single-point solutions)")
        P[19, 19] = var_d
        return b0, d0, P

    # --- running ------------------------------------------------------------------------------
    def _advance(self, t_ns: int) -> None:
        """Bring the filter to ``t_ns`` (the last IMU sample held) and record what is due."""
        assert self.ins is not None
        if t_ns > self.ins.t_ns:
            if self.use_imu and self._imu_last is not None:
                self.ins.propagate_imu(t_ns, *self._imu_last)
            elif not self.use_imu:
                ins = self.cfg.ins
                v0, w0 = self._twist_last
                v, s_v, w, s_w = self._aided(t_ns, v0, ins.wheel_sigma_mps, w0,
                                             ins.wheel_sigma_radps)
                self.ins.propagate_kinematic(t_ns, v, w, s_v, s_w)
        self._record()

    def _dispatch(self, role: str, t_ns: int, record: Any) -> bool:
        assert self.ins is not None
        if t_ns < self.ins.t_ns:
            return False  # before the filter's time: it cannot be applied
        if t_ns - self.ins.t_ns > MAX_INPUT_GAP_NS:
            # every input silent this long is a header stamp off by hours (a clock glitch: one
            # such IMU message made the strapdown integrate a year in 50 ms steps) or a paused
            # recording; neither is dead-reckoned through
            raise DataError(f"{role} message stamped {(t_ns - self.ins.t_ns) / 1e9:.1f} s after "
                            f"the filter's time; inputs more than {MAX_INPUT_GAP_NS / 1e9:g} s "
                            "apart are not integrated (a header stamp off, or a recording "
                            "paused); --skip-bad skips such a message")
        if role == "imu":
            R_bi = self._imu_extrinsic(record.header.frame_id)
            w = R_bi @ np.asarray(record.angular_velocity, dtype=np.float64)
            f = self._accel_scale * (R_bi @ np.asarray(record.linear_acceleration,
                                                       dtype=np.float64))
            if self._imu_last is None:
                self._imu_last = (w, f)
            self._advance(t_ns)
            self._imu_last = (w, f)
            self.counts["imu_samples"] += 1
            if self._imu_yaw is not None:
                self._imu_yaw.imu(f)
            return True
        if role == "gps":
            return self._gps(t_ns, record)
        if role == "gnss_raw":
            return self._gnss_epoch(t_ns, record)
        twist = self._twist(role, t_ns, record)
        if twist is None:
            return True
        self._advance(t_ns)
        v, w = twist
        self._twist_last = (v, w)
        if self._imu_yaw is not None and not self._imu_yaw.done:
            self._imu_yaw.twist(t_ns, v, w)
            if self._imu_yaw.done:
                self._judge_imu_yaw()
        if self.use_imu:
            ins = self.cfg.ins
            omega = np.array([0.0, 0.0, w]) if self._imu_last is None else \
                self._imu_last[0] - self.ins.state.b_g
            if ins.nonholonomic:
                # wheel speed and the non-holonomic constraint (zero lateral and vertical body
                # velocity) as one 3-row update: their noises are independent (diagonal R), so
                # this is the batch form of the two sequential updates, equal for a linear model;
                # the EKF only no longer relinearises between them (on the sample log the
                # trajectory moves by 3.7 mm at most, 0.6 mm on average)
                v, sigma_v, _, _ = self._aided(t_ns, v, ins.wheel_sigma_mps, w, 0.0)
                s_v, s_n = sigma_v ** 2, ins.nhc_sigma_mps ** 2
                self.ins.update_body_velocity(np.array([v, 0.0, 0.0]), np.diag([s_v, s_n, s_n]),
                                              omega, -self._l_imu)
                self.counts["nhc_updates"] += 1
            else:
                v, sigma_v, _, _ = self._aided(t_ns, v, ins.wheel_sigma_mps, w, 0.0)
                self.ins.update_body_velocity(np.array([v]), np.array([[sigma_v ** 2]]),
                                              omega, -self._l_imu, axes=(0,))
        self.counts["odometry_steps"] += 1
        return True

    def _aided(self, t_ns: int, v: float, sigma_v: float, w: float,
               sigma_w: float) -> tuple[float, float, float, float]:
        """The odometry's ``(v, σ_v, ω, σ_ω)``, averaged with the visual SLAM's estimate when
        coupled (Berrabah et al. 2011, §3: "the linear and angular velocities are estimated as an
        average between the sensor measurements and the V-SLAM estimations").

        The average keeps the sensor's own σ, or the bound at full correlation ``(σ_s + σ_vs)/2``
        when that is larger: the V-SLAM estimate was predicted from this filter's own v, ω and is
        held between camera frames (one estimate meets about ten wheel samples), so counting it
        as independent information at every sample would make the filter over-confident.
        """
        if sigma_w == 0.0:
            sigma_w = self.cfg.ins.wheel_sigma_radps
        aid = None if self.velocity_aid is None else self.velocity_aid(t_ns)
        if aid is None:
            return v, sigma_v, w, sigma_w
        v_vs, s_vs, w_vs, s_wvs = aid
        self.counts["odometry_averaged_with_vslam"] += 1
        return (0.5 * (v + v_vs), max(sigma_v, 0.5 * (sigma_v + s_vs)),
                0.5 * (w + w_vs), max(sigma_w, 0.5 * (sigma_w + s_wvs)))

    def _twist(self, role: str, t_ns: int, record: Any) -> tuple[float, float] | None:
        if role == "odom":  # from the poses when the twist is zero (the interval's mean)
            tw = self._odom_twist.twist(t_ns, record)
            return float(tw.v[0]), float(tw.omega[2])
        counts = self._wheels.counts(record)
        step = None if counts is None else self._wheels.interval(t_ns, *counts)
        return None if step is None else step[1:]

    def _gps(self, t_ns: int, record: r.NavSatFix) -> bool:
        assert self.ins is not None
        fix = self._fix(t_ns, record)
        if fix is None:
            return True  # rejected and counted (status, NaN, covariance): not a bad message
        if self.gnss_mode == "pseudorange":
            self._record_fix(fix)  # the receiver's own solution: the GPS-alone reference
            if self.fix_listener is not None:
                self.fix_listener(fix, self._gps_lever(record.header.frame_id) + self._l_imu)
            return True
        self._advance(t_ns)
        lever = self._gps_lever(record.header.frame_id)
        res = self.ins.update_gps(fix.enu, fix.cov_enu, lever, axes=fix.axes)
        self.counts["fixes_used" if res.accepted else "fixes_rejected_gate"] += 1
        if self.fix_listener is not None:
            self.fix_listener(fix, lever + self._l_imu)
        self._record_fix(fix)
        self._record()
        return True

    def _gnss_epoch(self, t_ns: int, epoch: r.GnssEpoch) -> bool:
        """Tightly coupled update with one epoch's pseudo-ranges (:mod:`.pseudorange`)."""
        assert self.ins is not None and self.ltp is not None
        self._advance(t_ns)
        res = pseudorange.update_epoch(self.ins, epoch, self.ltp,
                                       self._gps_lever(epoch.header.frame_id), self._pr_gate)
        self.counts["gnss_epochs_used" if res.used else "gnss_epochs_rejected_gate"] += 1
        self.counts["satellites_used"] += res.used
        self.counts["satellites_rejected_gate"] += res.rejected_gate
        if not self._has_fixes:  # no receiver fixes: the single-point solutions stand in
            fix, _ = self._epoch_fix(t_ns, epoch)
            if fix is not None:
                self._record_fix(fix)
        self._record()
        return True

    def _record_fix(self, fix: gnss.Fix) -> None:
        self.fixes.append_row({"t_ns": fix.t_ns, "enu": fix.enu, "cov": fix.cov_enu,
                               "lla": (fix.lat_deg, fix.lon_deg, fix.height_m)})

    def _record(self) -> None:
        ins = self.ins
        assert ins is not None and self._next_out_ns is not None
        if not ins.is_finite():
            raise PipelineError(f"gps-slam: the filter diverged at {ins.t_ns} ns (state not finite)")
        if ins.t_ns < self._next_out_ns:
            return
        s = ins.state
        self._next_out_ns = s.t_ns + int(round(1e9 / self.cfg.output_rate_hz))
        R = s.R_enu_body
        p_body = s.p_enu - R @ self._l_imu  # the body origin's position
        P = self.ins.P
        self.track.append_row({
            "t_ns": s.t_ns, "xyz": p_body, "quat_xyzw": lie.matrix_to_quat(R),
            "P_body": self.ins.pose_cov_body(), "v_enu": s.v_enu,
            "sigma_enu": np.sqrt(np.diag(P)[0:3]), "b_g": s.b_g, "b_a": s.b_a, "b_gps": s.b_gps,
            "sigma_b": np.sqrt(np.diag(P)[9:18])})

    # --- result -------------------------------------------------------------------------------
    def result(self) -> GpsSlamResult:
        if self.ins is None:
            self._try_start(final=True)
        if self.ins is None:
            raise PipelineError(self._no_fix_message())
        self._odom_twist.report(self.counts, self.notes)
        return GpsSlamResult(self.track, self.fixes, self.dropped, self.origin,
                             self.outages.absolute_ns(), self._t_first or 0, list(self.notes))

    def close(self) -> None:
        pass


def _trajectories(res: GpsSlamResult) -> dict[str, r.Trajectory]:
    tr, fx = res.track, res.fixes
    ekfi = r.Trajectory(t_ns=tr.t_ns, xyz=tr.xyz, quat_xyzw=tr.quat_xyzw, frame_id="enu",
                        cov=tr.P_body, cov_order=("roll", "pitch", "yaw", "x", "y", "z"),
                        cov_frame="body", meta={"estimate": "EKF-I"})
    cov = np.zeros((len(fx), 6, 6))
    cov[:, :3, :3] = fx.cov
    cov[:, 3:, 3:] = np.eye(3) * UNKNOWN_ROTATION_VAR
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(fx), 1))
    gps = r.Trajectory(t_ns=fx.t_ns, xyz=fx.enu, quat_xyzw=quat, frame_id="enu", cov=cov,
                       cov_order=("x", "y", "z", "rx", "ry", "rz"), cov_frame="world",
                       meta={"estimate": "GPS fixes (orientation not measured: identity)"})
    return {"ekfi": ekfi, "gps": gps} if len(fx) else {"ekfi": ekfi}  # gnss=none: no fixes


class GpsSlamPipeline(RunnerAdapter):
    """:class:`GpsSlamRun` behind the run driver's ``Runner`` contract."""

    def result(self) -> RunResult:
        res = self.run.result()
        counts = dict(sorted(self.run.counts.items()))
        degraded = list(self.run.degraded)
        if counts.get("fixes_rejected_gate", 0) > 0.2 * max(1, counts.get("fixes", 0)):
            degraded.append(f"the innovation gate rejected {counts['fixes_rejected_gate']} of "
                            f"{counts['fixes']} fixes")
        from pipelines.gps_slam.outputs import geo_track

        return RunResult(
            trajectories=_trajectories(res), world_frame="enu", counts=counts,
            notes=res.notes, degraded=degraded, geo_tracks={"ekfi": geo_track(res)},
            manifest={"parts": ["ekf-i"], "origin_geodetic": list(res.origin),
                      "gnss": self.run.gnss_mode,
                      "odometry_source": self.run.odometry_source, "imu": self.run.use_imu,
                      "gps_outages_s": self.run.outages.windows_s},
            data=res)


def make_runner(ctx: RunContext) -> RunnerAdapter:
    """The runner of ``scanloc run --pipeline gps-slam``: options parsed, roles checked; with a
    camera (and ``vslam.mode`` not ``off``) the coupled run of :mod:`pipelines.gps_slam.coupled`."""
    cfg: GpsSlamRunConfig = ctx.cfg
    origin = gnss.parse_origin(ctx.options["origin"]) if ctx.options.get("origin") else None
    if cfg.gnss == "none" and origin is None:
        raise UsageError("gps-slam: gnss=none needs --origin LAT,LON,ALT: where the robot "
                         "starts (the geo-referenced outputs are placed from it)")
    outages = gnss.parse_outages(ctx.options.get("gps_outage") or ())
    intrinsics = cfg.vslam.camera_intrinsics is not None
    camera = "image" in ctx.roles and ("image_info" in ctx.roles or intrinsics)
    if cfg.vslam.mode == "on" and not camera:
        missing = " and ".join(k for k in ("image", "image_info") if k not in ctx.roles)
        raise TopicError(f"gps-slam: vslam.mode=on needs a camera: no topic for role {missing} "
                         "(name it with --topic ROLE=TOPIC; without a CameraInfo topic, set "
                         "vslam.camera_intrinsics=[fx, fy, cx, cy])")
    if camera and cfg.vslam.mode != "off":
        from pipelines.gps_slam.coupled import CoupledPipeline, CoupledRun

        return CoupledPipeline(CoupledRun(cfg, roles=ctx.roles, frames=ctx.frames, rows=ctx.rows,
                                          origin=origin, outages_s=outages))
    run = GpsSlamRun(cfg, roles=ctx.roles, frames=ctx.frames, rows=ctx.rows, origin=origin,
                     outages_s=outages)
    if "image" in ctx.roles and cfg.vslam.mode != "off":
        run.notes.append(f"images on {ctx.roles['image']} but no CameraInfo topic (role "
                         "image_info): the visual SLAM is off; set vslam.camera_intrinsics="
                         "[fx, fy, cx, cy] to run it")
    return GpsSlamPipeline(run)
