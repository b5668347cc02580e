"""The line tracker: per-range-sample EKF extraction and tracking of polar line segments
(Pears 2000), scan by scan.

:class:`LineTracker` holds the features; :meth:`LineTracker.step` runs one scan through the
compiled per-sample kernel (:mod:`pipelines.lines.kernel`) and then does the scan-level track
management (deletes by variance, range and length; tentative → confirmed) and returns a
:class:`ScanReport`.

Conventions (see ``docs/lines.md``):

- Frame: ROS ``base_link`` (x forward, y left); a feature is (ρ, φ), p · (cos φ, sin φ) = ρ,
  ρ ≥ 0, φ in (−π, π]. After :meth:`LineTracker.step` every feature is expressed in
  ``base_link`` at the time of the scan's **last** sample.
- Time: ``ScanSamples.dt_s[k]`` is the time from sample k − 1 to sample k; ``dt_s[0]`` is the
  time from the tracker's current time (the previous scan's last sample, or where
  :meth:`LineTracker.predict` left it) to sample 0, over which the scan's V_R, θ̇_R are applied.
- Bounding rays: each feature has a start ray and an end ray, infinite lines (ρ_b, φ_b) in the
  same convention, each with a 2×2 covariance; the start is the end point the sweep reaches
  first (increasing α = θ_h + θ_p for an ordinary scan). End points are the intersections of the
  feature line with its rays (eq. 40).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from formats.errors import PipelineError
from pipelines.lines import endtest
from pipelines.lines import kernel as K
from pipelines.lines.config import LinesConfig

OPS = ("add", "delete", "grow", "erode", "split", "merge")
STATES = ("tentative", "confirmed", "deleted")
COUNT_NAMES = ("samples_total", "samples_invalid", "samples_matched", "samples_unmatched",
               "bootstrap_used", "gate_rejected_samples", "gate_rejected_pairs",
               "bootstrap_rejected", "no_free_slot", "grow_rejected")


@dataclass(frozen=True)
class SensorGeometry:
    """Where the range measurements come from, in ``base_link`` terms (Pears 2000, eq. 15–19).

    The head (the scanning assembly) turns by θ_h about a vertical axis at (l, e) in
    ``base_link``; the projection centre O_p (where beams leave, the ``laser`` frame origin) sees
    that axis at polar position (r₀, φ₀) in the head frame, so
    O_p = (l, e) − r₀ (cos(θ_h + φ₀), sin(θ_h + φ₀)). The paper's sensor sits on the vehicle axis
    (e = 0) and its φ₀ is this φ₀ + 90° (its (x, z) frame, :meth:`from_paper`).

    A fixed 2-D scanner (SICK, Hokuyo) mounted at (x, y) with yaw ψ is
    ``from_planar_mount((x, y), (0, 0))`` with θ_h = ψ for every sample.

    Attributes:
        l_m: l, the head axis ahead of ``base_link`` (m).
        r0_m: r₀, distance from O_p to the head axis (m).
        phi0_rad: φ₀, direction from O_p to the head axis in the head frame (rad, from the
            head's x axis, counter-clockwise).
        e_m: e, the head axis to the left of ``base_link`` (m; not in the paper, where it is 0).
    """

    l_m: float = 0.0
    r0_m: float = 0.0
    phi0_rad: float = 0.0
    e_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("l_m", "r0_m", "phi0_rad", "e_m"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise PipelineError(f"SensorGeometry {name}: must be finite, got {value!r}")
        if self.r0_m < 0:
            raise PipelineError(f"SensorGeometry r0_m: must be >= 0, got {self.r0_m!r}")

    @classmethod
    def from_planar_mount(cls, head_xy_m: tuple[float, float],
                          laser_in_head_xy_m: tuple[float, float] = (0.0, 0.0)) -> SensorGeometry:
        """From TF: the head rotation axis at ``head_xy_m`` in ``base_link`` (``base_link →
        sensor_mount``) and O_p at ``laser_in_head_xy_m`` in the head frame (``sensor_head →
        laser``); the head angle θ_h is the head joint (plus the mount's yaw, if any)."""
        dx, dy = (float(v) for v in laser_in_head_xy_m)
        r0 = math.hypot(dx, dy)
        phi0 = math.atan2(-dy, -dx) if r0 > 0.0 else 0.0
        return cls(float(head_xy_m[0]), r0, phi0, float(head_xy_m[1]))

    @classmethod
    def from_paper(cls, l_m: float, r0_m: float, phi0_paper_rad: float) -> SensorGeometry:
        """From the paper's offsets (its (x right, z forward) plane, e.g.
        ``SensorMount.paper_offsets()`` of the simulator): φ₀ = φ₀_paper − 90°."""
        return cls(l_m, r0_m, phi0_paper_rad - 0.5 * math.pi, 0.0)

    def projection_centre(self, theta_h: float | np.ndarray) -> np.ndarray:
        """O_p in ``base_link`` ``(..., 2)`` at head angle(s) θ_h."""
        beta = np.asarray(theta_h, dtype=float) + self.phi0_rad
        return np.stack([self.l_m - self.r0_m * np.cos(beta),
                         self.e_m - self.r0_m * np.sin(beta)], axis=-1)

    def as_array(self) -> np.ndarray:
        return np.array([self.l_m, self.e_m, self.r0_m, self.phi0_rad])


def _vec(name: str, value: object, n: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0 and n is not None:
        arr = np.full(n, float(arr))
    arr = np.ascontiguousarray(arr)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        raise PipelineError(f"ScanSamples {name}: expected shape ({n if n is not None else 'N'},), "
                            f"got {arr.shape}")
    return arr


@dataclass(frozen=True)
class ScanSamples:
    """One scan's samples, in the order they were taken.

    Attributes:
        dt_s: ``(N,)`` time from the previous sample (``dt_s[0]``: from the tracker's current
            time, usually the previous scan's last sample; 0 if :meth:`LineTracker.predict`
            already moved the features to sample 0). Must be finite and >= 0.
        theta_p: ``(N,)`` projection (beam) angles θ_p in the ``laser`` frame, rad.
        theta_h: ``(N,)`` head angle θ_h per sample, rad (a scalar is broadcast: a fixed
            scanner's constant mount yaw).
        ranges: ``(N,)`` measured ranges, m; NaN / ±inf (REP 117) and values outside
            [``range_min_m``, ``range_max_m``] are skipped and counted.
        v_mps: V_R, forward speed: over the scan (a scalar: constant, the paper's
            assumption), or ``(N,)`` the mean over each sample's ``dt_s`` interval (what the
            runner gives: the odometry is not constant over a scan, and a scan-mean twist is
            wrong at every sample between the scan's ends where the twist changes).
        omega_radps: θ̇_R, yaw rate, the same way.
        q_v_extra, q_omega_extra: added to N_V², N_θ̇² (the densities of
            ``LinesConfig``) over this scan: what the odometry itself leaves open about this
            scan's motion (the runner: the interpolation between odometry samples,
            :meth:`~pipelines.lines.motion.TwistHistory.interpolation_var` / the scan's span).
        sigma_r: ``(N,)`` range σ per sample, m, or ``None``: the config's model
            (``LinesConfig.range_sigma``) from ``intensities`` / the range.
        intensities: ``(N,)`` detector intensities or ``None``.
        range_min_m, range_max_m: the valid span (LaserScan ``range_min`` / ``range_max``).
    """

    dt_s: np.ndarray
    theta_p: np.ndarray
    theta_h: np.ndarray
    ranges: np.ndarray
    v_mps: float | np.ndarray = 0.0
    omega_radps: float | np.ndarray = 0.0
    sigma_r: np.ndarray | None = None
    intensities: np.ndarray | None = None
    range_min_m: float = 0.0
    range_max_m: float = math.inf
    q_v_extra: float = 0.0
    q_omega_extra: float = 0.0

    def __post_init__(self) -> None:
        ranges = _vec("ranges", self.ranges, None)
        n = ranges.shape[0]
        object.__setattr__(self, "ranges", ranges)
        for name in ("dt_s", "theta_p", "theta_h"):
            object.__setattr__(self, name, _vec(name, getattr(self, name), n))
        for name in ("v_mps", "omega_radps"):
            if np.ndim(getattr(self, name)):
                object.__setattr__(self, name, _vec(name, getattr(self, name), n))
        for name in ("sigma_r", "intensities"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _vec(name, getattr(self, name), n))
        if not (np.all(np.isfinite(self.dt_s)) and np.all(self.dt_s >= 0)):
            raise PipelineError("ScanSamples dt_s: every value must be finite and >= 0")
        if not (np.all(np.isfinite(self.theta_p)) and np.all(np.isfinite(self.theta_h))):
            raise PipelineError("ScanSamples theta_p / theta_h: every angle must be finite")
        for name in ("v_mps", "omega_radps"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise PipelineError(f"ScanSamples {name}: must be finite, got {getattr(self, name)!r}")
        for name in ("q_v_extra", "q_omega_extra"):
            q = getattr(self, name)
            if not (math.isfinite(q) and q >= 0.0):
                raise PipelineError(f"ScanSamples {name}: must be finite and >= 0, got {q!r}")
        if not self.range_min_m <= self.range_max_m:
            raise PipelineError(f"ScanSamples range_min_m {self.range_min_m!r} > range_max_m "
                                f"{self.range_max_m!r}")

    @classmethod
    def from_scan(cls, angle_min: float, angle_increment: float, time_increment: float,
                  ranges: np.ndarray, theta_h: float | np.ndarray = 0.0, v_mps: float = 0.0,
                  omega_radps: float = 0.0, dt0_s: float = 0.0, **kw: object) -> ScanSamples:
        """From LaserScan fields: θ_p = angle_min + k · angle_increment, dt = time_increment
        (``dt0_s`` before sample 0); ``kw``: ``sigma_r``, ``intensities``, ``range_min_m``,
        ``range_max_m``."""
        r = np.asarray(ranges, dtype=np.float64)
        n = r.shape[0]
        dt = np.full(n, float(time_increment))
        if n:
            dt[0] = dt0_s
        return cls(dt, angle_min + angle_increment * np.arange(n), theta_h, r, v_mps,
                   omega_radps, **kw)  # type: ignore[arg-type]


@dataclass(frozen=True)
class TrackEvent:
    """One track operation. ``feature_ids``: add/delete/grow/erode ``(id,)``; split
    ``(parent, child)`` (the parent keeps the part before the failure); merge
    ``(survivor, absorbed)``. ``sample_index``: the sample where it happened (−1: at the end
    of the scan, the scan-level deletes)."""

    op: str
    scan_index: int
    sample_index: int
    stamp_s: float
    feature_ids: tuple[int, ...]
    reason: str


@dataclass(frozen=True)
class ScanRecord:
    """Per-sample gates and matches of one scan (``step(..., record=True)``), all ``(N,)``.

    ``r_hat`` and ``S``: predicted mean range and innovation variance of the matched feature
    (of the nearest candidate by NIS when none matched; NaN without a candidate), with the
    span's cut where it reaches (``LinesConfig.span_truncation``); the gate is r̂ ± g √S.
    ``feature_id``: matched feature (−1 none); ``nis``: ν² / S of that candidate;
    ``sigma_r``: the range σ used (at the matched, else nearest, candidate's predicted range;
    without a candidate at the measured range; near an end of the span the pseudo-measurement's
    σ_r / √g, ``kernel.span_truncation``); ``valid``: the sample was usable.
    """

    r_hat: np.ndarray
    S: np.ndarray
    feature_id: np.ndarray
    nis: np.ndarray
    sigma_r: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class ScanReport:
    """The features after one scan (``base_link`` at the scan's last sample), one row each.

    A feature removed during this scan (deleted, eroded away or merged into another) appears
    once with state ``deleted`` and its last estimate.

    Attributes:
        scan_index, stamp_s: as given to :meth:`LineTracker.step` (``stamp_s``: sample 0).
        feature_stamp_s: the time the features refer to (the last sample).
        feature_id: ``(K,)`` int64; state: ``(K,)`` 'tentative' | 'confirmed' | 'deleted'.
        rho, phi: ``(K,)`` the line; cov: ``(K, 2, 2)`` its covariance (ρ, φ).
        ray_rho, ray_phi: ``(K, 2)`` the [start, end] bounding rays as polar lines;
            ray_cov: ``(K, 2, 2, 2)`` their covariances (zero when just set by a measurement).
        endpoints: ``(K, 2, 2)`` [feature, start/end, xy] (eq. 40), NaN if a ray is parallel.
        length_m: ``(K,)``; age_scans: ``(K,)`` scans the feature has existed in (1: new).
        n_matched: ``(K,)`` samples matched this scan (a new feature's n bootstrap samples
            included); n_updates: ``(K,)`` over its life.
        events: the scan's track operations in order.
        counts: samples_total, samples_invalid, samples_matched, samples_unmatched,
            bootstrap_used, gate_rejected_samples (valid samples with candidates, none in
            the gate), gate_rejected_pairs, bootstrap_rejected (windows failing the χ² test),
            no_free_slot (always 0 unless a bug), grow_rejected (samples past an end point
            that passed the gate but failed the growth test: unmatched).
        nis: ``(M,)`` ν²/S of every matched sample, in order (for χ²(1) consistency).
        record: per-sample gates and matches when asked for, else ``None``.
    """

    scan_index: int
    stamp_s: float
    feature_stamp_s: float
    feature_id: np.ndarray
    state: np.ndarray
    rho: np.ndarray
    phi: np.ndarray
    cov: np.ndarray
    ray_rho: np.ndarray
    ray_phi: np.ndarray
    ray_cov: np.ndarray
    endpoints: np.ndarray
    length_m: np.ndarray
    age_scans: np.ndarray
    n_matched: np.ndarray
    n_updates: np.ndarray
    events: list[TrackEvent] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    nis: np.ndarray = field(default_factory=lambda: np.zeros(0))
    record: ScanRecord | None = None

    def live(self) -> np.ndarray:
        """Boolean mask of the rows still tracked (not 'deleted')."""
        return self.state != "deleted"


def endpoints_of(rho: np.ndarray, phi: np.ndarray, ray_rho: np.ndarray,
                 ray_phi: np.ndarray) -> np.ndarray:
    """``(K, 2, 2)`` intersections of each feature line with its two rays (eq. 40)."""
    rho = np.asarray(rho)[:, None]
    phi = np.asarray(phi)[:, None]
    det = np.sin(ray_phi - phi)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (rho * np.sin(ray_phi) - ray_rho * np.sin(phi)) / det
        y = (ray_rho * np.cos(phi) - rho * np.cos(ray_phi)) / det
    out = np.stack([x, y], axis=-1)
    out[np.abs(det) < 1e-12] = np.nan
    return out


class LineTracker:
    """Extracts and tracks line segments, one EKF cycle per range sample (Pears 2000).

    Args:
        config: thresholds and noise models.
        geometry: the sensor's offsets on the vehicle.
    """

    def __init__(self, config: LinesConfig | None = None,
                 geometry: SensorGeometry | None = None) -> None:
        self.config = config if config is not None else LinesConfig()
        self.geometry = geometry if geometry is not None else SensorGeometry()
        self._next_id = np.zeros(1, dtype=np.int64)
        self._alloc(16)
        cfg = self.config
        self._chi2_tab = np.array([cfg.bootstrap_chi2_max(m)
                                   for m in range(cfg.bootstrap_max_samples + 1)])
        self._grow_chi2 = cfg.grow_test_chi2_max  # χ² quantiles: once, not per scan
        self._end_chi2 = cfg.end_test_chi2_max

    # --- storage ------------------------------------------------------------------------------
    def _alloc(self, cap: int) -> None:
        self.alive = np.zeros(cap, dtype=np.int8)
        self.fid = np.full(cap, -1, dtype=np.int64)
        self.X = np.zeros((cap, 2))
        self.P = np.zeros((cap, 2, 2))
        self.RAY = np.zeros((cap, 2, 2))
        self.RP = np.zeros((cap, 2, 2, 2))
        self.nupd = np.zeros(cap, dtype=np.int64)
        self.age = np.zeros(cap, dtype=np.int64)

    def _compact(self, need_free: int) -> None:
        """Live features to the front, with at least ``need_free`` free slots after them."""
        keep = np.flatnonzero(self.alive == 1)
        cap = max(len(self.alive), len(keep) + need_free)
        old = (self.fid, self.X, self.P, self.RAY, self.RP, self.nupd, self.age)
        self._alloc(cap)
        n = len(keep)
        self.alive[:n] = 1
        for dst, src in zip((self.fid, self.X, self.P, self.RAY, self.RP, self.nupd, self.age), old):
            dst[:n] = src[keep]

    @property
    def n_features(self) -> int:
        return int(np.count_nonzero(self.alive == 1))

    def _qs(self) -> tuple[float, float]:
        c = self.config
        return c.v_noise_density_mps_sqrthz ** 2, c.omega_noise_density_radps_sqrthz ** 2

    # --- public API ---------------------------------------------------------------------------
    def predict(self, dt_s: float, v_mps: float, omega_radps: float) -> None:
        """Move every feature and its rays by the vehicle motion over ``dt_s`` (eq. 2–12)."""
        if not (math.isfinite(dt_s) and dt_s >= 0 and math.isfinite(v_mps)
                and math.isfinite(omega_radps)):
            raise PipelineError(f"LineTracker.predict: need finite dt_s >= 0, v, omega; got "
                                f"{dt_s!r}, {v_mps!r}, {omega_radps!r}")
        if dt_s == 0.0:
            return
        qv, qw = self._qs()
        K.predict_all(self.alive, self.X, self.P, self.RAY, self.RP, float(v_mps),
                      float(omega_radps), float(dt_s), qv, qw)

    def range_sigma_model(self, scan: ScanSamples) -> np.ndarray:
        """``(N, 3)`` per sample (c₀, c₁, c₂) of its range σ as a function of the range,
        σ(r) = max(c₀ + c₁ r + c₂ r², ``sigma_min_m``): the scan's own σ_r (c₀ = σ_r), else the
        config's model (Appendix B, eq. 26): ``"intensity"`` c₂ = k / I (÷ |cos θ_p| for a
        depth-axis calibration), ``"fixed"`` c₀ = ``sigma_fixed_m``, ``"quadratic"``
        (a, b, c). NaN where the model gives no σ (the sample is then invalid).

        The kernel evaluates it at the **predicted** range r̂ of each candidate feature, not at
        the measured range: a σ computed from the measured range is correlated with that
        sample's own noise (a sample that reads long gets less weight), which biases every
        update by the same −4 σ_r² / r (for σ ∝ r²) however many samples are averaged, while
        the covariance shrinks as 1/N (docs/lines.md, "Range variance").
        """
        cfg = self.config
        r = scan.ranges
        n = r.shape[0]
        coef = np.zeros((n, 3))
        if scan.sigma_r is not None:
            coef[:, 0] = scan.sigma_r
            return coef
        model = cfg.range_sigma
        use_fallback = np.ones(n, dtype=bool)
        if model in ("intensity", "auto"):  # "auto" is the runner's to resolve: intensity here
            if scan.intensities is not None:
                inten = scan.intensities
                with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                    ok = np.isfinite(inten) & (inten > 0)
                    c2 = cfg.intensity_gain_m / np.where(ok, inten, 1.0)
                    if cfg.intensity_sigma_axis == "depth":
                        c2 = c2 / np.abs(np.cos(scan.theta_p))  # eq. 26
                coef[:, 2] = np.where(ok, c2, np.nan)
                use_fallback = ~ok
            model = cfg.range_sigma_fallback
        if model == "fixed":
            fb = (cfg.sigma_fixed_m, 0.0, 0.0)
        else:
            fb = cfg.sigma_quadratic
        coef[use_fallback] = fb
        return coef

    def range_sigma(self, scan: ScanSamples, at_range_m: np.ndarray | None = None) -> np.ndarray:
        """σ_r per sample (Appendix B, eq. 26; :meth:`range_sigma_model`) at ``at_range_m``
        (default: the measured ranges)."""
        coef = self.range_sigma_model(scan)
        r = np.abs(scan.ranges if at_range_m is None else np.asarray(at_range_m, dtype=float))
        with np.errstate(invalid="ignore", over="ignore"):
            sig = (coef[:, 0] + np.where(coef[:, 1] != 0.0, coef[:, 1] * r, 0.0)
                   + np.where(coef[:, 2] != 0.0, coef[:, 2] * r * r, 0.0))
        return np.where(np.isfinite(sig), np.maximum(sig, self.config.sigma_min_m), np.nan)

    @staticmethod
    def _span(scan: ScanSamples) -> tuple[float, float]:
        """The reported span [range_min, range_max] whose cut the kernel models
        (``kernel.span_truncation``); a range_min ≤ 0 cuts nothing a range can reach."""
        return max(float(scan.range_min_m), 0.0), float(scan.range_max_m)

    def step(self, scan: ScanSamples, scan_index: int, stamp_s: float,
             record: bool = False) -> ScanReport:
        """Run one scan through the filter and the track management.

        Args:
            scan: the samples.
            scan_index: a counter for the events (the runner's scan number).
            stamp_s: time of sample 0 (s).
            record: also return the per-sample gates and matches (:class:`ScanRecord`).

        Returns:
            The features after the scan, its events, counts and NIS.
        """
        cfg = self.config
        n = scan.ranges.shape[0]
        coef = self.range_sigma_model(scan)
        sigma = self.range_sigma(scan)
        r = scan.ranges
        with np.errstate(invalid="ignore"):
            valid = (np.isfinite(r) & (r >= scan.range_min_m) & (r <= scan.range_max_m)
                     & (r > 0) & np.isfinite(sigma) & (sigma > 0))
        nb = cfg.bootstrap_samples
        self._compact(n // nb + n // cfg.split_misses + 8)
        was = self.alive.copy()
        old_fid = self.fid.copy()
        alpha = scan.theta_h + scan.theta_p
        sdir = 1.0 if n < 2 or alpha[-1] >= alpha[0] else -1.0
        dstep = float(np.median(np.abs(np.diff(scan.theta_p)))) if n >= 2 else 0.0
        qv, qw = self._qs()
        astep = float(np.median(np.abs(np.diff(alpha)))) if n >= 2 else 0.0
        boot_gap = cfg.bootstrap_max_gap_steps * astep if astep > 0.0 else math.inf
        fpar = np.array([cfg.gate_g2, qv + scan.q_v_extra, qw + scan.q_omega_extra, cfg.merge_sigma, cfg.bootstrap_max_sigma_phi_rad,
                         cfg.split_window_steps * dstep, sdir, boot_gap,
                         math.sin(cfg.endpoint_min_angle_rad), cfg.sigma_min_m,
                         self._grow_chi2, cfg.grow_test_turn_sigma ** 2,
                         *(self._span(scan) if cfg.span_truncation else (-math.inf, math.inf))])
        ipar = np.array([nb, cfg.split_misses, cfg.bootstrap_max_samples,
                         cfg.grow_test_samples if cfg.grow_test_prob is not None else 0],
                        dtype=np.int64)
        cap = len(self.alive)
        LM = np.zeros((cap, 2))
        MS = np.zeros((cap, 2))
        st = np.zeros((cap, 6), dtype=np.int64)
        ev = np.zeros((4 * n + 4 * cap + 16, 6), dtype=np.int64)
        nev = np.zeros(1, dtype=np.int64)
        nis = np.zeros(max(n, 1))
        nnis = np.zeros(1, dtype=np.int64)
        rec_rhat = np.zeros(n)
        rec_S = np.zeros(n)
        rec_fid = np.zeros(n, dtype=np.int64)
        rec_nis = np.zeros(n)
        rec_sig = np.zeros(n)
        counts = np.zeros(K.N_COUNTS, dtype=np.int64)
        if n:
            K.run_scan(scan.dt_s, scan.theta_p, scan.theta_h, r,
                       np.where(valid[:, None], coef, np.array([1.0, 0.0, 0.0])), valid,
                       _vec("v_mps", scan.v_mps, n), _vec("omega_radps", scan.omega_radps, n),
                       self.geometry.as_array(),
                       fpar, ipar, self._chi2_tab, self.alive, self.fid, self.X, self.P, self.RAY, self.RP,
                       self.nupd, LM, MS, st, self._next_id, ev, nev, nis, nnis, rec_rhat,
                       rec_S, rec_fid, rec_nis, rec_sig, counts)
        t_rel = np.cumsum(scan.dt_s) - (scan.dt_s[0] if n else 0.0)
        t_last = stamp_s + (float(t_rel[-1]) if n else 0.0)
        events = [self._event(row, scan_index, stamp_s + float(t_rel[row[1]]))
                  for row in ev[: nev[0]]]
        if n >= 4 and math.isfinite(self._end_chi2):
            events.extend(self._end_test(scan, rec_fid, rec_sig, valid, scan_index,
                                         stamp_s + t_rel))

        # age: scans lived (1 in the scan of birth)
        born = (self.alive > 0) & ((was != 1) | (self.fid != old_fid))
        self.age[born] = 0
        self.age[self.alive > 0] += 1

        if cfg.merge_interleave_switches is not None:
            events.extend(self._merge_interleaved(rec_fid, scan_index, t_last))
        if cfg.merge_max_gap_m is not None:
            events.extend(self._merge_collinear(scan_index, t_last))

        # scan-level deletes (§4): variances, range, length
        live = np.flatnonzero(self.alive == 1)
        ends = endpoints_of(self.X[live, 0], self.X[live, 1], self.RAY[live, :, 0],
                            self.RAY[live, :, 1])
        length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
        sig_rho = np.sqrt(self.P[live, 0, 0])
        sig_phi = np.sqrt(self.P[live, 1, 1])
        for i, j in enumerate(live):
            reason = None
            if not np.all(np.isfinite(self.P[j])) or not np.isfinite(length[i]):
                reason = "state no longer finite"
            elif sig_rho[i] > cfg.delete_sigma_rho_m:
                reason = f"σ_ρ {sig_rho[i]:.3g} m > {cfg.delete_sigma_rho_m:g} m"
            elif sig_phi[i] > cfg.delete_sigma_phi_rad:
                reason = f"σ_φ {sig_phi[i]:.3g} rad > {cfg.delete_sigma_phi_rad:g} rad"
            elif cfg.delete_max_range_m is not None and self.X[j, 0] > cfg.delete_max_range_m:
                reason = f"range {self.X[j, 0]:.3g} m > {cfg.delete_max_range_m:g} m"
            elif length[i] < cfg.delete_min_length_m:
                reason = f"length {length[i]:.3g} m < {cfg.delete_min_length_m:g} m"
            if reason is not None:
                self.alive[j] = 2
                events.append(TrackEvent("delete", scan_index, -1, t_last, (int(self.fid[j]),),
                                         reason))

        rows = np.flatnonzero(self.alive > 0)
        state = np.where(self.alive[rows] == 2, "deleted",
                         np.where(self.nupd[rows] >= cfg.confirm_samples, "confirmed", "tentative"))
        ends = endpoints_of(self.X[rows, 0], self.X[rows, 1], self.RAY[rows, :, 0],
                            self.RAY[rows, :, 1])
        rec = None
        if record:
            rec = ScanRecord(rec_rhat, rec_S, rec_fid, rec_nis, np.where(valid, rec_sig, sigma),
                             valid)
        report = ScanReport(
            scan_index=scan_index, stamp_s=float(stamp_s), feature_stamp_s=t_last,
            feature_id=self.fid[rows].copy(), state=state.astype("<U9"),
            rho=self.X[rows, 0].copy(), phi=self.X[rows, 1].copy(), cov=self.P[rows].copy(),
            ray_rho=self.RAY[rows, :, 0].copy(), ray_phi=self.RAY[rows, :, 1].copy(),
            ray_cov=self.RP[rows].copy(), endpoints=ends,
            length_m=np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1),
            age_scans=self.age[rows].copy(), n_matched=st[rows, K.S_NMATCH].copy(),
            n_updates=self.nupd[rows].copy(), events=events,
            counts={name: int(c) for name, c in zip(COUNT_NAMES, counts)},
            nis=nis[: nnis[0]].copy(), record=rec)
        self.alive[self.alive == 2] = 0
        return report

    def _end_test(self, scan: ScanSamples, rec_fid: np.ndarray, rec_sig: np.ndarray,
                  valid: np.ndarray, scan_index: int, t_s: np.ndarray) -> list[TrackEvent]:
        """The end test (:mod:`pipelines.lines.endtest`): a live feature whose first or last
        matched samples of this scan turn its line gets the ray of the sample before them. The
        valid sample after the run (before it, at the start) is the test's last when it failed
        the feature's gate by less than ``grow_test_turn_sigma`` σ."""
        cfg = self.config
        n = scan.ranges.shape[0]
        pose = endtest.frames_to_last(scan.dt_s, _vec("v_mps", scan.v_mps, n),
                                      _vec("omega_radps", scan.omega_radps, n))
        theta_h = _vec("theta_h", scan.theta_h, n)
        o = self.geometry.projection_centre(theta_h)
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        ox = pose[:, 0] + c * o[:, 0] - s * o[:, 1]
        oy = pose[:, 1] + s * o[:, 0] + c * o[:, 1]
        al = theta_h + scan.theta_p + pose[:, 2]
        R = rec_sig * rec_sig
        r = scan.ranges
        min_sin = math.sin(cfg.endpoint_min_angle_rad)
        m = cfg.end_test_samples
        beam = np.zeros(2)
        out: list[TrackEvent] = []
        vk = np.flatnonzero(valid)
        turn2 = cfg.grow_test_turn_sigma ** 2
        nis1 = np.zeros(1)
        for j in np.flatnonzero(self.alive == 1):
            idx = np.flatnonzero(rec_fid == self.fid[j])
            if idx.size < 4:
                continue
            rho, phi = float(self.X[j, 0]), float(self.X[j, 1])
            for side, order in ((1, idx), (0, idx[::-1])):
                # the valid sample after the run (before it, at the start) joins as evidence
                # when it failed this feature's gate by a little: a turn, not a jump
                pos = np.searchsorted(vk, order[-1], side="right" if side else "left")
                nxt = pos if side else pos - 1
                stop = -1
                if 0 <= nxt < vk.size:
                    kk = int(vk[nxt])
                    K.nis_against(rho, phi, self.P[j], ox[kk:kk + 1], oy[kk:kk + 1],
                                  al[kk:kk + 1], r[kk:kk + 1], R[kk:kk + 1], nis1)
                    if cfg.gate_g2 < nis1[0] <= turn2:
                        stop = kk
                test = order if stop < 0 else np.append(order, stop)
                q = endtest.kinked_tail(rho, phi, self.P[j], ox[test], oy[test], al[test],
                                        r[test], R[test], m, self._end_chi2)
                if q == 0:
                    continue
                k = int(test[-q - 1])  # the last sample before the turn keeps the ray
                K.beam_line(ox[k], oy[k], al[k], beam)
                if abs(math.sin(beam[1] - phi)) < min_sin:
                    continue
                self.RAY[j, side] = beam
                self.RP[j, side] = 0.0
                witness = " with the one that ended the run" if stop >= 0 else ""
                out.append(TrackEvent(
                    "erode", scan_index, k, float(t_s[k]), (int(self.fid[j]),),
                    f"{'end' if side else 'start'} test: the {q - (stop >= 0)} matched samples "
                    f"{'after' if side else 'before'} this one turn the line{witness} "
                    f"(scan-level, χ²(1) at {1.0 - (1.0 - cfg.end_test_prob) / m:.6g})"))
        out.extend(self._neighbour_test(rec_fid, ox, oy, al, r, R, scan_index, t_s))
        return out

    def _neighbour_test(self, rec_fid: np.ndarray, ox: np.ndarray, oy: np.ndarray,
                        al: np.ndarray, r: np.ndarray, R: np.ndarray, scan_index: int,
                        t_s: np.ndarray) -> list[TrackEvent]:
        """The end test's neighbour rule (:mod:`pipelines.lines.endtest`): where feature A's
        last run of matches is followed by feature B's first, A's last samples that B explains
        better (inside B's gate, by their likelihood ratio; or B's first that A explains better)
        move both rays to the sample where they meet. Its events are ``erode`` with ids (A, B)."""
        cfg = self.config
        mk = np.flatnonzero(rec_fid >= 0)
        if mk.size < 2:
            return []
        f = rec_fid[mk]
        cut = np.flatnonzero(f[1:] != f[:-1]) + 1
        lo = np.concatenate([[0], cut])
        hi = np.concatenate([cut, [mk.size]])
        slot = {int(self.fid[j]): int(j) for j in np.flatnonzero(self.alive == 1)}
        first_run = {}
        last_run = {}
        for u in range(lo.size):
            first_run.setdefault(int(f[lo[u]]), u)
            last_run[int(f[lo[u]])] = u
        min_sin = math.sin(cfg.endpoint_min_angle_rad)
        m = cfg.end_test_samples
        beam = np.zeros(2)
        out: list[TrackEvent] = []

        def fits(j: int, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """NIS of the samples ks against feature j, and whether each passes its gate."""
            nis = np.empty(ks.size)
            K.nis_against(float(self.X[j, 0]), float(self.X[j, 1]), self.P[j], ox[ks], oy[ks],
                          al[ks], r[ks], R[ks], nis)
            with np.errstate(invalid="ignore"):
                return nis, (nis <= cfg.gate_g2) & np.isfinite(nis)

        def set_ray(j: int, side: int, k: int) -> bool:
            K.beam_line(ox[k], oy[k], al[k], beam)
            if abs(math.sin(beam[1] - self.X[j, 1])) < min_sin:
                return False
            self.RAY[j, side] = beam
            self.RP[j, side] = 0.0
            return True

        for u in range(lo.size - 1):
            fa, fb = int(f[lo[u]]), int(f[lo[u + 1]])
            if fa == fb or last_run[fa] != u or first_run[fb] != u + 1:
                continue
            ja, jb = slot.get(fa), slot.get(fb)
            if ja is None or jb is None:
                continue
            ia, ib = mk[lo[u]:hi[u]], mk[lo[u + 1]:hi[u + 1]]
            ta = ia[-min(m, ia.size - 2):] if ia.size > 2 else ia[:0]
            hb = ib[:min(m, ib.size - 2)] if ib.size > 2 else ib[:0]
            moved = 0
            if ta.size:
                own, _ = fits(ja, ta)
                oth, ok = fits(jb, ta)
                q = endtest.likelier_tail(own, oth, ok, self._end_chi2)
                if q and set_ray(ja, 1, int(ia[-q - 1])) and set_ray(jb, 0, int(ia[-q])):
                    moved, k = q, int(ia[-q])
            if not moved and hb.size:
                own, _ = fits(jb, hb[::-1])
                oth, ok = fits(ja, hb[::-1])
                q = endtest.likelier_tail(own, oth, ok, self._end_chi2)
                if q and set_ray(jb, 0, int(ib[q])) and set_ray(ja, 1, int(ib[q - 1])):
                    moved, k = -q, int(ib[q])
            if moved:
                out.append(TrackEvent(
                    "erode", scan_index, k, float(t_s[k]), (fa, fb),
                    f"neighbour test: {abs(moved)} sample(s) where two features meet are "
                    f"{'the second' if moved > 0 else 'the first'}'s (likelihood ratio): the "
                    "rays move to where they meet (scan-level)"))
        return out

    def _merge_collinear(self, scan_index: int, stamp: float) -> list[TrackEvent]:
        """Scan-level merge (``merge_max_gap_m``): live features on one line within
        ``merge_sigma`` whose extents overlap or are at most ``merge_max_gap_m`` apart, fused by
        covariance intersection (their errors may be correlated). Pairs are tried in order
        (a, b), a < b among the live rows; after each merge the live set is scanned again."""
        cfg = self.config
        out: list[TrackEvent] = []
        merged = True
        while merged:
            merged = False
            live = np.flatnonzero(self.alive == 1)
            if len(live) < 2:
                break
            ends = endpoints_of(self.X[live, 0], self.X[live, 1], self.RAY[live, :, 0],
                                self.RAY[live, :, 1])
            for a, b in zip(*self._merge_candidates(live, ends)):
                i, j = live[a], live[b]
                if not self._mergeable(i, j, ends[a], ends[b]):
                    continue
                ev = self._absorb(i, j, scan_index, stamp,
                                  f"collinear within {cfg.merge_sigma:g} σ, gap ≤ "
                                  f"{cfg.merge_max_gap_m:g} m")
                if ev is None:
                    continue
                out.append(ev)
                merged = True
                break
        return out

    def _merge_interleaved(self, rec_fid: np.ndarray, scan_index: int,
                           stamp: float) -> list[TrackEvent]:
        """Scan-level merge of two features that took turns at one surface's samples
        (``merge_interleave_switches``).

        A beam sees one surface. Two features at different depths (a wall and an object in
        front of it) take contiguous runs of a scan's samples; two features on one surface
        take them in turns, each sample going to the one with the smaller innovation. Each
        then fits its half of the noise, the two lines drift apart by about the sample noise
        (a wall at 1.2 m held as two features 15 mm apart with σ_ρ 0.3 mm each, for hundreds
        of scans), and the ρ-φ test of the other merges never passes again. So: when the
        winner of this scan's matched samples switched between features i and j at least
        ``merge_interleave_switches`` times and their φ agree within ``merge_sigma`` σ (which
        keeps the two faces of a corner apart: their samples can alternate near the corner),
        they are fused as the moment-matched mixture of the two (:meth:`_fuse_moments`; the
        covariance intersection of :meth:`_merge_collinear` would keep their sub-millimetre
        covariance for a line that is off by half their separation).
        """
        cfg = self.config
        seq = rec_fid[rec_fid >= 0]
        sw = np.flatnonzero(seq[1:] != seq[:-1])
        if sw.size < cfg.merge_interleave_switches:
            return []
        pair = np.stack([np.minimum(seq[sw], seq[sw + 1]), np.maximum(seq[sw], seq[sw + 1])], 1)
        pairs, n_sw = np.unique(pair, axis=0, return_counts=True)
        live = np.flatnonzero(self.alive == 1)
        row_of = dict(zip(self.fid[live].tolist(), live.tolist()))
        out: list[TrackEvent] = []
        for (fa, fb), c in zip(pairs.tolist(), n_sw.tolist()):
            i, j = row_of.get(fa), row_of.get(fb)
            if (c < cfg.merge_interleave_switches or i is None or j is None
                    or self.alive[i] != 1 or self.alive[j] != 1):
                continue
            dphi = K.wrap(self.X[j, 1] - self.X[i, 1])
            if dphi * dphi > cfg.merge_sigma ** 2 * (self.P[i, 1, 1] + self.P[j, 1, 1]):
                continue
            ev = self._absorb(i, j, scan_index, stamp,
                              f"took turns at one surface's samples ({c} switches this scan), "
                              f"φ within {cfg.merge_sigma:g} σ", moments=True)
            if ev is not None:
                out.append(ev)
        return out

    def _absorb(self, i: int, j: int, scan_index: int, stamp: float, why: str,
                moments: bool = False) -> TrackEvent | None:
        """A scan-level merge of live rows i and j: the one with more updates keeps its id and
        takes the covariance intersection of both (:meth:`_fuse_ci`; with ``moments``, their
        moment-matched mixture, :meth:`_fuse_moments`), the other is removed. None (nothing
        changed) when the fusion is not defined."""
        keep, gone = (i, j) if self.nupd[i] >= self.nupd[j] else (j, i)
        fuse = self._fuse_moments if moments else self._fuse_ci
        if not fuse(keep, gone):
            return None
        # the fused information is not the sum of the two (they may share it)
        self.nupd[keep] = max(self.nupd[keep], self.nupd[gone])
        self.alive[gone] = 2
        return TrackEvent("merge", scan_index, -1, stamp,
                          (int(self.fid[keep]), int(self.fid[gone])),
                          f"{why} (end of scan, "
                          f"{'mixture moments' if moments else 'covariance intersection'})")

    def _merge_candidates(self, live: np.ndarray,
                          ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pairs (a, b), a < b, of rows of ``live`` that :meth:`_mergeable` may accept, in
        its order: every pair but those clearly outside its tests (all pairs at once, with
        margins far above rounding, so the exact test alone decides)."""
        cfg = self.config
        a, b = np.triu_indices(len(live), k=1)
        i, j = live[a], live[b]
        d0 = self.X[j, 0] - self.X[i, 0]
        d1 = self.X[j, 1] - self.X[i, 1]
        d1 = np.where((d1 > -math.pi) & (d1 <= math.pi), d1,
                      d1 - 2.0 * math.pi * np.ceil((d1 - math.pi) / (2.0 * math.pi)))
        S = self.P[i] + self.P[j]
        det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            q = (d0 * d0 * S[:, 1, 1] - d0 * d1 * (S[:, 0, 1] + S[:, 1, 0])
                 + d1 * d1 * S[:, 0, 0]) / det
            far_sigma = (det > 1e-9 * np.abs(S[:, 0, 0] * S[:, 1, 1])) & (
                q > cfg.merge_sigma ** 2 * (1.0 + 1e-6))
            t = np.stack([-np.sin(self.X[i, 1]), np.cos(self.X[i, 1])], axis=-1)
            pa = np.einsum("pkc,pc->pk", ends[a], t)
            pb = np.einsum("pkc,pc->pk", ends[b], t)
            gap = np.maximum(pb.min(axis=1) - pa.max(axis=1), pa.min(axis=1) - pb.max(axis=1))
            far_gap = gap > cfg.merge_max_gap_m + 1e-9
        keep = ~(far_sigma | far_gap)
        return a[keep], b[keep]

    def _mergeable(self, i: int, j: int, ends_i: np.ndarray, ends_j: np.ndarray) -> bool:
        """Features i and j on one line (Mahalanobis distance of (ρ, φ) within
        ``merge_sigma``) with finite extents at most ``merge_max_gap_m`` apart."""
        cfg = self.config
        d = np.array([self.X[j, 0] - self.X[i, 0], K.wrap(self.X[j, 1] - self.X[i, 1])])
        S = self.P[i] + self.P[j]
        if not (np.linalg.det(S) > 0.0) or d @ np.linalg.solve(S, d) > cfg.merge_sigma ** 2:
            return False
        if not (np.all(np.isfinite(ends_i)) and np.all(np.isfinite(ends_j))):
            return False
        phi = self.X[i, 1]
        t = np.array([-math.sin(phi), math.cos(phi)])
        pa = np.sort(ends_i @ t)
        pb = np.sort(ends_j @ t)
        return max(pb[0] - pa[1], pa[0] - pb[1]) <= cfg.merge_max_gap_m

    def _fuse_ci(self, a: int, b: int) -> bool:
        """Covariance intersection of features a and b into a (P⁻¹ = ω Pa⁻¹ + (1 − ω) Pb⁻¹,
        ω minimising det P), and its rays: the outermost two of the four on the fused line."""
        xa = self.X[a].copy()
        xb = np.array([self.X[b, 0], xa[1] + K.wrap(self.X[b, 1] - xa[1])])
        try:
            ia = np.linalg.inv(self.P[a])
            ib = np.linalg.inv(self.P[b])
        except np.linalg.LinAlgError:
            return False
        best = None
        for w in np.linspace(0.0, 1.0, 51):
            info = w * ia + (1.0 - w) * ib
            det = np.linalg.det(info)
            if det > 0.0 and (best is None or det > best[0]):
                best = (det, w, info)
        if best is None:
            return False
        _, w, info = best
        P = np.linalg.inv(info)
        return self._set_fused(a, b, P @ (w * ia @ xa + (1.0 - w) * ib @ xb), P)

    def _fuse_moments(self, a: int, b: int) -> bool:
        """Features a and b into a as the equal mixture of the two estimates, moment-matched:
        x = (xa + xb) / 2, P = (Pa + Pb) / 2 + Δ Δᵀ / 4 with Δ = xb − xa, and the outermost two
        rays. For two estimates of one surface that disagree by more than their covariances
        allow (each fitted half of its samples), neither is the better one and the spread
        between them is part of the merged error."""
        xa = self.X[a].copy()
        d = np.array([self.X[b, 0] - xa[0], K.wrap(self.X[b, 1] - xa[1])])
        P = 0.5 * (self.P[a] + self.P[b]) + 0.25 * np.outer(d, d)
        return self._set_fused(a, b, xa + 0.5 * d, P)

    def _set_fused(self, a: int, b: int, x: np.ndarray, P: np.ndarray) -> bool:
        """Feature a := the fused line (x, P) of a and b, bounded by the outermost two of their
        four rays; False (nothing changed) when no ray meets the fused line."""
        rays = [(f, s) for f in (a, b) for s in (0, 1)]
        rho, phi = float(x[0]), float(x[1])
        if rho < 0.0:
            rho, phi = -rho, phi + math.pi
            P = P * np.array([[1.0, -1.0], [-1.0, 1.0]])
        phi = K.wrap(phi)
        t = np.array([-math.sin(phi), math.cos(phi)])
        proj = []
        for f, s in rays:
            e = endpoints_of(np.array([rho]), np.array([phi]), self.RAY[f:f + 1, s:s + 1, 0],
                             self.RAY[f:f + 1, s:s + 1, 1])[0, 0]
            proj.append(float(e @ t) if np.all(np.isfinite(e)) else np.nan)
        proj_arr = np.array(proj)
        if not np.any(np.isfinite(proj_arr)):
            return False
        lo = rays[int(np.nanargmin(proj_arr))]
        hi = rays[int(np.nanargmax(proj_arr))]
        new_ray = np.stack([self.RAY[lo[0], lo[1]], self.RAY[hi[0], hi[1]]])
        new_rp = np.stack([self.RP[lo[0], lo[1]], self.RP[hi[0], hi[1]]])
        self.X[a] = (rho, phi)
        self.P[a] = 0.5 * (P + P.T)
        self.RAY[a] = new_ray
        self.RP[a] = new_rp
        return True

    def _event(self, row: np.ndarray, scan_index: int, stamp: float) -> TrackEvent:
        op, k, ida, idb, reason, count = (int(x) for x in row)
        cfg = self.config
        ids = (ida,) if idb < 0 else (ida, idb)
        text = {
            K.R_BOOTSTRAP: f"bootstrap from {count} unmatched samples",
            K.R_ERODED_AWAY: "eroded from the start point past the end point",
            K.R_GROW_END: f"grew at the end point by {count} sample(s)",
            K.R_ERODE_START: f"eroded at the start point by {count} sample(s)",
            K.R_ERODE_END: "eroded at the end point back to its last match",
            K.R_SPLIT: (f"{cfg.split_misses} consecutive failed matches more than "
                        f"{cfg.split_window_steps} angular steps before the end point"),
            K.R_MERGE: f"lines overlap in ρ and φ within {cfg.merge_sigma:g} σ",
        }.get(reason, f"reason {reason}")
        return TrackEvent(OPS[op], scan_index, k, stamp, ids, text)
