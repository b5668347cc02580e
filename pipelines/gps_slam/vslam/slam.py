"""One camera frame through the visual EKF-SLAM (Berrabah et al. 2011, §4), and its GPS updates.

:class:`VisualSlam` owns the front end (SIFT, candidate tracks, RANSAC ``F``), the EKF (robot
pose, GPS bias and the current local map's landmarks) and the local maps. It knows nothing of
the integration filter: the caller gives the motion between events (``v``, ``Δψ`` and their
variances, eq. 15-16) and the fixes, and reads back the pose, the relative motion of the last
frame interval (for the integration filter's velocity update) and the maps.

A frame, in order:

1. predict to the frame's time with the caller's motion (eq. 4, 15-16);
2. detect and describe SIFT keypoints, match them to the previous frame, ``F`` by RANSAC
   (eq. 20), flag the outliers as moving against the scene;
3. associate the detections with the current map's visible landmarks by the combined distance
   of eq. 21 (Mahalanobis + descriptor + epipolar) and update (eq. 11-13);
4. when the local map whose base is nearest the robot (eq. 25) is an older one, try its
   landmarks the same way; enough matches close a loop: the two maps are fused (eq. 26) and the
   robot corrected;
5. candidates matched in j consecutive frames become landmarks: inverse depth anchored at the
   camera, the prior from the epipolar depth of their first and last views (eq. 19) when the
   parallax allows, else a wide prior (undelayed initialisation);
6. a key instant (Th⁻ and a scene cut, or Th⁺) freezes the local map and starts the next with
   its base at the current pose (eq. 22-24);
7. the pose is cloned, so the next frame's relative motion has its exact covariance.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from formats import records as r
from pipelines.gps_slam.vslam.association import AssociationConfig, associate
from pipelines.gps_slam.vslam.camera import CameraModel
from pipelines.gps_slam.vslam.config import VslamConfig, auto_pyramid_level
from pipelines.gps_slam.vslam.ekf import VslamEkf, camera_pose, observe_xyz
from pipelines.gps_slam.vslam.frontend import (
    FrameFeatures,
    Frontend,
    FrontendConfig,
    epipolar_depth,
    epipolar_lines,
)
from pipelines.gps_slam.vslam.submaps import LoopClosure, Submap, SubmapManager

NS = 1e-9


@dataclass
class Landmark:
    """What the map keeps of a landmark beside its EKF block (association, outputs)."""

    id: int
    submap: int
    desc: np.ndarray
    first_frame: int
    last_frame: int
    last_uv: np.ndarray
    times_matched: int = 0


@dataclass
class Motion:
    """The caller's motion since the last event: forward distance ``ds`` (m), yaw change
    ``dpsi`` (rad), their variances, and the attitude (roll, pitch) at its end."""

    ds: float
    var_ds: float
    dpsi: float
    var_dpsi: float
    roll: float = 0.0
    pitch: float = 0.0


@dataclass
class FrameRecord:
    """Per-frame feature counts (``frames.csv``)."""

    t_ns: int
    detected: int
    matched: int
    new: int
    loop: int
    rejected: dict[str, int] = field(default_factory=dict)


class VisualSlam:
    """Feed :meth:`start`, then :meth:`predict`, :meth:`gps` and :meth:`frame` in time order."""

    def __init__(self, cfg: VslamConfig, camera: CameraModel, gps_bias_sigma_m: np.ndarray,
                 gps_bias_tau_s: float) -> None:
        self.cfg = cfg
        self.camera = camera
        self.frontend = Frontend(camera, FrontendConfig(n_features=cfg.sift_features,
                                                        j_consecutive=cfg.j_consecutive,
                                                        pyramid_level=auto_pyramid_level(
                                                            camera.width)
                                                        if cfg.pyramid_level is None
                                                        else cfg.pyramid_level))
        self.assoc_cfg = AssociationConfig()
        self._bias = (np.asarray(gps_bias_sigma_m, dtype=float), float(gps_bias_tau_s))
        self.ekf: VslamEkf | None = None
        self.maps = SubmapManager(cfg.th_plus, cfg.th_minus, cfg.max_bases_in_state)
        self.landmarks: dict[int, Landmark] = {}  # every landmark ever made (ids never reused)
        self.counts: Counter[str] = Counter()
        self.frames: list[FrameRecord] = []
        self.last_frame_ns = 0
        self.frame_interval_s = 0.0
        self._frame_index = -1
        self._t_ns = 0
        self._roll = self._pitch = 0.0
        self._track_landmark: dict[int, int] = {}  # front-end track id -> landmark id
        # frame stamp -> camera pose (R, p) of the recent frames chained from the predicted
        # motions only (a dead-reckoned frame: a track's first view for eq. 19)
        self._cams: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._prev_pose: np.ndarray | None = None
        self._prev_attitude = (0.0, 0.0)
        self._velocity: tuple[float, float, float, float] | None = None
        self._fused_ns: dict[int, int] = {}  # local map -> when it last closed a loop
        self._last_closed_start_ns = -2 ** 62  # start of the map of the last loop closure

    # --- life cycle -----------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return self.ekf is not None

    def start(self, t_ns: int, pose: np.ndarray, P_pose: np.ndarray, b_gps: np.ndarray,
              P_bias: np.ndarray, roll: float = 0.0, pitch: float = 0.0) -> None:
        """Start at the integration filter's pose ``[x, y, z, ψ]`` (ENU) and GPS bias."""
        sigma_b, tau = self._bias
        cfg = self.cfg
        self.ekf = VslamEkf(self.camera, np.asarray(pose, float), np.asarray(P_pose, float),
                            sigma_b, tau, gps_bias0=np.asarray(b_gps, float),
                            P_gps_bias0=np.asarray(P_bias, float),
                            model_noise_psd=(0.0, 0.0, cfg.z_walk_sigma_mps ** 2, 0.0),
                            sigma_px=cfg.sigma_px)
        self.maps.start_new(self.ekf, t_ns, "start")
        self._t_ns = t_ns
        self._roll, self._pitch = roll, pitch

    @property
    def pose(self) -> np.ndarray:
        assert self.ekf is not None
        return self.ekf.pose

    @property
    def P_pose(self) -> np.ndarray:
        assert self.ekf is not None
        return self.ekf.P_pose

    @property
    def b_gps(self) -> np.ndarray:
        assert self.ekf is not None
        return self.ekf.gps_bias

    @property
    def n_landmarks(self) -> int:
        return 0 if self.ekf is None else len(self.ekf.ids)

    @property
    def current_submap(self) -> int:
        return self.maps.current.id if self.maps.submaps else -1

    @property
    def velocity(self) -> tuple[float, float, float, float] | None:
        """The last frame interval's ``(v, σ_v, ω, σ_ω)`` (None before the second frame)."""
        return self._velocity

    def predict(self, t_ns: int, motion: Motion) -> None:
        """Predict to ``t_ns`` (eq. 4, 15-16) with the caller's motion since the last event."""
        assert self.ekf is not None
        dt = (t_ns - self._t_ns) * NS
        if dt <= 0.0:
            return
        cfg = self.cfg
        # v and ω as the interval's means; their variances the caller's plus the model's V, Ω
        var_v = motion.var_ds / dt ** 2 + cfg.v_model_sigma_mps ** 2 / dt
        var_w = motion.var_dpsi / dt ** 2 + cfg.w_model_sigma_radps ** 2 / dt
        self.ekf.predict(motion.ds / dt, motion.dpsi / dt, dt, var_v, var_w,
                         roll=motion.roll, pitch=motion.pitch)
        self._t_ns = t_ns
        self._roll, self._pitch = motion.roll, motion.pitch

    def gps(self, p_enu: np.ndarray, R_white: np.ndarray, lever_body: np.ndarray,
            gate_prob: float | None, axes: tuple[int, ...] = (0, 1, 2)) -> bool:
        """A fix (ENU, white covariance) at the current time: position + GPS bias update, on
        the ENU rows ``axes`` ((0, 1): a 2-D fix)."""
        assert self.ekf is not None
        _, ok = self.ekf.update_gps(p_enu, R_white, lever_body, roll=self._roll,
                                    pitch=self._pitch, gate_prob=1.0 if gate_prob is None
                                    else gate_prob, axes=axes)
        self.counts["fixes_used" if ok else "fixes_rejected_gate"] += 1
        return ok

    # --- a frame ---------------------------------------------------------------------------
    def frame(self, t_ns: int, image: r.Image) -> FrameRecord:
        """Process one image at the filter's current time (the caller predicted to ``t_ns``)."""
        assert self.ekf is not None
        cfg = self.cfg
        ekf = self.ekf
        self._frame_index += 1
        k = self._frame_index
        gap = (t_ns - self.last_frame_ns) * NS if self.last_frame_ns else 0.0
        if gap > cfg.max_frame_gap_s:
            self.frontend.reset()
            self.counts["frame_gaps"] += 1
        prior = self._motion_prior()
        self._chain_camera(t_ns, None if gap > cfg.max_frame_gap_s else prior)
        feats = self.frontend.process(t_ns, image, motion=prior)
        rejected: Counter[str] = Counter()
        used = feats.moving.copy()
        rejected["moving"] += int(feats.moving.sum())

        matched = self._update(feats, list(ekf.ids), used, rejected, k)
        loop = self._try_loop(feats, used, rejected, k, t_ns)
        new = self._new_landmarks(feats, used, k)
        ekf.convert_linear(cfg.linearity_threshold)
        self._key_instant(t_ns, feats.scene_cut)

        self._velocity = self._relative_velocity(gap)
        ekf.clone_pose()
        self.frame_interval_s = gap or self.frame_interval_s
        self.last_frame_ns = t_ns
        self._prev_pose = ekf.pose.copy()
        self._prev_attitude = (self._roll, self._pitch)
        while len(self._cams) > self.frontend.cfg.history_len + 2:  # a track's first view
            self._cams.pop(next(iter(self._cams)))
        rec = FrameRecord(t_ns, len(feats), matched, new, loop, dict(rejected))
        self.frames.append(rec)
        self.counts["frames"] += 1
        self.counts["observations_matched"] += matched + loop
        self.counts["landmarks_new"] += new
        for key, n in rejected.items():
            self.counts[f"rejected_{key}"] += n
        return rec

    def _motion_prior(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The camera's predicted motion since the last frame, ``(R_21, t_21)`` (front end's
        motion-prior check of the features moving against the scene)."""
        if self._prev_pose is None:
            return None
        return self._relative_camera(self._prev_pose, self.ekf.pose, self._prev_attitude)

    def _chain_camera(self, t_ns: int, prior: tuple[np.ndarray, np.ndarray] | None) -> None:
        """The camera pose of this frame in the chain of predicted motions: ``R_2 = R_1 R_21ᵀ``,
        ``p_2 = p_1 − R_2 t_21``; a new chain without a prior (first frame, a gap). The updates'
        corrections (a fix moving the robot by decimetres) are not motion between the views."""
        if prior is None or not self._cams:
            self._cams.clear()
            self._cams[t_ns] = (np.eye(3), np.zeros(3))
            return
        R1, p1 = self._cams[next(reversed(self._cams))]
        R21, t21 = prior
        R2 = R1 @ R21.T
        self._cams[t_ns] = (R2, p1 - R2 @ t21)

    def _relative_camera(self, pose1: np.ndarray, pose2: np.ndarray,
                         attitude1: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """``(R_21, t_21)`` with ``X_2 = R_21 X_1 + t_21`` between two robot poses' cameras, the
        first at its own ``(roll, pitch)``, the second at the current one: the floor's sway
        changes the attitude between views by as much as the parallax of a far landmark."""
        _, R1, p1 = camera_pose(pose1, self.camera, *attitude1)
        _, R2, p2 = camera_pose(pose2, self.camera, self._roll, self._pitch)
        return R2.T @ R1, R2.T @ (p1 - p2)

    def _associate(self, feats: FrameFeatures, ids: list[int], used: np.ndarray,
                   rejected: Counter[str], k: int, uv: np.ndarray, S: np.ndarray,
                   vis: np.ndarray) -> tuple[list[int], np.ndarray]:
        """Eq. 21 between the free detections and the landmarks ``ids`` (predictions given)."""
        free = np.flatnonzero(~used)
        if not ids or not len(free) or not vis.any():
            return [], np.zeros(0, dtype=int)
        sel = np.flatnonzero(vis)
        ids_v = [ids[j] for j in sel]
        desc = np.stack([self.landmarks[i].desc for i in ids_v])
        prev = np.array([self.landmarks[i].last_uv if self.landmarks[i].last_frame == k - 1
                         else (np.nan, np.nan) for i in ids_v]).reshape(-1, 2)
        lines = np.full((len(ids_v), 3), np.nan)
        have = np.isfinite(prev[:, 0])
        if feats.F is not None and have.any():
            lines[have] = epipolar_lines(feats.F, prev[have])
        res = associate(feats.uv[free], feats.desc[free], uv[sel], S[sel], desc, lines,
                        self.assoc_cfg)
        for key, n in res.rejected.items():
            rejected[key] += n
        return [ids_v[j] for j in res.landmark], free[res.detection]

    def _apply(self, feats: FrameFeatures, lm: list[int], det: np.ndarray, used: np.ndarray,
               rejected: Counter[str], k: int) -> int:
        """The stacked feature update (eq. 17-18) of the matched pairs; bookkeeping."""
        assert self.ekf is not None
        if not lm:
            return 0
        _, ok = self.ekf.update_features(lm, feats.uv[det], self.cfg.sigma_px, self._roll,
                                         self._pitch)
        rejected["gate_update"] += int((~ok).sum())
        for i, d, good in zip(lm, det, ok, strict=True):
            if good:
                L = self.landmarks[i]
                L.last_frame, L.last_uv, L.desc = k, feats.uv[d].copy(), feats.desc[d].copy()
                L.times_matched += 1
                used[d] = True
                self._track_landmark[int(feats.track_id[d])] = i
        return int(ok.sum())

    def _update(self, feats: FrameFeatures, ids: list[int], used: np.ndarray,
                rejected: Counter[str], k: int) -> int:
        assert self.ekf is not None
        if not ids:
            return 0
        uv, S, vis = self.ekf.predict_observations(ids, self._roll, self._pitch)
        lm, det = self._associate(feats, ids, used, rejected, k, uv, S, vis)
        return self._apply(feats, lm, det, used, rejected, k)

    def _try_loop(self, feats: FrameFeatures, used: np.ndarray, rejected: Counter[str], k: int,
                  t_ns: int) -> int:
        """Eq. 25-26: the nearest older local map, tried with its stored landmarks; enough
        matches (eq. 21) fuse it into the current one and correct the robot."""
        assert self.ekf is not None
        ekf, maps, cfg = self.ekf, self.maps, self.cfg
        maps.sync(ekf, landmarks=False)  # the bases as the EKF knows them now
        # eq. 25 over every map, the current one included: only when an older map's base is the
        # nearest has the robot come back to ground it mapped before
        j = maps.nearest(ekf.pose[:3], exclude=maps.loaded | maps.retired)
        if j is None or j == maps.current.id:
            return 0
        old = maps.submaps[j]
        min_age_ns = cfg.loop_min_age_s * 1e9
        if (not len(old.landmark_ids) or old.end_ns is None or t_ns - old.end_ns < min_age_ns
                or t_ns - self._fused_ns.get(j, -2 ** 62) < min_age_ns
                # nor one mapped within loop_min_age_s of the map that closed the last loop: the
                # error they share with it (the robot's, then) would be counted twice
                or abs(old.start_ns - self._last_closed_start_ns) < min_age_ns
                or np.linalg.norm(old.base[:2] - ekf.pose[:2]) > cfg.loop_radius_m):
            return 0
        uv, S, vis = self._predict_stored(old)
        if vis.sum() < cfg.loop_min_matches:
            return 0
        self.counts["loop_trials"] += 1
        ids = [int(i) for i in old.landmark_ids]
        trial: Counter[str] = Counter()
        lm, det = self._associate(feats, ids, used, trial, k, uv, S, vis)
        if len(lm) < cfg.loop_min_matches:
            return 0
        accepted: list[int] = []

        def update(_: np.ndarray) -> int:
            accepted.append(self._apply(feats, lm, det, used, rejected, k))
            return accepted[0]

        rec = maps.fuse(ekf, j, t_ns, update=update)
        self._fused_ns[j] = t_ns
        self._last_closed_start_ns = old.start_ns
        self.counts["loop_closures"] += 1
        self.counts["loop_observations"] += rec.landmarks_matched
        return rec.landmarks_matched

    def _predict_stored(self, sm: Submap) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predicted pixels and ``S`` of a stored map's landmarks (not in the EKF), as the
        update after eq. 26 will see them: a landmark is ``m = B ⊕ m^B``, so ``S`` holds the
        joint covariance of the robot and the map's base (their correlation through the chain
        and the GPS bias) and each landmark's own 3×3 block in the base frame."""
        assert self.ekf is not None
        ekf = self.ekf
        pts, J_B, Rz = ekf.local_to_g(sm.landmarks_local, sm.id)
        uv, H_r, H_m, depth = observe_xyz(ekf.pose, pts, self.camera, self._roll, self._pitch)
        K = len(pts)
        C = sm.landmark_cov_local.reshape(K, 3, K, 3)[np.arange(K), :, np.arange(K), :]
        H_rb = np.concatenate([H_r, H_m @ J_B], axis=2)  # (K, 2, 8) on [r, B]
        ix = np.r_[0:4, np.arange(ekf.size)[ekf.base_slice(sm.id)]]
        H_l = H_m @ Rz
        S = (H_rb @ ekf.cov_block(ix) @ H_rb.transpose(0, 2, 1)
             + H_l @ C @ H_l.transpose(0, 2, 1) + self.cfg.sigma_px ** 2 * np.eye(2))
        front = depth > ekf.min_depth_m
        vis = front & self.camera.inside(np.where(front[:, None], uv, -1.0))
        return uv, S, vis

    def _new_landmarks(self, feats: FrameFeatures, used: np.ndarray, k: int) -> int:
        """Candidates matched in j consecutive frames become landmarks (§4.1, eq. 19)."""
        assert self.ekf is not None
        cfg = self.cfg
        ready = [int(d) for d in np.flatnonzero(~used & feats.ready)
                 if int(feats.track_id[d]) not in self._track_landmark]
        ready.sort(key=lambda d: -int(feats.track_len[d]))
        room = cfg.th_plus - self.maps.feature_count(self.ekf)
        made = 0
        for d in ready[: max(0, min(cfg.max_new_per_frame, room))]:
            rho, sigma_rho = self._depth_prior(feats, d)
            i = self.ekf.add_inverse_depth(feats.uv[d], rho, sigma_rho, cfg.sigma_px,
                                           roll=self._roll, pitch=self._pitch)
            self.landmarks[i] = Landmark(i, self.maps.current.id, feats.desc[d].copy(), k, k,
                                         feats.uv[d].copy())
            self._track_landmark[int(feats.track_id[d])] = i
            made += 1
        return made

    def _depth_prior(self, feats: FrameFeatures, d: int) -> tuple[float, float]:
        """Inverse depth prior of a new landmark from its track's first and current views
        (eq. 19 with the relative pose of the predicted motions between them), or the wide prior
        without enough parallax."""
        assert self.ekf is not None
        cfg = self.cfg
        t1, uv1 = feats.history(int(feats.track_id[d]))[0]
        if t1 not in self._cams:
            return cfg.rho_prior, cfg.sigma_rho_prior
        (R1, p1), (R2, p2) = self._cams[t1], self._cams[next(reversed(self._cams))]
        R21, t21 = R2.T @ R1, R2.T @ (p1 - p2)  # first view -> now, predicted motion only
        _, z2, parallax = epipolar_depth(np.asarray(uv1)[None], feats.uv[d][None], R21, t21,
                                         self.camera)
        z, alpha = float(z2[0]), float(parallax[0])
        if not (math.isfinite(z) and z > self.ekf.min_depth_m
                and alpha >= math.radians(cfg.min_parallax_deg)):
            self.counts["landmarks_wide_prior"] += 1
            return cfg.rho_prior, cfg.sigma_rho_prior
        # ρ ≈ α / b for a small parallax α over a baseline b: σ_ρ = ρ σ_α / α, with σ_α the
        # angle error of two independent pixel errors, √2 σ_px / f
        rho = 1.0 / z
        sigma_alpha = math.sqrt(2.0) * cfg.sigma_px / self.camera.fx
        self.counts["landmarks_epipolar_prior"] += 1
        return rho, rho * sigma_alpha / alpha + 0.05 * rho

    def _key_instant(self, t_ns: int, scene_cut: bool) -> None:
        """§4.4: n_k > Th⁻ and a scene cut, or n_k ≥ Th⁺, starts a new local map."""
        assert self.ekf is not None
        reason = self.maps.key_instant(self.ekf, scene_cut)
        if reason is None:
            return
        self.maps.start_new(self.ekf, t_ns, reason)
        self._track_landmark.clear()
        self.counts[f"submaps_{reason}"] += 1

    def _relative_velocity(self, dt: float) -> tuple[float, float, float, float] | None:
        """``(v, σ_v, ω, σ_ω)`` over the last frame interval, from the cloned pose."""
        assert self.ekf is not None
        if dt <= 0.0 or self._prev_pose is None:
            return None
        rel = self.ekf.relative_motion()
        C = rel.cov
        return (rel.distance_m / dt, math.sqrt(max(C[0, 0], 0.0)) / dt, rel.dpsi_rad / dt,
                math.sqrt(max(C[1, 1], 0.0)) / dt)

    # --- the maps, for the outputs -------------------------------------------------------
    @property
    def submaps(self) -> list[Submap]:
        return self.maps.submaps

    @property
    def closures(self) -> list[LoopClosure]:
        return self.maps.closures

    def landmark_table(self) -> list[tuple[Landmark, np.ndarray, np.ndarray]]:
        """Every landmark with its current XYZ (G) and 3×3 covariance: from the EKF when it is
        there, else from the local map that stores it."""
        out = []
        ekf = self.ekf
        if ekf is not None:
            self.maps.sync(ekf)
        stored: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for sm in self.maps.submaps:
            K = len(sm.landmark_ids)
            C = sm.landmark_cov.reshape(K, 3, K, 3) if K else None
            for n, i in enumerate(sm.landmark_ids):
                stored[int(i)] = (sm.landmarks[n], C[n, :, n, :])
        for i, L in sorted(self.landmarks.items()):
            if ekf is not None and i in ekf:
                out.append((L, ekf.landmark_xyz(i), ekf.landmark_cov(i)))
            elif i in stored:
                out.append((L, *stored[i]))
        return out

    def summary(self) -> dict[str, int]:
        """Manifest ``vslam``: frames, landmarks, local maps and loop closures."""
        return {"frames": self.counts["frames"], "landmarks": len(self.landmarks),
                "submaps": len(self.maps.submaps), "loop_closures": len(self.maps.closures)}
