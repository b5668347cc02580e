"""Drive :class:`IcpLocalizer` from decoded log messages (``scanloc run --pipeline icp``).

The caller opens the log (``formats.logreader``) and hands over the messages of the roles below
in time order; this module turns each into the localizer's inputs and gathers the result.

With ``scan_workers = 1`` each scan's preparation (edge mask, normals, sampling: a pure function
of the scan) runs in a worker process while this one matches the previous scan and runs the
filters. A depth image travels to the worker as it was decoded, with its intrinsics
(:class:`~pipelines.icp.preprocess.DepthScan`), and is back-projected there: the cloud, six times
its size, is never built or copied here. The localizer's inputs after a scan wait, in order, until that scan is matched, so the
filters see exactly the sequence of a one-process run, and the outputs are identical.

====================== ===================================================================
role                   use
====================== ===================================================================
``depth_points``       organized ``PointCloud2`` in the depth optical frame -> a scan
``depth_image``        16UC1 / 32FC1 depth + ``camera_info`` -> organized cloud -> a scan
``wheel_encoders``     ``JointState`` cumulative counts of the joints named ``*left*`` and
                       ``*right*`` -> (ω, µ) with κ1, κ2 (preferred odometry)
``odom``               ``nav_msgs/Odometry`` body twist -> (ω, µ)
``imu``                gyro -> ω in ``body_frame`` (``use_imu_gyro``; mount from TF or
                       ``imu_xyz_rpy``, else checked against gravity: :meth:`IcpRun._imu_mount`)
``ground_truth``       any pose message (``formats.poses``): the first one is the initial pose
                       (the run driver writes the ground truth beside the result)
====================== ===================================================================

The body -> depth-camera extrinsic comes from the run's frame tree (``/tf_static`` or ``/tf``,
filled by the driver) when it links ``body_frame`` to the scan's frame, else from
``camera_xyz_rpy`` (``camera_extrinsic`` chooses). Inputs that arrive before the run can start
— before the first ground-truth pose of a log that has one, or a scan before the transform to
its frame — are held (:class:`~pipelines.common.startup.StartHold`, at most
:data:`START_WAIT_S` of message time) and replayed in order, so the log is read once.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formats import records as r
from formats.decode import pinhole_intrinsics
from formats.errors import DataError, PipelineError, TopicError, UsageError
from formats.poses import pose_matrix
from pipelines import lie
from pipelines.common.frames import FrameTree, optical_frame_mismatch, same_frame
from pipelines.common.odometry import OdometryTwist
from pipelines.common.rows import RowsFactory
from pipelines.common.startup import StartHold, replaying
from pipelines.common.wheels import MAX_RATE_RADPS, MAX_SPEED_MPS, WheelEncoders
from pipelines.icp import inputs
from pipelines.icp.config import IcpConfig
from pipelines.icp.localizer import (
    DEFAULT_CAMERA_XYZ_RPY,
    FILTERS,
    DiagnosticsTable,
    FilterTrack,
    IcpLocalizer,
    IcpRunConfig,
    prepare_scan,
    scan_seed,
)
from pipelines.icp.map import IcpMap
from pipelines.icp.preprocess import DepthScan
from pipelines.icp.worker import Pending, ScanWorker
from pipelines.lie import pose_from_xyz_rpy
from pipelines.registry import RunContext, RunnerAdapter, RunResult

DEPTH_ROLES = ("depth_points", "depth_image")
ODOMETRY_ROLES = ("wheel_encoders", "odom")
SCAN_ROLES = ("depth_points", "depth_image")
START_WAIT_S = 5.0  # message time the run waits for its initial pose or a scan's extrinsic
MAX_IMU_TILT_DEG = 30.0  # gravity this far off an IMU's z axis: mounted rotated (no TF to it)
GRAVITY_MPS2 = 9.81
DEGRADED_SCANS_FRACTION = 0.5  # fewer scans giving a measurement: the result is "degraded"


def choose_odometry(cfg: IcpRunConfig, available: Iterable[str]) -> str:
    """The odometry role to use: ``cfg.odometry`` or, for ``auto``, wheel encoders > odom > none."""
    available = set(available)
    if cfg.odometry != "auto":
        if cfg.odometry != "none" and cfg.odometry not in available:
            raise PipelineError(f"odometry={cfg.odometry!r} requested but the log has no such topic")
        return cfg.odometry
    return next((role for role in ODOMETRY_ROLES if role in available), "none")


@dataclass
class IcpRunResult:
    """What a run produced (all in memory: poses at scan rate, diagnostics per scan)."""

    tracks: dict[str, FilterTrack]
    diagnostics: DiagnosticsTable
    counts: dict[str, int]
    odometry_source: str
    world_frame: str
    notes: list[str] = field(default_factory=list)

    def trajectory(self, name: str) -> r.Trajectory:
        """The filter's posterior poses with body-frame covariances (rotation, position)."""
        tr = self.tracks[name]
        return r.Trajectory(
            t_ns=tr.t_ns, xyz=tr.T[:, :3, 3], quat_xyzw=tr.quat_xyzw,  # views: the store may be on disk
            frame_id=self.world_frame, cov=tr.P_body,
            cov_order=("roll", "pitch", "yaw", "x", "y", "z"), cov_frame="body",
            meta={"filter": name, "odometry": self.odometry_source})


