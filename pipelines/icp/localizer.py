"""The ICP localization pipeline: scans and odometry in, filtered poses and diagnostics out.

One :class:`IcpLocalizer` runs the Invariant EKF and/or the Multiplicative EKF side by side on
the same inputs (Barczyk et al. 2015, §IV–V). Each depth scan is turned into sampled points with
normals once; point-to-plane ICP pre-aligned with a predicted pose gives the measured body pose
and its covariance (eq. 14 or Hessian), which both filters receive:

- ``prealign = "shared"`` (default): ICP runs once per scan, pre-aligned with the prediction of
  the first filter (the IEKF when both run), and its output — pose and covariance — is fed
  identically to every filter, as in the paper's comparison.
- ``prealign = "per_filter"``: each filter pre-aligns ICP with its own prediction (independent
  runs, as a deployed filter would be).

The pipeline is pure computation: the caller reads the log and writes the outputs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from formats.errors import ConfigError, PipelineError
from pipelines import lie
from pipelines.common.rows import Columns, RowsFactory
from pipelines.icp import inputs
from pipelines.icp.config import IcpConfig
from pipelines.icp.covariance import IcpCovariance
from pipelines.icp.filters import InvariantEKF, MultiplicativeEKF, UpdateRecord, mekf_P_from_body
from pipelines.icp.map import IcpMap
from pipelines.icp.preprocess import (
    DepthScan,
    organized_cloud,
    reference_grid,
    select_scan_points,
    surface_points,
)
from pipelines.icp.registration import ScanMeasurement, match_scan
from pipelines.lie import pose_from_xyz_rpy

FILTERS = ("iekf", "mekf")
ODOMETRY_SOURCES = ("auto", "wheel_encoders", "odom", "none")


# the optical frame (z forward, x right) at the body origin: a guess, used when nothing is known
DEFAULT_CAMERA_XYZ_RPY = (0.0, 0.0, 0.0, -np.pi / 2, 0.0, -np.pi / 2)


@dataclass(frozen=True)
class IcpRunConfig:
    """Everything ``scanloc run --pipeline icp`` uses; ``icp`` holds the core's parameters.

    Attributes:
        icp: ICP, covariance, map and process-noise parameters (:class:`IcpConfig`).
        odometry: input source: ``auto`` (wheel encoders, else Odometry twist, else none),
            ``wheel_encoders`` (counts with κ1, κ2), ``odom`` (nav_msgs/Odometry twist) or
            ``none`` (constant-velocity prediction; the manifest says so).
        use_imu_gyro: replace ω by the IMU gyro when the log has an IMU, rotated into
            ``body_frame`` by the log's TF to the IMU's frame, else by ``imu_xyz_rpy``; without
            either it is taken as aligned with the body when its gravity reading is within
            ``runner.MAX_IMU_TILT_DEG`` (30°) of its z axis, and its gyro is not used otherwise
            (a note says which; ``counts.gyro_samples_not_used``).
        imu_xyz_rpy: ``T_body_imu`` (m, rad) of an IMU whose frame the log's TF does not reach.
        prealign: ``shared`` or ``per_filter`` (see the module docstring).
        initial_sigma_rot_rad / initial_sigma_yaw_rad / initial_sigma_pos_m: initial 1σ of the
            filters (body frame) on roll/pitch, yaw and position.
        initial_yaw_error_deg / initial_position_error_m: an error deliberately added to the
            initial pose (robustness experiments); 0 by default.
        initial_pose_xyz_rpy: initial pose (m, rad) when the log has no ground truth to start from.
        camera_xyz_rpy: ``T_body_sensor`` (m, rad: roll, pitch, yaw of the optical frame) used when
            the log's TF does not link ``body_frame`` to the depth frame.
        camera_extrinsic: where ``T_body_sensor`` comes from: ``auto`` (the log's ``/tf_static``
            or ``/tf`` when they link ``body_frame`` to the scans' frame, else ``camera_xyz_rpy``
            with a note; left at its default, a guess with no lever arm, it also makes the run
            ``degraded``), ``tf`` (the log's TF; an error when it has no such transform) or
            ``config`` (``camera_xyz_rpy`` whatever the log holds).
        camera_intrinsics: ``(fx, fy, cx, cy)`` in pixels of the depth image, used instead of
            the log's ``CameraInfo`` (which may then be absent): a log recorded without its
            camera_info topic, or with an uncalibrated all-zero K. ``None``: the CameraInfo.
        body_frame: the robot body frame of the extrinsic lookup.
        aggregate_map: add scans with enough novel content to the map (``icp.novelty_*``):
            ``auto`` only when the map is built from the first scan (a prior map is trusted as
            given: a sparse prior map would make every scan look novel), ``always`` or ``never``.
        yaw_search_sigma_deg / yaw_search_step_deg: while a filter's yaw 1σ exceeds
            ``yaw_search_sigma_deg`` (e.g. a badly known initial heading), ICP is started from yaw
            hypotheses every ``yaw_search_step_deg`` within ±3σ of the prediction (about the world
            vertical) and the alignment keeping the most pairs (then the smallest residual) is the
            measurement; ``None`` turns the search off (the paper pre-aligns with the prediction
            only).
        innovation_gate: a scan measurement whose normalised innovation squared (NIS, against
            the filter's prediction) exceeds this quantile of χ² (degrees of freedom: the
            directions it constrains) is not applied to that filter (``counts.updates_gated``);
            ``None`` (default): every usable measurement is applied. A sliding ICP (a wrong
            alignment along a weak direction, claimed precise) is what it catches.
        seed: seed of the random point sampling (results are deterministic for a seed): scan
            ``i`` samples with its own generator seeded by ``(seed, i)`` (:func:`scan_seed`), so
            the result does not depend on where or in which order scans are prepared.
        scan_workers: processes that prepare scans (edge mask, normals, sampling) ahead of the
            filters, in parallel with them (``IcpRun``); 0 prepares each scan in this process
            (as does a one-core machine). The outputs are identical either way.
    """

    icp: IcpConfig = field(default_factory=IcpConfig)
    odometry: str = "auto"
    use_imu_gyro: bool = True
    imu_xyz_rpy: tuple[float, float, float, float, float, float] | None = None
    prealign: str = "shared"
    initial_sigma_rot_rad: float = 0.01
    initial_sigma_yaw_rad: float = 0.02
    initial_sigma_pos_m: float = 0.02
    initial_yaw_error_deg: float = 0.0
    initial_position_error_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_pose_xyz_rpy: tuple[float, float, float, float, float, float] = (0.0,) * 6
    camera_xyz_rpy: tuple[float, float, float, float, float, float] = DEFAULT_CAMERA_XYZ_RPY
    camera_extrinsic: str = "auto"
    camera_intrinsics: tuple[float, float, float, float] | None = None
    body_frame: str = "base_link"
    aggregate_map: str = "auto"
    yaw_search_sigma_deg: float | None = 10.0
    yaw_search_step_deg: float = 15.0
    innovation_gate: float | None = None
    seed: int = 0
    scan_workers: int = 1

    def __post_init__(self) -> None:
        from pipelines.common import checks as rules

        positive = rules.number(gt=0)
        rules.check_fields(self, {
            "icp": rules.Rule("config", cls=IcpConfig),
            "odometry": rules.choice(*ODOMETRY_SOURCES),
            "use_imu_gyro": rules.Rule("bool"),
            "imu_xyz_rpy": rules.optional(rules.vector(6)),
            "prealign": rules.choice("shared", "per_filter"),
            "initial_sigma_rot_rad": positive,
            "initial_sigma_yaw_rad": positive,
            "initial_sigma_pos_m": positive,
            "initial_yaw_error_deg": rules.number(ge=-180, le=180),
            "initial_position_error_m": rules.vector(3),
            "initial_pose_xyz_rpy": rules.vector(6),
            "camera_xyz_rpy": rules.vector(6),
            "camera_extrinsic": rules.choice("auto", "tf", "config"),
            "camera_intrinsics": rules.optional(rules.vector(4)),
            "body_frame": rules.Rule("text"),
            "aggregate_map": rules.choice("auto", "always", "never"),
            "yaw_search_sigma_deg": rules.optional(rules.number(ge=0)),
            "yaw_search_step_deg": rules.number(gt=0, le=180),
            "innovation_gate": rules.optional(rules.number(gt=0, lt=1)),
            "seed": rules.integer(ge=0, note="NumPy seeds are non-negative"),
            "scan_workers": rules.choice(0, 1),
        })
        rules.check_intrinsics("camera_intrinsics", self.camera_intrinsics)

    @classmethod
    def paper(cls) -> IcpRunConfig:
        """The paper's settings (:meth:`IcpConfig.paper`, no yaw search), everything else default."""
        return cls(icp=IcpConfig.paper(), yaw_search_sigma_deg=None)

    def P0(self) -> np.ndarray:
        """Initial body-frame covariance (rotation, position)."""
        s = [self.initial_sigma_rot_rad, self.initial_sigma_rot_rad, self.initial_sigma_yaw_rad]
        return np.diag(np.square(s + [self.initial_sigma_pos_m] * 3))


def scan_seed(seed: int, index: int, purpose: str = "sample") -> tuple[int, int, int]:
    """Seed words of scan ``index``'s generator: ``sample`` for its ICP points, ``map`` for the
    surface points it adds to a map."""
    return (int(seed), int(index), 0 if purpose == "sample" else 1)


def prepare_scan(xyz: np.ndarray | DepthScan, cfg: IcpConfig, seed_words: tuple[int, ...]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The ICP source points and normals of one organized scan (an ``(H, W, 3)`` cloud or a
    :class:`~pipelines.icp.preprocess.DepthScan`): :func:`select_scan_points` with the scan's own
    generator; a pure function, so it can run in another process."""
    rng = np.random.default_rng(seed_words)
    scan, focal = reference_grid(xyz, cfg, rng)
    return select_scan_points(organized_cloud(scan), cfg, rng, focal_px=focal)


@dataclass(frozen=True)
class ScanDiagnostics:
    """Per-scan ICP outcome (one per scan and pre-alignment).

    ``filter`` names the filter whose prediction pre-aligned the scan; ``used`` is False when
    the scan built the map (first scan) or gave too few pairs.
    """

    t_ns: int
    filter: str
    used: bool
    map_version: int
    map_points: int
    n_candidates: int
    n_kept: int
    n_rejected_distance: int
    n_rejected_normal: int
    residual_rms_m: float
    iterations: int
    eigenvalues_A: np.ndarray  # (6,) ascending, as built
    cov_body: np.ndarray  # (6, 6) ICP covariance of the body pose (rotation, translation)
    degenerate: bool
    unobservable_body: np.ndarray  # (k, 6)
    n_weak: int  # directions keeping less than half their information (unobservable included)
    T_world_body_icp: np.ndarray  # (4, 4) the measured body pose (NaN when no measurement)


DIAGNOSTIC_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "t_ns": ((), np.int64), "filter": ((), np.int8), "used": ((), np.bool_),
    "map_version": ((), np.int64), "map_points": ((), np.int64), "n_candidates": ((), np.int64),
    "n_kept": ((), np.int64), "n_rejected_distance": ((), np.int64),
    "n_rejected_normal": ((), np.int64), "residual_rms_m": ((), np.float64),
    "iterations": ((), np.int64), "eigenvalues_A": ((6,), np.float64),
    "cov_body": ((6, 6), np.float64), "degenerate": ((), np.bool_),
    "n_unobservable": ((), np.int64), "unobservable_body": ((6, 6), np.float64),
    "n_weak": ((), np.int64), "T_world_body_icp": ((4, 4), np.float64),
}


class DiagnosticsTable(Columns):
    """Per-scan :class:`ScanDiagnostics` kept column by column (compact; see ``DIAGNOSTIC_COLUMNS``).

    Columns read as arrays by attribute; ``filter`` holds an index into :data:`FILTERS`
    (:meth:`filter_names` gives the names); ``unobservable_body`` rows are NaN-padded to 6.
    """

    def __init__(self, rows: RowsFactory | None = None) -> None:
        super().__init__(DIAGNOSTIC_COLUMNS, rows)

    def append(self, d: ScanDiagnostics) -> None:
        unobs = np.full((6, 6), np.nan)
        unobs[: d.unobservable_body.shape[0]] = d.unobservable_body
        values = {k: getattr(d, k) for k in DIAGNOSTIC_COLUMNS if hasattr(d, k)}
        values.update(filter=FILTERS.index(d.filter), unobservable_body=unobs,
                      n_unobservable=d.unobservable_body.shape[0])
        self.append_row(values)

    def filter_names(self) -> list[str]:
        return [FILTERS[i] for i in self.filter]


TRACK_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "t_ns": ((), np.int64), "T": ((4, 4), np.float64), "quat_xyzw": ((4,), np.float64),
    "P_body": ((6, 6), np.float64), "update_t_ns": ((), np.int64), "K": ((6, 6), np.float64),
    "innovation": ((6,), np.float64), "correction": ((6,), np.float64), "P": ((6, 6), np.float64),
}


class FilterTrack(Columns):
    """What one filter produced: posterior poses at scan times and each update's gain.

    Arrays (``n`` poses, ``m`` updates): ``t_ns`` (n,), ``T`` (n, 4, 4), ``quat_xyzw`` (n, 4)
    (of ``T``'s rotation, kept so a trajectory is a view of the store), ``P_body`` (n, 6, 6);
    ``update_t_ns`` (m,), ``K`` (m, 6, 6), ``innovation`` (m, 6), ``correction`` (m, 6),
    ``P`` (m, 6, 6) in the filter's own convention.
    """

    def __init__(self, name: str, rows: RowsFactory | None = None) -> None:
        super().__init__(TRACK_COLUMNS, rows)
        self.name = name

    def record(self, t_ns: int, T: np.ndarray, P_body: np.ndarray) -> None:
        self.append_row({"t_ns": t_ns, "T": T, "quat_xyzw": lie.matrix_to_quat(T[:3, :3]),
                         "P_body": P_body})

    def record_update(self, t_ns: int, rec: UpdateRecord) -> None:
        self.append_row({"update_t_ns": t_ns, "K": rec.K, "innovation": rec.innovation,
                         "correction": rec.correction, "P": rec.P})


class IcpLocalizer:
    """Stream odometry and scans through ICP and the filters.

    Args:
        cfg: the run configuration.
        T_world_body0: ``(4, 4)`` initial pose (before ``cfg``'s deliberate initial errors).
        t0_ns: time of the initial pose.
        T_body_sensor: ``(4, 4)`` depth-camera extrinsic.
        prior_map: the map, or ``None`` to build it from the first scan at the initial pose.
        filters: names among ``("iekf", "mekf")``.
        have_odometry: False when the log has no odometry: constant-velocity prediction.
        rows: where per-scan results are kept (default in memory; a caller may spool them).
    """

    def __init__(self, cfg: IcpRunConfig, *, T_world_body0: np.ndarray, t0_ns: int,
                 T_body_sensor: np.ndarray, prior_map: IcpMap | None,
                 filters: Sequence[str] = FILTERS, have_odometry: bool = True,
                 rows: RowsFactory | None = None) -> None:
        unknown = [f for f in filters if f not in FILTERS]
        if unknown or not filters:
            raise ConfigError(f"filters: expected some of {list(FILTERS)}, got {list(filters)}")
        self.cfg = cfg
        self.T_body_sensor = np.asarray(T_body_sensor, dtype=np.float64)
        self.map = prior_map
        self.aggregate = cfg.aggregate_map == "always" or (cfg.aggregate_map == "auto" and prior_map is None)
        self.have_odometry = have_odometry
        T0 = np.array(T_world_body0, dtype=np.float64)
        err = pose_from_xyz_rpy((*cfg.initial_position_error_m, 0.0, 0.0,
                                 np.deg2rad(cfg.initial_yaw_error_deg)))
        T0 = T0 @ err  # the deliberate error is a body-frame perturbation of the initial pose
        P0 = cfg.P0()
        c = cfg.icp
        self.Q_wheels = inputs.wheel_noise_psd(c.sigma_mu_x_mps, c.sigma_omega_z_radps,
                                               c.off_axis_ratio, c.odometry_rate_hz)
        self.filters: dict[str, InvariantEKF | MultiplicativeEKF] = {}
        for name in filters:
            if name == "iekf":
                self.filters[name] = InvariantEKF(T0[:3, :3].copy(), T0[:3, 3].copy(), P0.copy(),
                                                  self.Q_wheels, transition=c.transition,
                                                  keep_history=False)
            else:
                self.filters[name] = MultiplicativeEKF(
                    T0[:3, :3].copy(), T0[:3, 3].copy(), mekf_P_from_body(P0, T0[:3, :3]),
                    self.Q_wheels, transition=c.transition, keep_history=False)
        self.tracks = {name: FilterTrack(name, rows) for name in filters}
        self.diagnostics = DiagnosticsTable(rows)
        self.t_ns = int(t0_ns)
        zero = np.zeros(3)
        # held body twist (ω, µ) and its noise density, per filter (constant velocity differs)
        self._held = {name: (zero, zero, self._cv_psd() if not have_odometry else self.Q_wheels)
                      for name in filters}
        self._last_counts: tuple[int, np.ndarray] | None = None
        self._gyro: np.ndarray | None = None
        self._last_post: dict[str, tuple[int, np.ndarray]] = {}
        self._primary_noise: IcpCovariance | None = None  # the primary filter's last measurement
        self.counts = {"scans": 0, "scans_used": 0, "scans_degenerate": 0, "scans_too_few_pairs": 0,
                       "map_versions": 0 if prior_map is None else 1, "odometry_steps": 0,
                       "updates_gated": 0, "gyro_samples_not_used": 0,
                       "gyro_samples_zero": 0}

    # --- time propagation -----------------------------------------------------------------
    def _cv_psd(self, dt_s: float = 0.1) -> np.ndarray:
        c = self.cfg.icp
        return inputs.constant_velocity_psd(c.cv_sigma_omega_radps, c.cv_sigma_mu_mps, dt_s)

    def _advance(self, t_ns: int, twist: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None) -> None:
        """Predict every filter from the current time to ``t_ns`` (with ``twist`` or the held one)."""
        dt = (t_ns - self.t_ns) * 1e-9
        if dt < 0:
            raise PipelineError(f"icp: time went backwards ({self.t_ns} -> {t_ns} ns)")
        if dt > 0:
            for name, f in self.filters.items():
                omega, mu, Q = (twist or self._held)[name]
                if self._gyro is not None and self.cfg.use_imu_gyro:
                    omega = self._gyro
                f.predict(omega, mu, dt, Q)
        self.t_ns = t_ns

    def _hold_all(self, omega: np.ndarray, mu: np.ndarray, Q: np.ndarray) -> dict[str, tuple]:
        held = {name: (omega, mu, Q) for name in self.filters}
        self._held = held
        return held

    def on_odometry(self, t_ns: int, omega: np.ndarray, mu: np.ndarray,
                    interval: bool = False) -> None:
        """A measured body twist at ``t_ns`` (nav_msgs/Odometry): held until the next input;
        ``interval``: the mean over the interval just ended (a twist from two poses,
        ``pipelines.common.odometry``), which drives it as wheel counts do."""
        omega, mu = np.asarray(omega, float), np.asarray(mu, float)
        if interval:  # the interval just ended, then held on
            self._advance(t_ns, self._hold_all(omega, mu, self.Q_wheels))
        else:  # the previous twist up to now, then this one
            self._advance(t_ns)
            self._hold_all(omega, mu, self.Q_wheels)
        self.counts["odometry_steps"] += 1

    def on_wheel_counts(self, t_ns: int, left_counts: float, right_counts: float) -> None:
        """Cumulative encoder counts at ``t_ns``: the increment drives the interval just ended."""
        counts = np.array([left_counts, right_counts], dtype=np.float64)
        if self._last_counts is None or t_ns <= self._last_counts[0]:
            self._advance(max(t_ns, self.t_ns))
            self._last_counts = (t_ns, counts)
            return
        t_prev, prev = self._last_counts
        c = self.cfg.icp
        omega, mu = inputs.from_wheel_counts(counts[0] - prev[0], counts[1] - prev[1],
                                             (t_ns - t_prev) * 1e-9, c.kappa1_counts_per_m,
                                             c.kappa2_track_m)
        # the increment describes [t_prev, t]; the part after the last event uses it too
        self._advance(t_ns, self._hold_all(omega, mu, self.Q_wheels))
        self._last_counts = (t_ns, counts)
        self.counts["odometry_steps"] += 1

    def on_gyro(self, t_ns: int, omega: np.ndarray) -> None:
        """An IMU angular rate (body frame) replacing ω from then on (``use_imu_gyro``)."""
        if self.cfg.use_imu_gyro:
            self._advance(t_ns)
            self._gyro = np.asarray(omega, dtype=np.float64)

    # --- scans ----------------------------------------------------------------------------
    def on_scan(self, t_ns: int, xyz: np.ndarray | DepthScan,
                prepared: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """An organized depth cloud ``(H, W, 3)`` in the sensor frame (NaN where no depth), or a
        :class:`~pipelines.icp.preprocess.DepthScan` that back-projects to one.

        ``prepared``: its :func:`prepare_scan` with :func:`scan_seed` of this scan's index (the
        number of scans before it), if the caller computed it already.
        """
        self._advance(t_ns)
        index = self.counts["scans"]
        self.counts["scans"] += 1
        if self.map is None:
            self._build_map(xyz, index)
            for name in self.filters:
                self._record(name, t_ns)
            self.diagnostics.append(self._map_diag(t_ns, xyz))
            return
        if prepared is None:
            prepared = prepare_scan(xyz, self.cfg.icp, scan_seed(self.cfg.seed, index))
        points, normals = prepared
        names = list(self.filters)
        shared: ScanMeasurement | None = None
        used_any = degenerate_any = False
        for name in names:
            f = self.filters[name]
            if self.cfg.prealign == "shared":
                if shared is None:
                    shared = self._match(names[0], points, normals, t_ns)
                meas = shared
            else:
                meas = self._match(name, points, normals, t_ns)
            degenerate_any |= bool(meas.noise.degenerate)
            if meas.usable:
                used_any = True
                info_form = meas.noise.degenerate or meas.noise.downweighted  # eq. 14 / Hessian, weighted
                noise = {"info_nu": meas.noise.info} if info_form else {"R_nu": meas.noise.cov}
                if self._gated(f, meas, noise):
                    self.counts["updates_gated"] += 1
                else:
                    rec = f.update(meas.R_y, meas.p_y, **noise)
                    self.tracks[name].record_update(t_ns, rec)
            self._record(name, t_ns)
        self.counts["scans_degenerate"] += int(degenerate_any)  # per scan, not per pre-alignment
        if used_any:
            self.counts["scans_used"] += 1
            if self.aggregate:
                self._maybe_aggregate(xyz, points, index)
        else:
            self.counts["scans_too_few_pairs"] += 1

    def _gated(self, f: InvariantEKF | MultiplicativeEKF, meas: ScanMeasurement,
               noise: dict[str, np.ndarray]) -> bool:
        """True when ``innovation_gate`` is set and the measurement's NIS is beyond it."""
        gate = self.cfg.innovation_gate
        if gate is None:
            return False
        from scipy.stats import chi2  # 0.8 s to import: only runs that gate pay it

        nis, dof = f.nis(meas.R_y, meas.p_y, **noise)
        return dof > 0 and nis > float(chi2.ppf(gate, dof))

    def _match(self, name: str, points: np.ndarray, normals: np.ndarray, t_ns: int) -> ScanMeasurement:
        f = self.filters[name]
        assert self.map is not None
        meas = min((match_scan(points, normals, self.map, T0, self.T_body_sensor, self.cfg.icp)
                    for T0 in self._yaw_hypotheses(f)),
                   key=lambda m: (-m.icp.n_kept, np.nan_to_num(m.icp.residual_rms_m, nan=np.inf)))
        icp = meas.icp
        if self.map.origin is not None:  # a map built from scans: its own error enters the measurement
            T_ws = icp.T_target_source
            placed = self.map.placement_covariance(points @ T_ws[:3, :3].T + T_ws[:3, 3],
                                                   lie.pose(meas.R_y, meas.p_y))
            if placed is not None:
                meas = dataclasses.replace(meas, noise=meas.noise.with_added(placed))
        if name == next(iter(self.filters)):
            self._primary_noise = meas.noise
        self.diagnostics.append(ScanDiagnostics(
            t_ns=t_ns, filter=name, used=meas.usable, map_version=self.map.version,
            map_points=len(self.map), n_candidates=int(points.shape[0]), n_kept=icp.n_kept,
            n_rejected_distance=icp.n_rejected_distance, n_rejected_normal=icp.n_rejected_normal,
            residual_rms_m=icp.residual_rms_m, iterations=icp.iterations,
            eigenvalues_A=icp.eigenvalues.copy(), cov_body=meas.noise.cov.copy(),
            degenerate=bool(meas.noise.degenerate), unobservable_body=meas.noise.unobservable.copy(),
            n_weak=int(meas.noise.n_weak),
            T_world_body_icp=lie.pose(meas.R_y, meas.p_y)))
        return meas

    def _yaw_hypotheses(self, f: InvariantEKF | MultiplicativeEKF) -> list[np.ndarray]:
        """Pre-alignments for ICP: the prediction, plus yaw-rotated copies while yaw is uncertain."""
        T = f.T
        sigma_deg = self.cfg.yaw_search_sigma_deg
        sigma_yaw = float(np.sqrt(max(f.P_body()[2, 2], 0.0)))
        if sigma_deg is None or sigma_yaw <= np.deg2rad(sigma_deg):
            return [T]
        span = min(np.pi, 3.0 * sigma_yaw)
        step = np.deg2rad(self.cfg.yaw_search_step_deg)
        n = int(np.floor(span / step))
        out = []
        for k in [0, *[s * i for i in range(1, n + 1) for s in (1, -1)]]:
            Tk = T.copy()
            Tk[:3, :3] = lie.so3_exp(np.array([0.0, 0.0, k * step])) @ T[:3, :3]  # about the world vertical
            out.append(Tk)
        return out

    def _record(self, name: str, t_ns: int) -> None:
        f = self.filters[name]
        T = f.T
        self.tracks[name].record(t_ns, T, f.P_body())
        if not self.have_odometry:  # constant velocity: hold the twist between the last two posteriors
            if name in self._last_post and t_ns > self._last_post[name][0]:
                t_prev, T_prev = self._last_post[name]
                dt = (t_ns - t_prev) * 1e-9
                omega, mu = inputs.constant_velocity(T_prev, T, dt)
                self._held[name] = (omega, mu, self._cv_psd(dt))
            self._last_post[name] = (t_ns, T.copy())

    def _primary_T_world_sensor(self) -> np.ndarray:
        return next(iter(self.filters.values())).T @ self.T_body_sensor

    def _surface_world(self, xyz: np.ndarray | DepthScan, index: int
                       ) -> tuple[np.ndarray, np.ndarray, float]:
        """The scan's surface points and normals in the world, and their mean variance along
        the normal from the depth noise (``(c ρ n·a)²``, as the ``"sensor"`` covariance)."""
        rng = np.random.default_rng(scan_seed(self.cfg.seed, index, "map"))
        scan, focal = reference_grid(xyz, self.cfg.icp, rng)
        pts, nrm = surface_points(organized_cloud(scan), self.cfg.icp, rng, focal_px=focal)
        rho2 = np.einsum("ij,ij->i", pts, pts)
        noise = float(np.mean(rho2 * np.einsum("ij,ij->i", nrm, pts) ** 2)) if pts.shape[0] else 0.0
        T = self._primary_T_world_sensor()
        return (pts @ T[:3, :3].T + T[:3, 3], nrm @ T[:3, :3].T,
                self.cfg.icp.depth_noise_per_m**2 * noise)

    def _build_map(self, xyz: np.ndarray | DepthScan, index: int) -> None:
        pts, nrm, noise = self._surface_world(xyz, index)
        if pts.shape[0] < self.cfg.icp.min_pairs:
            raise PipelineError(
                f"icp: the first scan has only {pts.shape[0]} usable points; cannot build a map from it")
        self.map = IcpMap.from_points(pts, nrm, self.cfg.icp.map_voxel_m, self._placement(), noise)
        self.counts["map_versions"] += 1

    def _placement(self) -> tuple[np.ndarray, np.ndarray]:
        """Where scan points added to the map now are placed and how well (``IcpMap.placement``):
        the primary filter's pose, with the first scan its (initial) covariance and later the
        covariance of the scan's own registration, the map error it inherited included. A chain
        of scan-to-map registrations accumulates its errors as odometry does; the filter's own
        covariance would not do: once it has matched the map it built many times over as if
        each match were independent, it is as over-confident as the map is wrong."""
        f = next(iter(self.filters.values()))
        P = f.P_body() if self._primary_noise is None else self._primary_noise.cov
        return f.T.copy(), P.copy()

    def _maybe_aggregate(self, xyz: np.ndarray | DepthScan, sampled_sensor: np.ndarray,
                         index: int) -> None:
        assert self.map is not None
        c = self.cfg.icp
        T = self._primary_T_world_sensor()
        sampled_world = sampled_sensor @ T[:3, :3].T + T[:3, 3]
        if sampled_world.shape[0] == 0:
            return
        novel = self.map.novel_mask(sampled_world, c.novelty_distance_m, c.kdtree_workers)
        if novel.mean() <= c.novelty_fraction:
            return  # cheap test on the sampled points first; the full scan only when it passes
        pts, nrm, noise = self._surface_world(xyz, index)
        new = self.map.aggregated(pts, nrm, novelty_distance_m=c.novelty_distance_m,
                                  novelty_fraction=c.novelty_fraction, voxel_m=c.map_voxel_m,
                                  workers=c.kdtree_workers, placement=self._placement(),
                                  point_noise_m2=noise)
        if new is not self.map:
            self.map = new
            self.counts["map_versions"] += 1

    def _map_diag(self, t_ns: int, xyz: np.ndarray | DepthScan) -> ScanDiagnostics:
        assert self.map is not None
        nan6 = np.full(6, np.nan)
        return ScanDiagnostics(
            t_ns=t_ns, filter=next(iter(self.filters)), used=False, map_version=self.map.version,
            map_points=len(self.map), n_candidates=0, n_kept=0, n_rejected_distance=0,
            n_rejected_normal=0, residual_rms_m=float("nan"), iterations=0, eigenvalues_A=nan6,
            cov_body=np.full((6, 6), np.nan), degenerate=False, unobservable_body=np.zeros((0, 6)),
            n_weak=0,
            T_world_body_icp=np.full((4, 4), np.nan))
