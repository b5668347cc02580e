"""Every parameter of the ICP localization core, with documented defaults.

Values the paper's extracted text leaves uncertain (lost zeros) are parameters, never buried
constants; ``docs/icp.md`` lists each one with its reading of the paper.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from pipelines.common.checks import (
    Rule,
    check_fields,
    choice,
    config_error,
    integer,
    number,
    optional,
    signs,
)

MAX_RADIUS_PX = 100  # a 201x201-pixel window is already far wider than any plane patch of a scan
_RADIUS_NOTE = f"at most {MAX_RADIUS_PX} px: wider windows only cost memory"

# ``edge_radius_px`` / ``normal_radius_px`` None: windows of a fixed angle, the angle of 2 / 3
# pixels of the image the defaults were chosen on (a 160-pixel-wide Kinect image, 57° wide:
# focal length 80 / tan 28.5° = 147.3 px). A window of fixed pixels shrinks with resolution: at
# 640×480 a 7×7 window spans 2.4 cm at 2 m, where the Kinect's disparity steps are 1 cm, and the
# normals fitted in it were so wrong that 64 % of pairs failed the normal-angle test.
WINDOW_REFERENCE_FOCAL_PX = 80.0 / math.tan(math.radians(28.5))  # 147.34 px
AUTO_EDGE_RADIUS_REFERENCE_PX = 2
AUTO_NORMAL_RADIUS_REFERENCE_PX = 3

# What every IcpConfig field must hold (its docstring gives meaning and units); cross-field rules
# are in IcpConfig.__post_init__.
ICP_RULES: dict[str, Rule] = {
    "n_pairs": integer(ge=1),
    "n_buckets": integer(ge=1),
    "sampling": choice("normal_space", "uniform"),
    "candidate_factor": integer(ge=1),
    "edge_jump_rel": number(ge=0),
    "edge_jump_abs_m": number(ge=0),
    "edge_radius_px": optional(integer(ge=0, le=MAX_RADIUS_PX, note=_RADIUS_NOTE)),
    "normal_radius_px": optional(integer(ge=1, le=MAX_RADIUS_PX,
                                         note="a plane fit needs at least a 3x3 window; "
                                              + _RADIUS_NOTE)),
    "normal_min_points": integer(ge=3, note="a plane needs 3 points"),
    "min_range_m": number(ge=0),
    "max_range_m": number(gt=0),
    "reject_distance_m": number(gt=0),
    "reject_normal_angle_deg": number(gt=0, le=90,
                                      note="the test ignores the normals' sign: 90 keeps every pair"),
    "max_iterations": integer(ge=1),
    "stop_rotation_rad": optional(number(gt=0)),
    "stop_translation_m": optional(number(gt=0)),
    "min_pairs": integer(ge=1),
    "kdtree_workers": integer(ge=1, le=1024, also=(-1,), note="threads; -1 = all cores"),
    "covariance_method": choice("eq14", "hessian", "sensor"),
    "delta_m": number(gt=0),
    "sigma_m": number(gt=0),
    "depth_noise_per_m": number(gt=0),
    "map_error_m": number(ge=0),
    "degeneracy_rel_eig": number(ge=0, lt=1),
    "weak_rel_eig": optional(number(ge=0)),
    "unobservable_variance": number(gt=0),
    "map_voxel_m": number(gt=0),
    "novelty_distance_m": number(gt=0),
    "novelty_fraction": number(ge=0, le=1),
    "sigma_mu_x_mps": number(ge=0),
    "sigma_omega_z_radps": number(ge=0),
    "off_axis_ratio": number(ge=0),
    "odometry_rate_hz": number(gt=0),
    "cv_sigma_omega_radps": number(ge=0),
    "cv_sigma_mu_mps": number(ge=0),
    "kappa1_counts_per_m": number(gt=0),
    "kappa2_track_m": number(gt=0),
    "wheel_signs": optional(signs(2)),
    "transition": choice("expm", "first_order"),
}


@dataclass(frozen=True)
class IcpConfig:
    """Parameters of preprocessing, ICP, its covariance, the map and the filters.

    Every field is checked on construction (:data:`ICP_RULES`, plus ``max_range_m >
    min_range_m``, ``normal_min_points`` at most the window's pixels, ``min_pairs`` and
    ``n_buckets`` at most ``n_pairs``): a bad value is a ``ConfigError`` naming ``icp.KEY``.

    Attributes (units in names; "None" disables an option):
        n_pairs: points selected from each scan by normal-space sampling (paper: 3000).
        n_buckets: normal-space buckets N_p; also the N_p of eq. 14 (text reads "3").
        sampling: ``"normal_space"`` (paper) or ``"uniform"``.
        candidate_factor: normals are fitted at ``candidate_factor · n_pairs`` random edge-free
            pixels, the pool the sampling draws from (bounds the cost per scan).
        edge_jump_rel: depth-edge rule: a pixel is an edge if a neighbour's depth differs by more
            than ``edge_jump_rel * depth + edge_jump_abs_m`` or is missing.
        edge_jump_abs_m: see ``edge_jump_rel``.
        edge_radius_px: neighbourhood radius (pixels) of the edge test; ``None`` (default): the
            same angle as 2 px of a 160-pixel-wide Kinect image, ``round(2 f / 147.3)`` for the
            scan's focal length ``f`` in pixels (:meth:`window_radii`).
        normal_radius_px: half-size of the square window of the organized-grid plane fit;
            ``None`` (default): ``round(3 f / 147.3)`` (3 px at 160×120, 12 px at 640×480), at
            least the radius whose window holds ``normal_min_points``.
        normal_min_points: fewer valid window points than this -> no normal (point dropped).
        min_range_m / max_range_m: depth gate on scan points (Kinect: 1-3 m recommended, 5 m max).
        reject_distance_m: pairs farther apart than this are rejected (paper: 0.25 m).
        reject_normal_angle_deg: pairs whose normals differ by more are rejected (paper: 45°);
            the test ignores the normals' sign.
        max_iterations: ICP iterations (paper: 25, fixed).
        stop_rotation_rad / stop_translation_m: stop early when a step's correction is below both;
            ``None`` means run all ``max_iterations`` (paper).
        min_pairs: fewer kept pairs than this -> the scan is not used as a measurement.
        kdtree_workers: threads for ``cKDTree.query`` in the NumPy reference path
            (``register(compiled=False)``, ``IcpMap.novel_mask(compiled=False)``; -1 = all
            cores); the compiled search that runs by default is one thread.
        covariance_method: ``"hessian"`` (default: ``σ² A⁻¹``, one σ for every pair),
            ``"sensor"`` (``c² A⁻¹ B A⁻¹ + σ₀² A⁻¹``, each pair's residual σ from the depth noise
            ``σ_z = c z²`` at its range and incidence plus σ₀; ``covariance.py``: it matches
            Monte Carlo on simulated Kinect frames in every direction, but trusts ICP where it
            slides, see ``docs/icp.md``, "Consistency") or ``"eq14"`` (``δ² N/N_p A⁻¹``, paper;
            :meth:`paper`).
        delta_m: δ of eq. 14, the correlated depth-resolution error (paper: about 1 cm).
        sigma_m: σ of the Hessian method, the independent point noise (default 10.8 mm: with
            ``weak_rel_eig`` 0.2 it centres the filters' ANEES, averaged over sampling seeds, in
            its 95 % interval on the sample logs of ``kinect-line`` and ``kinect-circle``; other
            scenes: README, "Consistency beyond the sample logs").
        depth_noise_per_m: ``c`` of the ``"sensor"`` model's ``σ_z = c z²``, 1/m (default
            1.6e-3: the simulated Kinect's random disparity noise 1.43e-3 and its disparity
            steps 2.5e-3 / √12; Khoshelham & Oude Elberink measured 1.43e-3 on a Kinect v1).
        map_error_m: σ₀, the ``"sensor"`` model's per-pair error that is not depth noise (the
            map's discretisation, normals, pairs at surface boundaries), m (``docs/icp.md``,
            "Consistency": measured on ``kinect-line`` and ``kinect-circle`` at 160×120 with a
            1000 points/m² map).
        degeneracy_rel_eig: an eigen-direction of A (after scaling rotations by the cloud's RMS
            radius) whose eigenvalue is below this fraction of the largest is unobservable.
        weak_rel_eig: soft weighting of weakly constrained directions of A (same scaling): the
            filters get the fraction ``λ_i / (λ_i + weak_rel_eig · λ_max)`` of each direction's
            information — ICP slides along weak directions by more than its covariance says;
            ``None``: full information (paper).
        unobservable_variance: variance given along unobservable directions (rad² or m²): huge but
            finite, so a covariance can always be written and inverted.
        map_voxel_m: voxel size of the map (and of points added to it).
        novelty_distance_m: a scan point farther than this from the map is "novel".
        novelty_fraction: a scan whose novel fraction exceeds this is aggregated into the map.
        sigma_mu_x_mps: on-axis forward-speed noise std, per sample (paper text ".1": 0.1 or
            0.01 m/s; :meth:`paper` 0.1; default 0.02).
        sigma_omega_z_radps: on-axis yaw-rate noise std, per sample (paper text ".2": 0.2 or
            0.02 rad/s; :meth:`paper` 0.2; default 0.05).
        off_axis_ratio: off-axis variances as a fraction of the on-axis ones (paper text ".1";
            :meth:`paper` 0.1; default 1.0: the simulated floor sway needs the full variance).
        odometry_rate_hz: odometry sample rate; turns per-sample stds into noise densities.
        cv_sigma_omega_radps / cv_sigma_mu_mps: constant-velocity prediction (no odometry): std of
            the unknown change of body angular / linear velocity per second (random walk).
        kappa1_counts_per_m: wheel encoder counts per metre (text reads "788"; we read 7880, a lost
            zero, as the simulator does); 1 / wheel radius for wheel joints in radians (at the
            default, positions that are not whole counts stop the run naming this key).
        kappa2_track_m: distance between the wheel-ground contact points (paper: 0.44 m).
        wheel_signs: (left, right) direction of each side's counts: 1 counts up rolling forward,
            −1 down (a mirrored motor or joint axis). ``None`` (the default): both count up, and
            a robot that seems to spin in place through its first 2 m of wheel travel stops the
            run naming this key (``[1, 1]`` set explicitly is not checked).
        transition: ``"expm"`` (Φ = expm(A dt)) or ``"first_order"`` (Φ = I + A dt).
    """

    n_pairs: int = 3000
    n_buckets: int = 3
    sampling: str = "normal_space"
    candidate_factor: int = 3
    edge_jump_rel: float = 0.05
    edge_jump_abs_m: float = 0.02
    edge_radius_px: int | None = None
    normal_radius_px: int | None = None
    normal_min_points: int = 12
    min_range_m: float = 0.3
    max_range_m: float = 5.0
    reject_distance_m: float = 0.25
    reject_normal_angle_deg: float = 45.0
    max_iterations: int = 25
    stop_rotation_rad: float | None = 1e-6
    stop_translation_m: float | None = 1e-6
    min_pairs: int = 30
    kdtree_workers: int = 1
    covariance_method: str = "hessian"
    delta_m: float = 0.01
    sigma_m: float = 0.0108
    depth_noise_per_m: float = 1.6e-3
    map_error_m: float = 1.5e-3
    degeneracy_rel_eig: float = 1e-4
    weak_rel_eig: float | None = 0.2
    unobservable_variance: float = 1e4
    map_voxel_m: float = 0.02
    novelty_distance_m: float = 0.05
    novelty_fraction: float = 0.3
    sigma_mu_x_mps: float = 0.02
    sigma_omega_z_radps: float = 0.05
    off_axis_ratio: float = 1.0
    odometry_rate_hz: float = 50.0
    cv_sigma_omega_radps: float = 0.5
    cv_sigma_mu_mps: float = 0.5
    kappa1_counts_per_m: float = 7880.0
    kappa2_track_m: float = 0.44
    wheel_signs: tuple[int, int] | None = None
    transition: str = "expm"

    def __post_init__(self) -> None:
        check_fields(self, ICP_RULES, "icp.")
        if not self.max_range_m > self.min_range_m:
            raise config_error("icp.max_range_m", f"must be > icp.min_range_m ({self.min_range_m:g}), "
                                                  f"got {self.max_range_m:g}")
        window = (2 * (self.normal_radius_px or MAX_RADIUS_PX) + 1) ** 2
        if self.normal_min_points > window:
            raise config_error("icp.normal_min_points",
                               f"must be <= {window}, the pixels of the (2·icp.normal_radius_px + 1)² "
                               f"window, got {self.normal_min_points}")
        for name in ("min_pairs", "n_buckets"):
            if getattr(self, name) > self.n_pairs:
                raise config_error(f"icp.{name}", f"must be <= icp.n_pairs ({self.n_pairs}), "
                                                  f"got {getattr(self, name)}")

    @classmethod
    def paper(cls) -> IcpConfig:
        """The paper's settings: 3000 pairs, normal-space sampling, 0.25 m / 45°, 25 fixed iterations,
        eq. 14 covariance with δ = 1 cm, odometry noise σ_µx 0.1 m/s, σ_ωz 0.2 rad/s, off-axis 0.1×."""
        return cls(
            n_pairs=3000,
            sampling="normal_space",
            reject_distance_m=0.25,
            reject_normal_angle_deg=45.0,
            max_iterations=25,
            stop_rotation_rad=None,
            stop_translation_m=None,
            covariance_method="eq14",
            delta_m=0.01,
            weak_rel_eig=None,
            sigma_mu_x_mps=0.1,
            sigma_omega_z_radps=0.2,
            off_axis_ratio=0.1,
        )

    def window_radii(self, focal_px: float | None) -> tuple[int, int]:
        """``(edge_radius_px, normal_radius_px)`` for a scan of focal length ``focal_px`` (pixels;
        ``None``: unknown, the reference radii): the configured ones, or for ``None`` the
        radii of the reference angle (see ``WINDOW_REFERENCE_FOCAL_PX``)."""
        scale = 1.0 if focal_px is None or not focal_px > 0 else focal_px / WINDOW_REFERENCE_FOCAL_PX
        edge = self.edge_radius_px
        if edge is None:
            edge = min(MAX_RADIUS_PX, round(AUTO_EDGE_RADIUS_REFERENCE_PX * scale))
        normal = self.normal_radius_px
        if normal is None:
            fits = math.ceil((math.sqrt(self.normal_min_points) - 1) / 2)  # window holds the minimum
            normal = min(MAX_RADIUS_PX, max(1, fits, round(AUTO_NORMAL_RADIUS_REFERENCE_PX * scale)))
        return int(edge), int(normal)

    def replace(self, **changes: object) -> IcpConfig:
        """Copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]