class IcpRun:
    """Feed messages one at a time (:meth:`feed`), then take :meth:`result`.

    Args:
        cfg: run configuration.
        roles: role -> topic chosen for this log (decides the odometry source, and whether to
            wait for a ground-truth pose or a transform).
        prior_map: the map, or ``None`` to build it from the first scan.
        filters: which filters to run.
        initial: ``(t_ns, T_world_body)`` to start from; ``None``: the first ``ground_truth``
            message fed, or ``cfg.initial_pose_xyz_rpy`` when ``roles`` has no ground truth.
        frames: the log's transforms (filled by the caller as they arrive).
        world_frame: frame of the poses; ``None``: the first ground-truth message's frame, else
            ``world``.
        rows: where per-scan results are kept (default in memory; ``scanloc run`` spools them to
            disk so memory stays flat in log length).

        worker: a scan worker already started (``make_runner`` starts it before loading the
            map, so that it loads its kernels meanwhile); else one is started at the first scan
            when ``scan_workers`` is 1 and the machine has two cores.

    Call :meth:`close` when not calling :meth:`result`, to stop the scan worker.
    """

    def __init__(self, cfg: IcpRunConfig, *, roles: Mapping[str, str], prior_map: IcpMap | None,
                 filters: Iterable[str] = FILTERS, initial: tuple[int, np.ndarray] | None = None,
                 frames: FrameTree | None = None, world_frame: str | None = None,
                 rows: RowsFactory | None = None, worker: ScanWorker | None = None) -> None:
        self.cfg = cfg
        self.filters = tuple(filters)
        self.prior_map = prior_map
        self.odometry_source = choose_odometry(cfg, roles)
        self.initial = initial
        self.frames = frames if frames is not None else FrameTree()
        self.body_frame = cfg.body_frame
        self.world_frame = world_frame
        self.localizer: IcpLocalizer | None = None
        self.camera_info: r.CameraInfo | None = None
        self.pending_depth: tuple[int, r.DepthImage] | None = None
        # the wheel joints' positions (with κ1 at its default, checked to be counts, not radians)
        self._encoders = WheelEncoders(cfg.icp.kappa1_counts_per_m, cfg.icp.kappa2_track_m,
                                       "icp.kappa1_counts_per_m", IcpConfig.kappa1_counts_per_m,
                                       cfg.icp.wheel_signs, "icp.wheel_signs")
        self._last_wheels: tuple[int, float, float] | None = None  # the last counts taken
        self._odom_twist = OdometryTwist()
        self.rows = rows
        self.notes: list[str] = []
        if cfg.camera_intrinsics is not None:
            self.notes.append(f"depth intrinsics fx, fy, cx, cy = {list(cfg.camera_intrinsics)} "
                              "from camera_intrinsics (the log's CameraInfo is not used)")
        self.degraded: list[str] = []  # why the result should not be trusted as it is
        # the IMU's mount in body_frame (None until its first sample; False: its gyro is unused)
        self._R_body_imu: np.ndarray | bool | None = None
        # no gyro reads exactly 0 on every axis for long: until a sample that does not, the
        # topic may be an accelerometer-only stream, and its zeros do not replace the odometry
        self._gyro_live = False
        self.roles_read = tuple(
            k for k in roles if k in (*SCAN_ROLES, "camera_info", "ground_truth")
            or k == self.odometry_source or (k == "imu" and cfg.use_imu_gyro))
        self._roles = dict(roles)
        self._tf_in_log = any(k in roles for k in ("tf", "tf_static"))
        self._hold = StartHold(START_WAIT_S)
        self._extrinsic: np.ndarray | None = None
        # localizer inputs not yet applied, in order: scans wait for their preparation
        self._queue: deque[tuple[Pending | None, Callable[..., None]]] = deque()
        self._scans_queued = 0
        self._n_scans = 0
        self._t_accepted: int | None = None
        self._worker: ScanWorker | None = worker
        if self.odometry_source == "none":
            self.notes.append("no odometry: constant-velocity prediction "
                              f"(sigma_omega {cfg.icp.cv_sigma_omega_radps} rad/s, "
                              f"sigma_mu {cfg.icp.cv_sigma_mu_mps} m/s per step)")
        if initial is None and "ground_truth" not in roles:
            self.notes.append(f"no ground truth: initial pose {list(cfg.initial_pose_xyz_rpy)} (xyz m, rpy rad)")

    # --- start: hold inputs until the initial pose and the scans' extrinsic are known ---------
    def feed(self, role: str, t_ns: int, record: Any) -> bool:
        """Use one message; returns False if it was not usable (the caller counts it as rejected)."""
        if role == "ground_truth":
            if self.initial is None:
                self.initial = (t_ns, pose_matrix(record))
                self.world_frame = self.world_frame or record.header.frame_id or None
                self._advance()
            return True
        if role not in (*SCAN_ROLES, "camera_info", "imu") and role != self.odometry_source:
            return False
        record = self._check(role, t_ns, record)
        if record is None:
            return False
        if self._hold or self.localizer is None or (role in SCAN_ROLES and self._extrinsic is None):
            self._hold.push(role, t_ns, record)
            self._advance()
            return True
        return self._dispatch(role, t_ns, record)

    def _advance(self, final: bool = False) -> None:
        """Apply held inputs, oldest first, as far as the run can go (``final``: the log ended)."""
        while self._hold:
            role, t_ns, record = self._hold.peek()
            if self.localizer is None:
                if self.initial is None and "ground_truth" in self._roles and not final:
                    while self._hold.full():  # the pose is late: give up the oldest inputs
                        self._hold.drop_oldest()
                    return
                if self.initial is not None and t_ns < self.initial[0]:
                    self._hold.drop_oldest()  # before the initial pose: nothing to apply it to
                    continue
                self._start(t_ns)
            if role in SCAN_ROLES and self._extrinsic is None:
                may_wait = not final and not self._hold.full()
                if not self._resolve_extrinsic(record.header.frame_id, may_wait):
                    return
            self._hold.pop()
            with replaying(role, t_ns):
                self._dispatch(role, t_ns, record)

    def _start(self, t_first_ns: int) -> None:
        if self.initial is not None:
            t0, T0 = self.initial
        else:
            t0, T0 = t_first_ns, pose_from_xyz_rpy(self.cfg.initial_pose_xyz_rpy)
            if "ground_truth" in self._roles:
                self.notes.append("no ground-truth pose in the log: initial pose "
                                  f"{list(self.cfg.initial_pose_xyz_rpy)} (xyz m, rpy rad)")
        if self.world_frame is None:
            self.world_frame = "world"
        self.localizer = IcpLocalizer(
            self.cfg, T_world_body0=T0, t0_ns=t0, T_body_sensor=np.eye(4),
            prior_map=self.prior_map, filters=self.filters,
            have_odometry=self.odometry_source != "none", rows=self.rows)

    def _resolve_extrinsic(self, sensor_frame: str, may_wait: bool) -> bool:
        """Set ``T_body_sensor`` from the frame tree or ``camera_xyz_rpy``; False to wait for TF."""
        cfg = self.cfg
        fallback = f"camera_xyz_rpy {list(cfg.camera_xyz_rpy)} used"
        T = None
        if cfg.camera_extrinsic != "config" and sensor_frame:
            T = self.frames.lookup(self.body_frame, sensor_frame)
            if T is None and may_wait and self._tf_in_log:
                return False  # the transform may still come on /tf_static or /tf
            if T is None and cfg.camera_extrinsic == "tf":
                raise PipelineError(
                    f"icp: no transform {self.body_frame} -> {sensor_frame} in the log "
                    f"(camera_extrinsic=tf): {self.frames.describe(self.body_frame, sensor_frame)}")
            why = None if T is None else optical_frame_mismatch(T, sensor_frame, self.body_frame)
            if why:
                self.degraded.append(f"{why}, or set camera_extrinsic=config and camera_xyz_rpy")
        if T is None:
            if cfg.camera_extrinsic == "config":
                self.notes.append(f"extrinsic from the configuration (camera_extrinsic=config): {fallback}")
            elif not sensor_frame:
                self.notes.append(f"the scans have no frame_id: {fallback}")
            elif not self._tf_in_log:
                self.notes.append(f"no TF in the log: {fallback}")
            else:
                self.notes.append(
                    f"no transform {self.body_frame} -> {sensor_frame} in the log's TF "
                    f"({self.frames.describe(self.body_frame, sensor_frame)}): {fallback}")
            T = pose_from_xyz_rpy(cfg.camera_xyz_rpy)
            if cfg.camera_extrinsic == "auto" and tuple(cfg.camera_xyz_rpy) == DEFAULT_CAMERA_XYZ_RPY:
                # nobody chose this extrinsic: the optical frame at the body origin, no lever arm
                why = ("the scans have no frame_id" if not sensor_frame else
                       f"the log's TF has no transform {self.body_frame} -> {sensor_frame}"
                       if self._tf_in_log else "the log has no TF")
                self.degraded.append(
                    f"{why} and camera_xyz_rpy is left at its default (the optical frame at the "
                    "body origin, no lever arm): publish the transform or set camera_xyz_rpy")
        self._extrinsic = T
        assert self.localizer is not None
        self.localizer.T_body_sensor = T
        return True

    def _dispatch(self, role: str, t_ns: int, record: Any) -> bool:
        if role == "depth_image" and self.cfg.camera_intrinsics is not None:
            self._scan(t_ns, DepthScan(record.depth_m, *map(float, self.cfg.camera_intrinsics)))
            return True
        if role == "camera_info":
            if self.cfg.camera_intrinsics is not None:
                return True  # camera_intrinsics set: the log's CameraInfo is not used
            self.camera_info = record
            if self.pending_depth is not None:
                t_d, depth = self.pending_depth
                self.pending_depth = None
                self._scan(t_d, depth_scan(depth, record))
            return True
        if role == "depth_image":
            if self.camera_info is None:
                self.pending_depth = (t_ns, record)  # the CameraInfo of this frame may come next
                return True
            self._scan(t_ns, depth_scan(record, self.camera_info))
            return True
        if role == "depth_points":
            self._scan(t_ns, record)
            return True
        if role == self.odometry_source == "wheel_encoders":
            return self._wheels(t_ns, record)
        loc = self._loc()
        if role == self.odometry_source == "odom":
            tw = self._odom_twist.twist(t_ns, record)  # from the poses when the twist is zero
            self._apply(t_ns, lambda: loc.on_odometry(t_ns, tw.omega, tw.v, tw.from_pose))
            return True
        if role == "imu":
            omega = self._gyro_in_body(record)
            if omega is not None and not self._gyro_live:
                self._gyro_live = bool(np.any(omega != 0.0))
                if not self._gyro_live:
                    loc.counts["gyro_samples_zero"] += 1  # the odometry's rate stays
                    return True
            if omega is None:
                loc.counts["gyro_samples_not_used"] += 1
            else:
                self._apply(t_ns, lambda: loc.on_gyro(t_ns, omega))
            return True
        return False

    def _gyro_in_body(self, imu: r.Imu) -> np.ndarray | None:
        """The IMU's angular rate in ``body_frame``, or ``None`` when the IMU's mount is unknown
        and its gravity reading says it is not aligned with the body (its gyro is then not
        used). The mount is resolved at the first sample: TF, ``imu_xyz_rpy``, or the body's
        own orientation."""
        if self._R_body_imu is None:
            self._R_body_imu = self._imu_mount(imu)
        if self._R_body_imu is False:
            return None
        return self._R_body_imu @ np.asarray(imu.angular_velocity, dtype=np.float64)

    def _imu_mount(self, imu: r.Imu) -> np.ndarray | bool:
        """``R_body_imu``, or ``False`` for an IMU taken to be mounted rotated: one whose mount
        neither TF nor ``imu_xyz_rpy`` gives (its frame is its own, or the body's, or none) and
        whose gravity reading is over ``MAX_IMU_TILT_DEG`` off its z axis."""
        frame, body = imu.header.frame_id, self.body_frame
        own = bool(frame) and not same_frame(frame, body)  # else it says it is in the body's
        T = self.frames.lookup(body, frame) if own else None
        if T is not None:
            return T[:3, :3]
        if self.cfg.imu_xyz_rpy is not None:
            self.notes.append(f"IMU orientation in {body} from the configuration: imu_xyz_rpy "
                              f"{list(self.cfg.imu_xyz_rpy)}")
            return pose_from_xyz_rpy(self.cfg.imu_xyz_rpy)[:3, :3]
        f = np.asarray(imu.linear_acceleration, dtype=np.float64)
        norm = float(np.linalg.norm(f))
        if np.isfinite(norm) and norm > 0.5 * GRAVITY_MPS2:
            # a ground robot's specific force points up its body z axis, within its accelerations
            tilt = lie.angle_from_z_deg(f)
            if tilt > MAX_IMU_TILT_DEG:
                where = f"no transform {body} -> {frame}" if own else \
                    f"the IMU's samples are stamped in {frame or '(no frame_id)'}"
                self.notes.append(
                    f"{where} and the IMU's gravity is {tilt:.0f}° off its z axis: it is mounted "
                    "rotated, so its gyro is not used (publish its transform on /tf_static or set "
                    "imu_xyz_rpy)")
                return False
        if own:
            self.notes.append(f"no transform {body} -> {frame}: the IMU is taken as aligned with "
                              f"{body} (set imu_xyz_rpy if it is not)")
        return np.eye(3)

    # --- ordering -----------------------------------------------------------------------------
    def _older_than_accepted(self, t_ns: int) -> bool:
        """True for an input stamped before the last one accepted (it would turn time back)."""
        return self._t_accepted is not None and t_ns < self._t_accepted

    def _apply(self, t_ns: int, fn: Callable[..., None], prepared: Pending | None = None) -> None:
        """Apply a localizer input now, or after the scans queued before it."""
        self._t_accepted = t_ns
        if prepared is None and not self._queue:
            fn()
            return
        self._queue.append((prepared, fn))
        if prepared is not None:
            self._scans_queued += 1
            self._drain(keep_scans=1)  # one scan prepares while the one before it is matched

    def _drain(self, keep_scans: int = 0) -> None:
        try:
            while self._queue and self._scans_queued > keep_scans:
                prepared, fn = self._queue.popleft()
                if prepared is None:
                    fn()
                    continue
                self._scans_queued -= 1
                fn(prepared.result())
        except BaseException:
            # as in a one-process run, nothing after the failing input reaches the localizer
            self._queue.clear()
            self._scans_queued = 0
            raise

    def _prepare(self, xyz: np.ndarray | DepthScan, index: int) -> Pending:
        seed = scan_seed(self.cfg.seed, index)
        if self.cfg.scan_workers == 0 or (os.cpu_count() or 1) < 2:  # one core: no gain
            return Pending(None, prepare_scan(xyz, self.cfg.icp, seed))
        if self._worker is None:
            self._worker = ScanWorker(self.cfg.icp)
        return self._worker.submit(xyz, seed)

    def close(self) -> None:
        """Stop the scan worker (queued inputs not yet applied are dropped)."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    def _loc(self) -> IcpLocalizer:
        assert self.localizer is not None  # inputs reach _dispatch only after _start
        return self.localizer

    def _scan(self, t_ns: int, cloud: r.PointCloud | DepthScan) -> None:
        # (a one-row depth image decodes to an unorganized cloud: ``depth_to_cloud``'s rule)
        if (not cloud.organized if isinstance(cloud, r.PointCloud) else cloud.depth_m.shape[0] < 2):
            raise PipelineError("icp: unorganized point clouds are not supported; "
                                "the depth camera must publish organized clouds or depth images")
        loc = self._loc()
        if self._older_than_accepted(t_ns):
            return
        xyz = cloud if isinstance(cloud, DepthScan) else cloud.xyz
        index = self._n_scans
        self._n_scans += 1
        self._apply(t_ns, lambda prepared: loc.on_scan(t_ns, xyz, prepared),
                    prepared=self._prepare(xyz, index))

    def _wheels(self, t_ns: int, sides: tuple[float, float]) -> bool:
        """``sides``: the (left, right) positions :meth:`_check` read from the JointState."""
        loc = self._loc()
        if self._older_than_accepted(t_ns):
            return False
        left, right = sides
        self._apply(t_ns, lambda: loc.on_wheel_counts(t_ns, left, right))
        return True

    def _check(self, role: str, t_ns: int, record: Any) -> Any:
        """Refuse a bad input when it arrives (``DataError``: skipped and counted with
        ``--skip-bad``), before it is held or queued: the record to use (a wheel sample's
        (left, right) positions), ``None`` for one that cannot be used."""
        if role == "depth_image" and not isinstance(record, r.DepthImage):
            what = (f"{record.format!r} compressed" if isinstance(record, r.CompressedImage)
                    else getattr(record, "encoding", "?"))
            raise DataError(f"icp: the depth_image topic holds {what} images, not 16UC1/32FC1 "
                            "depth nor compressedDepth (choose it with --topic depth_image=)")
        if role == "depth_points":
            missing = [k for k in "xyz" if k not in record.fields]
            if missing:
                raise DataError(f"icp: the point cloud has no field {', '.join(missing)} "
                                f"(fields: {', '.join(record.fields)})")
        if role == "odom":
            _check_twist("odometry", record.angular, record.linear)
        if role == "imu":
            _check_twist("IMU gyro", record.angular_velocity)
        if role == "wheel_encoders":
            return self._check_wheels(t_ns, record)
        return record

    def _check_wheels(self, t_ns: int, js: r.JointState) -> tuple[float, float] | None:
        sides = self._encoders.counts(js)  # the wheel joints, finite, in counts
        if sides is None:
            return None
        left, right = sides
        if self._last_wheels is not None and t_ns > self._last_wheels[0]:
            c = self.cfg.icp
            t0, left0, right0 = self._last_wheels
            omega, mu = inputs.from_wheel_counts(left - left0, right - right0, (t_ns - t0) * 1e-9,
                                                 c.kappa1_counts_per_m, c.kappa2_track_m)
            _check_twist("wheel encoder", omega, mu)  # before the counts are taken
        if self._last_wheels is None or t_ns > self._last_wheels[0]:
            self._last_wheels = (t_ns, left, right)
        return sides

    # --- result -------------------------------------------------------------------------------
    def result(self) -> IcpRunResult:
        """Apply every queued input, stop the scan worker and gather the outputs."""
        try:
            self._advance(final=True)
            self._drain()
        finally:
            self.close()
        if self.localizer is None:
            raise PipelineError("icp: the log held no depth scans or odometry to localize with")
        counts = dict(self.localizer.counts)
        self._odom_twist.report(counts, self.notes)
        if counts.get("gyro_samples_zero") and not self._gyro_live:
            self.notes.append(f"the IMU's angular_velocity is exactly 0 in all its "
                              f"{counts['gyro_samples_zero']} samples (an accelerometer-only "
                              "topic? choose the gyro's with --topic imu=): the odometry's turn "
                              "rate was used")
        if self._hold.dropped:
            counts["inputs_before_start"] = self._hold.dropped
            self.notes.append(f"{self._hold.dropped} inputs before the first ground-truth pose "
                              "(the initial pose) were not used")
        return IcpRunResult(tracks=self.localizer.tracks, diagnostics=self.localizer.diagnostics,
                            counts=counts, odometry_source=self.odometry_source,
                            world_frame=self.world_frame or "world",
                            notes=list(dict.fromkeys(self.notes)))


def depth_scan(depth: r.DepthImage, info: r.CameraInfo) -> DepthScan:
    """A depth image and its camera's intrinsics as a scan, with the checks of
    ``formats.decode.depth_to_cloud`` (whose cloud :meth:`DepthScan.cloud` reproduces)."""
    return DepthScan(depth.depth_m, *pinhole_intrinsics(depth, info))


def _check_twist(source: str, omega: np.ndarray, mu: np.ndarray | None = None) -> None:
    """A bad odometry sample is a data error (skipped and counted with --skip-bad)."""
    w = float(np.max(np.abs(omega)))
    v = 0.0 if mu is None else float(np.max(np.abs(mu)))
    if not (np.isfinite(w) and np.isfinite(v)) or w > MAX_RATE_RADPS or v > MAX_SPEED_MPS:
        what = f"rate {w:g} rad/s" + ("" if mu is None else f", speed {v:g} m/s")
        raise DataError(f"{source} {what} is not plausible (limits {MAX_RATE_RADPS:g} rad/s, "
                        f"{MAX_SPEED_MPS:g} m/s)")


class IcpPipeline(RunnerAdapter):
    """:class:`IcpRun` behind the run driver's ``Runner`` contract (``pipelines.registry``)."""

    def __init__(self, run: IcpRun, map_note: dict[str, Any]) -> None:
        super().__init__(run)
        self.map_note = map_note

    def result(self) -> RunResult:
        res = self.run.result()
        degraded, failed = list(self.run.degraded), None
        n, used = res.counts["scans"], res.counts["scans_used"]
        usable = n - (1 if self.run.prior_map is None else 0)  # a first-scan map is no measurement
        if n == 0:
            failed = "icp: no depth scan reached the localizer (see the topic counts)"
        elif usable > 0 and used == 0:
            failed = (f"icp: none of the {n} scans gave ICP a measurement (each had fewer than "
                      f"min_pairs={self.run.cfg.icp.min_pairs} pairs against the map: check the "
                      "map, the depth data and the range limits)")
        elif usable > 0 and used < DEGRADED_SCANS_FRACTION * usable:
            degraded.append(f"only {used} of {usable} scans gave ICP a measurement")
        return RunResult(
            trajectories={name: res.trajectory(name) for name in res.tracks},
            world_frame=res.world_frame, counts=res.counts, notes=res.notes,
            manifest={"filters": list(self.run.filters), "odometry_source": res.odometry_source,
                      "map": self.map_note},
            data=res, degraded=degraded, failed=failed)


