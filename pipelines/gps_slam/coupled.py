"""The integration filter and the visual EKF-SLAM coupled both ways (Berrabah et al. 2011, fig. 2).

With a camera in the log, one feed drives three estimators:

================ ==============================================================================
``ekfi``         EKF-I alone, exactly as without a camera (part 1): the paper's "GPS/INS/
                 encoders" solution, the reference the fused one is compared with
``ekfi_coupled`` a second EKF-I whose odometry updates use the average of the sensor values and
                 the V-SLAM estimate (§3, :meth:`GpsSlamRun._aided`)
``fused``        the V-SLAM EKF (:mod:`pipelines.gps_slam.vslam.slam`): predicted with the
                 coupled EKF-I's v and ω (eq. 15-16), updated by the image features and by the
                 fixes, with the GPS bias as a first-order Gauss-Markov state like EKF-I's
================ ==============================================================================

Correlation between the two filters. The fused filter's prediction takes the coupled EKF-I's
speed and yaw change (their variances from its covariance) and EKF-I's odometry update takes
the fused filter's relative motion back; neither knows the other's cross-covariance. Three
rules keep it from making a covariance over-confident: (1) each fix is used once in each filter,
never a filter's output as the other's measurement (the paper corrects the GPS with EKF-I before
localizing the map; we feed the map the fix with EKF-I's own GPS error model instead, because
EKF-I's position is correlated in time with everything the fused filter already holds); (2)
EKF-I's averaged odometry keeps the sensor's variance or the full-correlation bound, whichever is
larger (:meth:`GpsSlamRun._aided`); (3) the fused filter's motion input carries EKF-I's marginal
variance of v and Δψ plus the motion-model noise of eq. 4, not a smaller one.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from formats import records as r
from formats.decode import decode_compressed
from formats.errors import DataError, PipelineError
from pipelines import lie
from pipelines.common.frames import FrameTree, optical_frame_mismatch
from pipelines.common.rows import Columns, RowsFactory
from pipelines.gps_slam import gnss
from pipelines.gps_slam.ins import IBG, IBP, IP, ITH, IV, gps_white_covariance
from pipelines.gps_slam.runconfig import GpsSlamRunConfig
from pipelines.gps_slam.runner import GpsSlamResult, GpsSlamRun
from pipelines.gps_slam.vslam.ekf import rotation_body
from pipelines.lie import matrix_to_rpy, pose_from_xyz_rpy
from pipelines.registry import RunnerAdapter, RunResult

FUSED_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "t_ns": ((), np.int64), "xyz": ((3,), np.float64), "quat_xyzw": ((4,), np.float64),
    "P_pose": ((4, 4), np.float64), "rp_var": ((2,), np.float64), "b_gps": ((3,), np.float64),
    "speed": ((), np.float64),
}
FRAME_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "t_ns": ((), np.int64), "detected": ((), np.int64), "matched": ((), np.int64),
    "new": ((), np.int64), "rejected": ((), np.int64), "landmarks": ((), np.int64),
    "submap": ((), np.int64),
}
# the optical frame of a forward-looking camera in base_link (x_cam = -y_base, y_cam = -z_base)
R_BODY_OPTICAL_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class CoupledRun:
    """Feed messages one at a time (:meth:`feed`), then take :meth:`result` and :attr:`vslam`."""

    def __init__(self, cfg: GpsSlamRunConfig, *, roles: Mapping[str, str], frames: FrameTree,
                 rows: RowsFactory | None = None,
                 origin: tuple[float, float, float] | None = None,
                 outages_s: list[tuple[float, float]] | None = None) -> None:
        self.cfg = cfg
        self.frames = frames
        self.alone = GpsSlamRun(cfg, roles=roles, frames=frames, rows=rows, origin=origin,
                                outages_s=outages_s)
        self.coupled = GpsSlamRun(cfg, roles=roles, frames=frames, rows=rows, origin=origin,
                                  outages_s=outages_s)
        self.coupled.velocity_aid = self._aid
        self.coupled.fix_listener = self._fix
        self.roles_read = (*self.alone.roles_read, "image",
                           *(("image_info",) if "image_info" in roles
                             and cfg.vslam.camera_intrinsics is None else ()))
        self.counts: Counter[str] = Counter()
        self.notes: list[str] = []
        self.degraded: list[str] = []
        self.fused = Columns(FUSED_COLUMNS, rows)
        self.frame_rows = Columns(FRAME_COLUMNS, rows)
        self.vslam: Any = None  # pipelines.gps_slam.vslam.slam.VisualSlam, at the first frame
        self._info: r.CameraInfo | None = None
        self._last: tuple[int, float, float] | None = None  # (t, ψ, v) of the last fused event
        self._frame_n = 0
        self._last_row_ns = 0
        # the EKF's updates are many small products (n ≈ 200-600): BLAS threads only contend
        # on them (measured on the sample log: 54 s of CPU with one thread against 115-158 s)
        from threadpoolctl import threadpool_limits

        self._blas = threadpool_limits(limits=1, user_api="blas")

    # --- inputs -----------------------------------------------------------------------------
    def feed(self, role: str, t_ns: int, record: Any) -> bool:
        if role == "image_info":
            if self._info is None and self.cfg.vslam.camera_intrinsics is None:
                self._info = record
            return True
        if role == "image":
            return self._image(t_ns, record)
        ok = self.alone.feed(role, t_ns, record)
        self.coupled.feed(role, t_ns, record)
        return ok

    def _aid(self, t_ns: int) -> tuple[float, float, float, float] | None:
        """The V-SLAM's last frame-interval velocity, if recent (at most two frame intervals)."""
        vs = self.vslam
        if vs is None or vs.velocity is None or self._last is None:
            return None
        if (t_ns - vs.last_frame_ns) * 1e-9 > 2.0 * max(vs.frame_interval_s, 0.05):
            return None
        return vs.velocity

    def _motion(self, t_ns: int) -> Any:
        """The coupled EKF-I's motion since the last fused event (speed, yaw change, variances)."""
        from pipelines.gps_slam.vslam.slam import Motion

        ins = self.coupled.ins
        assert ins is not None and self._last is not None
        s = ins.state
        R = s.R_enu_body
        P = ins.P
        v = float((R.T @ s.v_enu)[0])
        var_v = float((R.T @ P[IV, IV] @ R)[0, 0])
        psi = matrix_to_rpy(R)[2]
        t0, psi0, v0 = self._last
        dt = max((t_ns - t0) * 1e-9, 0.0)
        icfg = self.cfg.ins
        # Δψ: the gyro's white noise over dt and the yaw-rate bias's uncertainty times dt
        var_bz = float((R @ P[IBG, IBG] @ R.T)[2, 2])
        var_dpsi = icfg.gyro_noise_density_radps_sqrthz ** 2 * dt + var_bz * dt ** 2
        ds = 0.5 * (v0 + v) * dt
        self._last = (t_ns, psi, v)
        roll, pitch, _ = matrix_to_rpy(R)
        return Motion(ds, var_v * dt ** 2, _wrap(psi - psi0), var_dpsi, roll, pitch)

    def _fix(self, fix: gnss.Fix, lever_body: np.ndarray) -> None:
        vs = self.vslam
        if vs is None or not vs.started:
            return
        vs.predict(fix.t_ns, self._motion(fix.t_ns))
        icfg = self.cfg.ins
        white = gps_white_covariance(fix.cov_enu, icfg.gps_bias_sigma_m) \
            if icfg.gps_covariance_includes_bias and fix.cov_reported else fix.cov_enu
        vs.gps(fix.enu, white, lever_body, icfg.gps_gate_probability, axes=fix.axes)

    def _camera(self, frame_id: str) -> Any:
        """The camera model: intrinsics from ``image_info``, extrinsic by ``vslam.camera_extrinsic``."""
        from pipelines.gps_slam.vslam.camera import CameraModel

        vcfg = self.cfg.vslam
        body = self.cfg.body_frame
        T = None
        if vcfg.camera_extrinsic != "config":
            T = self.frames.lookup(body, frame_id) if frame_id else None
            if T is None and vcfg.camera_extrinsic == "tf":
                raise PipelineError(f"gps-slam: no transform {body} -> {frame_id} in the log "
                                    f"(vslam.camera_extrinsic=tf): "
                                    f"{self.frames.describe(body, frame_id)}")
            why = None if T is None else optical_frame_mismatch(T, frame_id, body)
            if why:
                self.degraded.append(f"{why}, or set vslam.camera_extrinsic=config and "
                                     "vslam.camera_xyz_rpy")
        if T is None and vcfg.camera_xyz_rpy is not None:
            T = pose_from_xyz_rpy(vcfg.camera_xyz_rpy)
            self.notes.append(f"camera pose in {body} from the configuration: camera_xyz_rpy "
                              f"{list(vcfg.camera_xyz_rpy)}")
        if T is None:
            T = np.eye(4)
            T[:3, :3] = R_BODY_OPTICAL_FORWARD
            self.degraded.append(
                f"no transform {body} -> {frame_id or '(no frame)'}: the camera is taken as "
                "looking forward from the body origin; publish its transform or set "
                "vslam.camera_xyz_rpy")
        assert self._info is not None
        return CameraModel.from_info(self._info, T[:3, :3], T[:3, 3])

    def _start_vslam(self, t_ns: int, frame_id: str) -> bool:
        from pipelines.gps_slam.vslam.slam import VisualSlam

        ins = self.coupled.ins
        if ins is None or self._info is None:
            return False
        icfg = self.cfg.ins
        vs = VisualSlam(self.cfg.vslam, self._camera(frame_id),
                        np.asarray(icfg.gps_bias_sigma_m, float), icfg.gps_bias_tau_s)
        s = ins.state
        R = s.R_enu_body
        P = ins.P
        l_imu = self.coupled._l_imu
        p_body = s.p_enu - R @ l_imu
        pose = np.array([*p_body, matrix_to_rpy(R)[2]])
        P4 = np.zeros((4, 4))
        P4[:3, :3] = P[IP, IP]
        P_th_world = R @ P[ITH, ITH] @ R.T
        P4[3, 3] = P_th_world[2, 2]
        P4[:3, 3] = P4[3, :3] = (P[IP, ITH] @ R.T)[:, 2]
        roll, pitch, _ = matrix_to_rpy(R)
        vs.start(t_ns, pose, P4, s.b_gps.copy(), P[IBP, IBP].copy(), roll, pitch)
        self.vslam = vs
        v = float((R.T @ s.v_enu)[0])
        self._last = (t_ns, matrix_to_rpy(R)[2], v)
        self.notes.append(f"visual SLAM started at {(t_ns - (self.alone._t_first or t_ns)) * 1e-9:.1f} s "
                          f"({self._info.width}x{self._info.height} camera)")
        return True

    def _image(self, t_ns: int, record: Any) -> bool:
        if self.cfg.vslam.mode == "off":
            return False
        self.counts["images"] += 1
        intrinsics = self.cfg.vslam.camera_intrinsics
        if self._info is None and intrinsics is None:
            self.counts["images_before_camera_info"] += 1
            return True
        self._frame_n += 1
        if (self._frame_n - 1) % self.cfg.vslam.frame_stride:
            self.counts["images_skipped_stride"] += 1
            return True
        ins = self.coupled.ins
        if ins is None or t_ns < ins.t_ns - 50_000_000:
            self.counts["images_before_start"] += 1
            return True
        try:
            image = decode_compressed(record) if isinstance(record, r.CompressedImage) else record
        except DataError:
            self.counts["images_undecodable"] += 1
            return False
        if self._info is None:
            assert intrinsics is not None
            self._info = _info_from_intrinsics(intrinsics, image)
            self.notes.append(f"camera intrinsics fx, fy, cx, cy = {list(intrinsics)} from "
                              f"vslam.camera_intrinsics, no distortion, "
                              f"{self._info.width}x{self._info.height} from the first image (the "
                              "log's CameraInfo is not used)")
        if self.vslam is None and not self._start_vslam(t_ns, record.header.frame_id):
            return True
        vs = self.vslam
        vs.predict(t_ns, self._motion(t_ns))
        try:
            rec = vs.frame(t_ns, image)
        except DataError as err:  # e.g. an image whose size is not its CameraInfo's
            self.counts["images_rejected"] += 1
            if self.counts["images_rejected"] == 1:
                self.notes.append(f"image rejected (and every such one counted): {err}")
            return False
        self.frame_rows.append_row({
            "t_ns": t_ns, "detected": rec.detected, "matched": rec.matched, "new": rec.new,
            "rejected": sum(rec.rejected.values()), "landmarks": vs.n_landmarks,
            "submap": vs.current_submap})
        self._record(t_ns)
        return True

    def _record(self, t_ns: int) -> None:
        """One row of the fused solution per processed camera frame (after its update, so a fix
        at the same stamp is in it when the log has the fix first, else in the next row)."""
        if len(self.fused) and t_ns <= self._last_row_ns:
            return
        self._last_row_ns = t_ns
        vs = self.vslam
        ins = self.coupled.ins
        pose, P4 = vs.pose, vs.P_pose
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(P4))):
            raise PipelineError(f"gps-slam: the visual SLAM diverged at {t_ns} ns")
        R_ins = ins.state.R_enu_body
        roll, pitch, _ = matrix_to_rpy(R_ins)
        R = rotation_body(float(pose[3]), roll, pitch)  # the V-SLAM's own convention
        P_th = ins.P[ITH, ITH]
        self.fused.append_row({"t_ns": t_ns, "xyz": pose[:3], "quat_xyzw": lie.matrix_to_quat(R),
                               "P_pose": P4, "rp_var": (P_th[0, 0], P_th[1, 1]),
                               "b_gps": vs.b_gps, "speed": self._last[2] if self._last else 0.0})

    # --- result -------------------------------------------------------------------------------
    def result(self) -> tuple[GpsSlamResult, GpsSlamResult]:
        return self.alone.result(), self.coupled.result()

    def close(self) -> None:
        self.alone.close()
        self.coupled.close()
        self._blas.restore_original_limits()


