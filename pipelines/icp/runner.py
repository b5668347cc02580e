"""Drive :class:`IcpLocalizer` from decoded log messages (``scanloc run --pipeline icp``).

The caller opens the log (``formats.logreader``) and hands over the messages of the roles below
in time order; this module turns each into the localizer's inputs and gathers the result.

With ``scan_workers = 1`` each scan's preparation (edge mask, normals, sampling: a pure function
of the scan) runs in a worker process while this one matches the previous scan and runs the
filters. The localizer's inputs after a scan wait, in order, until that scan is matched, so the
filters see exactly the sequence of a one-process run, and the outputs are identical.

====================== ===================================================================
role                   use
====================== ===================================================================
``depth_points``       organized ``PointCloud2`` in the depth optical frame -> a scan
``depth_image``        16UC1 / 32FC1 depth + ``camera_info`` -> organized cloud -> a scan
``wheel_encoders``     ``JointState`` cumulative counts of the joints named ``*left*`` and
                       ``*right*`` -> (ω, µ) with κ1, κ2 (preferred odometry)
``odom``               ``nav_msgs/Odometry`` body twist -> (ω, µ)
``imu``                gyro -> ω (``use_imu_gyro``)
``ground_truth``       ``PoseStamped`` / ``TransformStamped`` / ``Odometry``: initial pose and the
                       ground truth written beside the result
``tf_static``          the body -> depth-camera extrinsic
====================== ===================================================================
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formats import records as r
from formats.decode import depth_to_cloud
from formats.errors import PipelineError
from pipelines import lie
from pipelines.icp.localizer import (
    FILTERS, Columns, DiagnosticsTable, FilterTrack, IcpLocalizer, IcpRunConfig, Rows, RowsFactory,
    pose_from_xyz_rpy, prepare_scan, scan_seed,
)
from pipelines.icp.map import IcpMap
from pipelines.icp.worker import Pending, ScanWorker

DEPTH_ROLES = ("depth_points", "depth_image")
ODOMETRY_ROLES = ("wheel_encoders", "odom")
OPTIONAL_ROLES = ("camera_info", "wheel_encoders", "odom", "imu", "ground_truth", "tf_static")


def choose_odometry(cfg: IcpRunConfig, available: Iterable[str]) -> str:
    """The odometry role to use: ``cfg.odometry`` or, for ``auto``, wheel encoders > odom > none."""
    available = set(available)
    if cfg.odometry != "auto":
        if cfg.odometry != "none" and cfg.odometry not in available:
            raise PipelineError(f"odometry={cfg.odometry!r} requested but the log has no such topic")
        return cfg.odometry
    return next((role for role in ODOMETRY_ROLES if role in available), "none")


def pose_matrix(record: Any) -> np.ndarray:
    """``(4, 4)`` pose of a PoseStamped / TransformStamped / Odometry / PoseWithCovariance record."""
    if isinstance(record, r.Transform):
        return lie.pose(lie.quat_to_matrix(record.quat_xyzw), record.translation)
    return lie.pose(lie.quat_to_matrix(record.quat_xyzw), record.position)


class StaticTransforms:
    """A static TF tree: ``T_parent_child`` per child frame, composed on request."""

    def __init__(self) -> None:
        self._parent: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, tf: r.TFMessage) -> None:
        for t in tf.transforms:
            self._parent[t.child_frame_id] = (t.header.frame_id, pose_matrix(t))

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """``T_target_source`` if both frames are on one chain of the tree, else ``None``."""
        def to_root(frame: str) -> dict[str, np.ndarray]:
            chain = {frame: np.eye(4)}
            T = np.eye(4)
            while frame in self._parent and len(chain) <= len(self._parent) + 1:
                frame, T_pc = self._parent[frame][0], self._parent[frame][1]
                T = T_pc @ T  # T_root..child accumulates upwards
                chain[frame] = T.copy()
            return chain

        up_s, up_t = to_root(source), to_root(target)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            return None
        return lie.pose_inv(up_t[common]) @ up_s[common]


@dataclass
class IcpRunResult:
    """What a run produced (all in memory: poses at scan rate, diagnostics per scan)."""

    tracks: dict[str, FilterTrack]
    diagnostics: DiagnosticsTable
    ground_truth: r.Trajectory | None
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
        roles: role -> topic chosen for this log (decides the odometry source).
        prior_map: the map, or ``None`` to build it from the first scan.
        filters: which filters to run.
        initial: ``(t_ns, T_world_body)`` to start from (e.g. the first ground-truth pose), or
            ``None`` for ``cfg.initial_pose_xyz_rpy``.
        static_tf: the log's static transforms (read before the run).
        body_frame: the robot body frame of the extrinsic lookup.
        rows: where per-scan results are kept (default in memory; ``scanloc run`` spools them to
            disk so memory stays flat in log length).

    Call :meth:`close` when not calling :meth:`result`, to stop the scan worker.
    """

    def __init__(self, cfg: IcpRunConfig, *, roles: Mapping[str, str], prior_map: IcpMap | None,
                 filters: Iterable[str] = FILTERS, initial: tuple[int, np.ndarray] | None = None,
                 static_tf: StaticTransforms | None = None, body_frame: str = "base_link",
                 world_frame: str = "world", rows: RowsFactory | None = None) -> None:
        self.cfg = cfg
        self.filters = tuple(filters)
        self.prior_map = prior_map
        self.odometry_source = choose_odometry(cfg, roles)
        self.initial = initial
        self.static_tf = static_tf or StaticTransforms()
        self.body_frame = body_frame
        self.world_frame = world_frame
        self.localizer: IcpLocalizer | None = None
        self.camera_info: r.CameraInfo | None = None
        self.pending_depth: tuple[int, r.DepthImage] | None = None
        self.wheel_idx: tuple[int, int] | None = None
        self.rows = rows or Rows
        self.gt = Columns({"t_ns": ((), np.int64), "xyz": ((3,), np.float64),
                           "quat_xyzw": ((4,), np.float64)}, self.rows)
        self.notes: list[str] = []
        # localizer inputs not yet applied, in order: scans wait for their preparation
        self._queue: deque[tuple[Pending | None, Callable[..., None]]] = deque()
        self._scans_queued = 0
        self._n_scans = 0
        self._t_accepted: int | None = None
        self._worker: ScanWorker | None = None
        if self.odometry_source == "none":
            self.notes.append("no odometry: constant-velocity prediction "
                              f"(sigma_omega {cfg.icp.cv_sigma_omega_radps} rad/s, "
                              f"sigma_mu {cfg.icp.cv_sigma_mu_mps} m/s per step)")
        if initial is None:
            self.notes.append(f"no ground truth: initial pose {list(cfg.initial_pose_xyz_rpy)} (xyz m, rpy rad)")

    # --- dispatch -----------------------------------------------------------------------------
    def feed(self, role: str, t_ns: int, record: Any) -> bool:
        """Use one message; returns False if it was not usable (the caller counts it as rejected)."""
        if role == "ground_truth":
            T = pose_matrix(record)
            self.gt.append_row({"t_ns": t_ns, "xyz": T[:3, 3], "quat_xyzw": lie.matrix_to_quat(T[:3, :3])})
            return True
        if role == "tf_static":
            self.static_tf.add(record)
            return True
        if role == "camera_info":
            self.camera_info = record
            if self.pending_depth is not None:
                t_d, depth = self.pending_depth
                self.pending_depth = None
                self._scan(t_d, depth_to_cloud(depth, record))
            return True
        if role == "depth_image":
            if self.camera_info is None:
                self.pending_depth = (t_ns, record)  # the CameraInfo of this frame may come next
                return True
            self._scan(t_ns, depth_to_cloud(record, self.camera_info))
            return True
        if role == "depth_points":
            self._scan(t_ns, record)
            return True
        if role == self.odometry_source == "wheel_encoders":
            return self._wheels(t_ns, record)
        if role == self.odometry_source == "odom":
            loc = self._loc(t_ns)
            self._apply(t_ns, lambda: loc.on_odometry(t_ns, record.angular, record.linear))
            return True
        if role == "imu":
            loc = self._loc(t_ns)
            self._apply(t_ns, lambda: loc.on_gyro(t_ns, record.angular_velocity))
            return True
        return False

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

    def _prepare(self, xyz: np.ndarray, index: int) -> Pending:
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

    def _loc(self, t_ns: int, frame_id: str | None = None) -> IcpLocalizer:
        if self.localizer is None:
            T0 = self.initial[1] if self.initial is not None else pose_from_xyz_rpy(self.cfg.initial_pose_xyz_rpy)
            self.localizer = IcpLocalizer(
                self.cfg, T_world_body0=T0, t0_ns=t_ns, T_body_sensor=self._extrinsic(frame_id),
                prior_map=self.prior_map, filters=self.filters,
                have_odometry=self.odometry_source != "none", rows=self.rows)
        return self.localizer

    def _extrinsic(self, sensor_frame: str | None) -> np.ndarray:
        if sensor_frame:
            T = self.static_tf.lookup(self.body_frame, sensor_frame)
            if T is not None:
                return T
            self.notes.append(f"no static transform {self.body_frame} -> {sensor_frame}: "
                              f"camera_xyz_rpy {list(self.cfg.camera_xyz_rpy)} used")
        else:
            self.notes.append(f"extrinsic from camera_xyz_rpy {list(self.cfg.camera_xyz_rpy)}")
        return pose_from_xyz_rpy(self.cfg.camera_xyz_rpy)

    def _scan(self, t_ns: int, cloud: r.PointCloud) -> None:
        if not cloud.organized:
            raise PipelineError("icp: unorganized point clouds are not supported; "
                                "the depth camera must publish organized clouds or depth images")
        loc = self._loc(t_ns, cloud.header.frame_id)
        if self._older_than_accepted(t_ns):
            return
        xyz = cloud.xyz
        index = self._n_scans
        self._n_scans += 1
        self._apply(t_ns, lambda prepared: loc.on_scan(t_ns, xyz, prepared),
                    prepared=self._prepare(xyz, index))

    def _wheels(self, t_ns: int, js: r.JointState) -> bool:
        if self.wheel_idx is None:
            names = [n.lower() for n in js.name]
            left = [i for i, n in enumerate(names) if "left" in n]
            right = [i for i, n in enumerate(names) if "right" in n]
            if len(left) != 1 or len(right) != 1:
                raise PipelineError(f"wheel encoders: need one joint named *left* and one *right*, got {list(js.name)}")
            self.wheel_idx = (left[0], right[0])
        i, j = self.wheel_idx
        if js.position.shape[0] <= max(i, j):
            return False
        loc = self._loc(t_ns)
        if self._older_than_accepted(t_ns):
            return False
        left, right = float(js.position[i]), float(js.position[j])
        self._apply(t_ns, lambda: loc.on_wheel_counts(t_ns, left, right))
        return True

    # --- result -------------------------------------------------------------------------------
    def result(self) -> IcpRunResult:
        """Apply every queued input, stop the scan worker and gather the outputs."""
        try:
            self._drain()
        finally:
            self.close()
        if self.localizer is None:
            raise PipelineError("icp: the log held no depth scans or odometry to localize with")
        gt = None
        if len(self.gt):
            gt = r.Trajectory(t_ns=self.gt.t_ns, xyz=self.gt.xyz, quat_xyzw=self.gt.quat_xyzw,
                              frame_id=self.world_frame)
        return IcpRunResult(tracks=self.localizer.tracks, diagnostics=self.localizer.diagnostics,
                            ground_truth=gt, counts=dict(self.localizer.counts),
                            odometry_source=self.odometry_source, world_frame=self.world_frame,
                            notes=list(dict.fromkeys(self.notes)))