def load_map(ctx: RunContext, cfg: IcpRunConfig) -> tuple[IcpMap | None, dict[str, Any]]:
    """The prior map (``None`` for ``--map-from-first-scan``) and its manifest note."""
    from formats.pointcloud_io import read_map
    from formats.sidefiles import side_file_path
    from pipelines.icp.preprocess import estimate_normals

    map_path, from_first_scan = ctx.options.get("map_path"), ctx.options.get("map_from_first_scan")
    if map_path is not None and from_first_scan:
        raise UsageError("--map and --map-from-first-scan exclude each other")
    if from_first_scan:
        return None, {"source": "first scan"}
    if map_path is None:
        beside = side_file_path(ctx.log_path, ".map.ply")
        if not beside.exists():
            raise UsageError(f"{ctx.log_path}: no map given: pass --map MAP.ply|MAP.pcd or "
                             f"--map-from-first-scan (looked for {beside.name} beside the log)")
        map_path = beside
    points, normals = read_map(map_path)
    n_file = int(points.shape[0])
    note: dict[str, Any] = {"source": str(map_path), "points_in_file": n_file}
    finite = np.all(np.isfinite(points), axis=1)
    if not finite.all():
        note["points_not_finite"] = int((~finite).sum())  # dropped
        points = points[finite]
        normals = None if normals is None else normals[finite]
    if normals is not None:
        length = np.linalg.norm(normals, axis=1)
        if not np.all(np.isfinite(length) & (length > 1e-6)):
            note["normals"] = "estimated (the file's normals are zero or not finite for " \
                              f"{int((~(np.isfinite(length) & (length > 1e-6))).sum())} points)"
            normals = None
        elif np.any(np.abs(length - 1) > 1e-3):  # not unit: a point-to-plane residual needs it
            normals = normals / length[:, None]
    if normals is None and len(points) >= 3:
        normals = estimate_normals(points, radius_m=4 * cfg.icp.map_voxel_m)
        note.setdefault("normals", "estimated (none in the file)")
    need = cfg.icp.min_pairs
    if len(points) < need:
        raise DataError(f"{map_path}: {len(points)} usable map points (of {n_file}); ICP needs "
                        f"at least min_pairs={need}")
    m = IcpMap.from_points(points, normals, cfg.icp.map_voxel_m)
    if len(m) < need:
        raise DataError(f"{map_path}: {len(m)} map points after the {cfg.icp.map_voxel_m} m voxel "
                        f"grid (of {n_file}); ICP needs at least min_pairs={need}")
    note["points_used"] = len(m)
    return m, note