def _info_from_intrinsics(fx_fy_cx_cy: tuple[float, float, float, float],
                          image: r.Image) -> r.CameraInfo:
    """A distortion-free ``CameraInfo`` of ``image``'s size from ``vslam.camera_intrinsics``."""
    fx, fy, cx, cy = (float(x) for x in fx_fy_cx_cy)
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    h, w = image.pixels.shape[:2]
    return r.CameraInfo(image.header, int(h), int(w), "plumb_bob", np.zeros(5), K, np.eye(3),
                        np.hstack([K, np.zeros((3, 1))]))


def fused_trajectory(cols: Columns) -> r.Trajectory:
    """The fused solution: pose, and the covariance of x, y, z, roll, pitch, yaw in the world
    frame (yaw and its correlation with the position from the V-SLAM EKF; roll, pitch from
    EKF-I, which estimates them, uncorrelated)."""
    n = len(cols)
    cov = np.zeros((n, 6, 6))
    if n:
        P4 = np.asarray(cols.P_pose)
        cov[:, :3, :3] = P4[:, :3, :3]
        cov[:, :3, 5] = P4[:, :3, 3]
        cov[:, 5, :3] = P4[:, 3, :3]
        cov[:, 5, 5] = P4[:, 3, 3]
        rp = np.asarray(cols.rp_var)
        cov[:, 3, 3], cov[:, 4, 4] = rp[:, 0], rp[:, 1]
    return r.Trajectory(t_ns=cols.t_ns, xyz=cols.xyz, quat_xyzw=cols.quat_xyzw, frame_id="enu",
                        cov=cov, cov_order=("x", "y", "z", "rx", "ry", "rz"), cov_frame="world",
                        meta={"estimate": "V-SLAM EKF coupled with EKF-I (fused)"})


