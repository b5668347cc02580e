"""Parameters of the visual EKF-SLAM (``scanloc run --pipeline gps-slam --set vslam.KEY=V``)."""

from __future__ import annotations

from dataclasses import dataclass

from pipelines.common.checks import (
    check_fields,
    check_intrinsics,
    choice,
    config_error,
    integer,
    number,
    optional,
    vector,
)

VSLAM_MODES = ("auto", "on", "off")
AUTO_PYRAMID_WIDTH_PX = 400  # pyramid_level None: SIFT on an image at most this wide


def auto_pyramid_level(width_px: int) -> int:
    """The smallest level ``l`` with ``width / 2^l <= AUTO_PYRAMID_WIDTH_PX`` (at most 4)."""
    level = 0
    while level < 4 and width_px / 2 ** level > AUTO_PYRAMID_WIDTH_PX:
        level += 1
    return level


@dataclass(frozen=True)
class VslamConfig:
    """The visual SLAM's parameters; the paper's values where it gives them (Berrabah et al. 2011).

    Attributes:
        mode: ``auto`` (run when the log has a camera, role ``image`` with its ``image_info`` or
            ``camera_intrinsics``),
            ``on`` (stop with a message when it has none) or ``off`` (part 1 alone); ``true``
            and ``false`` are read as ``on`` and ``off``.
        sigma_px: std of a keypoint's position (px, each axis) in the observation model
            (eq. 11): SIFT's sub-pixel localisation on a JPEG, about one pixel.
        j_consecutive: a candidate feature enters the map after being matched in j consecutive
            frames (paper §4.1: j = 5).
        th_minus: Th⁻: a new local map may start at a scene cut once the current one holds more
            than this many features (§4.4; the paper gives no value: a third of Th⁺).
        th_plus: Th⁺: a new local map starts when the current one reaches this many features
            (paper: 60).
        max_new_per_frame: at most this many landmarks initialised per frame (the candidates
            with the longest tracks first), so one textured frame cannot fill a map alone.
        min_parallax_deg: the epipolar depth (eq. 19) of a new landmark is used as its inverse
            depth prior only above this parallax between its first and last view; below it the
            prior is ``rho_prior`` ± ``sigma_rho_prior`` (undelayed inverse depth, Civera et al.
            2008).
        rho_prior: inverse depth prior (1/m) of a landmark without enough parallax.
        sigma_rho_prior: its std (1/m): with 0.1 ± 0.2 the 95 % depth interval reaches from
            2 m to infinity.
        linearity_threshold: inverse-depth landmarks whose linearity index falls below it are
            converted to XYZ (Civera et al. 2008: 0.1).
        loop_radius_m: a local map whose base is the nearest to the robot (eq. 25) is tried for
            a loop closure only within this distance of it.
        loop_min_matches: landmarks of the older map that must be matched (eq. 21) in one
            frame for the maps to be fused (eq. 26).
        loop_min_age_s: an older map closes a loop only if it was frozen at least this long ago,
            was not fused in that time, and was started at least this long before or after the
            map of the last loop closure. Its stored landmarks re-enter the EKF without their
            cross-covariance to the robot (eq. 26 keeps the maps' own covariances only); that
            approximation holds when the robot's error has decorrelated from the error it had
            while mapping them (the GPS bias's τ = 100 s), not for the map it has just left,
            nor for one it has just used, nor for the neighbours of that one (maps are stored
            without their cross-covariance, and neighbours share the robot's error of the time
            they were mapped): fusing those would count the same information twice.
        max_bases_in_state: the local maps' bases stay in the EKF for loop closing (4 states
            each); beyond this many, the base of the map whose base is nearest another one (the
            most redundant place) leaves the state and that map is no longer tried for a loop,
            which bounds the update's O(n²) cost on long logs (the sample log makes 93 maps).
        v_model_sigma_mps: motion-model noise (V of eq. 4) added to the integration filter's
            own speed variance, per √s.
        w_model_sigma_radps: motion-model noise (Ω of eq. 4) added to its yaw-rate variance,
            per √s.
        z_walk_sigma_mps: random walk of the height (the planar model of eq. 4 holds z), per √s.
        frame_stride: process every N-th camera frame (1: all).
        max_frame_gap_s: a gap between processed frames longer than this breaks the feature
            tracks (counted); the filter itself is predicted across it.
        sift_features: SIFT keypoints kept per frame (the strongest).
        pyramid_level: detect on the image reduced 2^level times (``cv2.pyrDown``), keypoints
            scaled back; ``None``: the smallest level that brings the width to at most
            ``AUTO_PYRAMID_WIDTH_PX`` (320×240: 0, 640×480: 1). SIFT is 85 % of a 640×480
            frame's cost (``benchmarks/vslam.py``); on a 640×480, 10 Hz log level 1 ran 1.7×
            faster with the same accuracy (APE 2.54 against 2.55 m).
        camera_extrinsic: where the camera's pose in the body frame comes from: ``auto`` (TF,
            else ``camera_xyz_rpy``, else a forward-looking camera at the body origin, with a
            note and the run ``degraded``), ``tf`` (TF or stop) or ``config``.
        camera_xyz_rpy: ``T_body_optical`` as x, y, z (m), roll, pitch, yaw (rad, ZYX).
        camera_intrinsics: ``(fx, fy, cx, cy)`` in pixels of the images, used instead of the
            log's ``CameraInfo`` (which may then be absent): a log recorded without its
            camera_info topic, or with an uncalibrated all-zero K. No distortion; the image size
            is the first image's. ``None``: the CameraInfo (role ``image_info``).
    """

    mode: str | bool = "auto"  # a bool is read as on/off (YAML, --set)
    sigma_px: float = 1.0
    j_consecutive: int = 5
    th_minus: int = 20
    th_plus: int = 60
    max_new_per_frame: int = 8
    min_parallax_deg: float = 1.0
    rho_prior: float = 0.1
    sigma_rho_prior: float = 0.2
    linearity_threshold: float = 0.1
    loop_radius_m: float = 15.0
    loop_min_matches: int = 5
    loop_min_age_s: float = 60.0
    max_bases_in_state: int = 150
    v_model_sigma_mps: float = 0.02
    w_model_sigma_radps: float = 0.01
    z_walk_sigma_mps: float = 0.01
    frame_stride: int = 1
    max_frame_gap_s: float = 1.0
    sift_features: int = 300
    pyramid_level: int | None = None
    camera_extrinsic: str = "auto"
    camera_xyz_rpy: tuple[float, float, float, float, float, float] | None = None
    camera_intrinsics: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.mode, bool):  # YAML and --set read on/off as booleans
            object.__setattr__(self, "mode", "on" if self.mode else "off")
        check_fields(self, {
            "mode": choice(*VSLAM_MODES),
            "sigma_px": number(gt=0, le=100),
            "j_consecutive": integer(ge=2, le=100),
            "th_minus": integer(ge=1, le=10000),
            "th_plus": integer(ge=2, le=10000),
            "max_new_per_frame": integer(ge=1, le=1000),
            "min_parallax_deg": number(gt=0, lt=90),
            "rho_prior": number(ge=0, le=100),
            "sigma_rho_prior": number(gt=0, le=100),
            "linearity_threshold": number(gt=0, le=10),
            "loop_radius_m": number(gt=0, le=1e5),
            "loop_min_matches": integer(ge=1, le=1000),
            "loop_min_age_s": number(ge=0, le=1e6),
            "max_bases_in_state": integer(ge=2, le=100000),
            "v_model_sigma_mps": number(ge=0, le=100),
            "w_model_sigma_radps": number(ge=0, le=100),
            "z_walk_sigma_mps": number(ge=0, le=100),
            "frame_stride": integer(ge=1, le=1000),
            "max_frame_gap_s": number(gt=0, le=3600),
            "sift_features": integer(ge=8, le=100000),
            "pyramid_level": optional(integer(ge=0, le=4)),
            "camera_extrinsic": choice("auto", "tf", "config"),
            "camera_xyz_rpy": optional(vector(6)),
            "camera_intrinsics": optional(vector(4)),
        }, prefix="vslam.")
        if self.th_minus >= self.th_plus:
            raise config_error("vslam.th_minus", f"Th⁻ ({self.th_minus}) must be below Th⁺ "
                               f"({self.th_plus})")
        if self.camera_extrinsic == "config" and self.camera_xyz_rpy is None:
            raise config_error("vslam.camera_xyz_rpy", "camera_extrinsic=config needs "
                               "camera_xyz_rpy (x, y, z m, roll, pitch, yaw rad)")
        check_intrinsics("vslam.camera_intrinsics", self.camera_intrinsics)