def make_runner(ctx: RunContext) -> IcpPipeline:
    """The ICP runner of ``scanloc run --pipeline icp``: checks the roles, loads the map."""
    roles = dict(ctx.roles)
    if "depth_points" in roles and "depth_image" in roles and "depth_image" not in ctx.overrides:
        del roles["depth_image"]  # both present: the organized cloud is used
    cfg: IcpRunConfig = ctx.cfg
    if "depth_image" in roles and "camera_info" not in roles and cfg.camera_intrinsics is None:
        raise TopicError(f"{ctx.log_path}: depth image {roles['depth_image']} has no CameraInfo "
                         "topic; use --topic camera_info=/name, or give the intrinsics with "
                         "--set camera_intrinsics=[fx,fy,cx,cy]")
    # the scan worker starts first: it loads its kernels while this process loads the map
    worker = ScanWorker(cfg.icp) if cfg.scan_workers == 1 and (os.cpu_count() or 1) >= 2 else None
    try:
        prior_map, map_note = load_map(ctx, cfg)
    except BaseException:
        if worker is not None:
            worker.close()
        raise
    name = ctx.options.get("filter_name") or "both"
    filters = FILTERS if name == "both" else (name,)
    run = IcpRun(cfg, roles=roles, prior_map=prior_map, filters=filters, frames=ctx.frames,
                 rows=ctx.rows, worker=worker)
    return IcpPipeline(run, map_note)