class CoupledPipeline(RunnerAdapter):
    """:class:`CoupledRun` behind the run driver's ``Runner`` contract."""

    def result(self) -> RunResult:
        from pipelines.gps_slam.runner import GpsSlamPipeline

        run: CoupledRun = self.run
        alone = GpsSlamPipeline(run.alone).result()
        coupled = run.coupled.result()
        counts = dict(alone.counts)
        counts.update({f"coupled_{k}": v for k, v in sorted(run.coupled.counts.items())
                       if k.startswith("odometry_averaged")})
        counts.update(sorted(run.counts.items()))
        degraded = list(alone.degraded) + list(run.degraded)
        notes = list(alone.notes) + list(run.notes)
        vs = run.vslam
        trajectories = dict(alone.trajectories)
        geo = dict(alone.geo_tracks)
        if vs is None:
            degraded.append("the visual SLAM never started (no image after the integration "
                            "filter's start, or no CameraInfo)")
        else:
            counts.update({f"vslam_{k}": v for k, v in sorted(vs.counts.items())})
            trajectories["ekfi_coupled"] = _ekfi_trajectory(coupled, "EKF-I coupled with V-SLAM")
            trajectories["fused"] = fused_trajectory(run.fused)
            geo["fused"] = fused_geo_track(run.fused, alone.data.origin)
        manifest = dict(alone.manifest)
        manifest["parts"] = ["ekf-i", "v-slam"] if vs is not None else ["ekf-i"]
        if vs is not None:
            manifest["vslam"] = vs.summary()
        return RunResult(trajectories=trajectories, world_frame="enu", counts=counts,
                         notes=notes, degraded=degraded, geo_tracks=geo, manifest=manifest,
                         data=CoupledData(alone.data, coupled, run.fused, run.frame_rows, vs))


def _ekfi_trajectory(res: GpsSlamResult, estimate: str) -> r.Trajectory:
    from pipelines.gps_slam.runner import _trajectories

    traj = _trajectories(res)["ekfi"]
    return r.Trajectory(t_ns=traj.t_ns, xyz=traj.xyz, quat_xyzw=traj.quat_xyzw,
                        frame_id=traj.frame_id, cov=traj.cov, cov_order=traj.cov_order,
                        cov_frame=traj.cov_frame, meta={"estimate": estimate})


def fused_geo_track(cols: Columns, origin: tuple[float, float, float]) -> Any:
    """The fused solution in WGS-84 (``track_fused.csv`` / ``.geojson``)."""
    from formats.track_io import GeoTrack, heading_deg_from_yaw
    from pipelines.geodesy import LocalTangentPlane

    xyz = np.asarray(cols.xyz)
    lat, lon, h = LocalTangentPlane(*origin).enu_to_geodetic(xyz)
    P4 = np.asarray(cols.P_pose)
    yaw = np.array([math.atan2(R[1, 0], R[0, 0]) for R in
                    (lie.quat_to_matrix(q) for q in np.asarray(cols.quat_xyzw))])
    return GeoTrack(t_ns=np.asarray(cols.t_ns), lat_deg=np.asarray(lat), lon_deg=np.asarray(lon),
                    height_m=np.asarray(h), enu=xyz,
                    sigma_enu=np.sqrt(np.maximum(np.diagonal(P4[:, :3, :3], axis1=1, axis2=2), 0)),
                    speed_mps=np.abs(np.asarray(cols.speed)), heading_deg=heading_deg_from_yaw(yaw),
                    origin_geodetic=tuple(origin), name="fused")


@dataclass
class CoupledData:
    """What the writer needs of a coupled run (``RunResult.data``)."""

    alone: GpsSlamResult
    coupled: GpsSlamResult
    fused: Columns
    frames: Columns
    vslam: Any  # VisualSlam or None

    # the part-1 writer reads these of ``data``
    def __getattr__(self, key: str) -> Any:
        return getattr(self.__dict__["alone"], key)
