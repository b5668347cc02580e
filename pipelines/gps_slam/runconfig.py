"""What ``scanloc run --pipeline gps-slam`` uses beside the filter's own parameters."""

from __future__ import annotations

from dataclasses import dataclass, field

from pipelines.common.checks import (
    Rule,
    check_fields,
    choice,
    config_error,
    integer,
    number,
    optional,
    signs,
    vector,
)
from pipelines.gps_slam.config import InsConfig
from pipelines.gps_slam.vslam.config import VslamConfig

ODOMETRY_SOURCES = ("auto", "wheel_encoders", "odom", "none")
GNSS_MEASUREMENTS = ("auto", "fix", "pseudorange", "none")


@dataclass(frozen=True)
class GpsSlamRunConfig:
    """Everything the run uses; ``ins`` holds the integration filter's parameters.

    Attributes:
        ins: noise densities, biases, gates, initial uncertainty (:class:`InsConfig`).
        vslam: the visual EKF-SLAM coupled with the integration filter when the log has a camera
            (:class:`pipelines.gps_slam.vslam.config.VslamConfig`).
        odometry: body-velocity source: ``auto`` (wheel encoders, else Odometry twist, else
            none), ``wheel_encoders``, ``odom`` or ``none``.
        gnss: what the filter fuses from the receiver: ``auto`` (pseudo-ranges when the log has
            raw epochs, role ``gnss_raw``, else the NavSatFix fixes), ``fix`` (loose coupling:
            the fixes' positions) or ``pseudorange`` (tight coupling: each satellite's
            pseudo-range with the receiver clock bias and drift in the state, Berrabah et al.
            2011 eq. 5–6). With pseudo-ranges the fixes are still written as
            ``trajectory_gps.tum`` but not fused (the same measurements twice). ``none``: no GPS
            at all, also when the log has it (a GPS-denied run on the IMU, the odometry and,
            with a camera, the visual SLAM): the run starts at ``initial_enu_m`` in the frame
            tangent at ``--origin`` (required then) at the first IMU sample, heading
            ``initial_yaw_deg``, else the IMU's orientation, else east (noted). A log without GPS
            needs it said: ``auto`` stops with a message.
        outage_satellites: with pseudo-ranges, how many satellites of each raw epoch a
            ``--gps-outage`` window keeps (the first ones listed) instead of dropping the epoch:
            a partial outage (street canyon, foliage) in which a receiver has no fix but the
            tightly coupled filter still has ranges. 0: the whole epoch is dropped.
        use_imu: strapdown on the log's IMU; without one (or ``false``) the filter dead-reckons
            on the odometry (a planar unicycle) and says so.
        kappa1_counts_per_m: encoder counts per metre of wheel travel (κ1, Berrabah et al. 2011,
            eq. 10); the simulator's default; 1 / wheel radius for wheel joints in radians (at
            the default, positions that are not whole counts stop the run naming this key).
        kappa2_track_m: distance between the wheels (κ2), m.
        wheel_signs: (left, right) direction of each side's counts: 1 counts up rolling forward,
            −1 down (a mirrored motor or joint axis). ``None`` (the default): both count up, and
            a robot that seems to spin in place through its first 2 m of wheel travel stops the
            run naming this key (``[1, 1]`` set explicitly is not checked).
        body_frame: the robot body frame of the TF lookups (IMU, antenna).
        imu_extrinsic: where the IMU's pose in the body frame comes from: ``auto`` (the log's TF
            ``body_frame`` -> the IMU's frame when it has one, else ``imu_xyz_rpy`` when set, else
            the IMU taken as aligned with the body, with a note), ``tf`` (the log's TF or stop
            with the missing link named) or ``config`` (``imu_xyz_rpy`` whatever the log holds).
        imu_xyz_rpy: ``T_body_imu`` as x, y, z (m) and roll, pitch, yaw (rad, ZYX), for an IMU
            mounted rotated against the body in a log without its transform.
        imu_accel_unit: the unit of the IMU's ``linear_acceleration``: ``mps2`` (REP 145,
            gravity included), ``g`` (a driver that reports in g; multiplied by 9.80665), or
            ``auto`` (the default): the mean specific force over the start's alignment window
            tells, ≈ 9.8 m/s² at rest or driving slowly: within 20 % of 1 it is taken as g,
            with a note, within 20 % of local gravity as m/s²; anything else (below 2: a
            gravity-free "free acceleration" topic) stops the run with exit 2 naming this key
            and ``--topic imu=``. An explicit unit is not checked.
        imu_yaw_check_deg: an IMU turned about z is not seen by gravity: its horizontal
            specific force is compared with the wheel odometry's acceleration over the first
            20 s of driving (:mod:`pipelines.gps_slam.imu_check`), the angle between them is a
            note, and beyond this many degrees the run stops naming ``imu_xyz_rpy`` when the IMU
            was taken as aligned (no transform, nothing set), or is ``degraded`` when a transform
            or ``imu_xyz_rpy`` says otherwise. 20. ``None``: not checked.
        output_rate_hz: rate of the written trajectory (the filter runs at the IMU rate).
        initial_yaw_deg: initial heading, degrees counter-clockwise from east; ``None``: from
            the IMU's orientation when it has one, else from the first metres of GPS motion.
        initial_enu_m: with ``gnss=none``, the start's position (east, north, up, m) in the
            frame tangent at ``--origin`` (default its origin); with GPS the first fix places it.
        start_wait_s: how long (message time) the run may wait for what it needs to start (a
            fix, then a heading); beyond it the run stops with a message saying what is missing.
    """

    ins: InsConfig = field(default_factory=InsConfig)
    vslam: VslamConfig = field(default_factory=VslamConfig)
    odometry: str = "auto"
    gnss: str = "auto"
    outage_satellites: int = 0
    use_imu: bool = True
    kappa1_counts_per_m: float = 3260.0
    kappa2_track_m: float = 0.60
    wheel_signs: tuple[int, int] | None = None
    body_frame: str = "base_link"
    imu_extrinsic: str = "auto"
    imu_xyz_rpy: tuple[float, float, float, float, float, float] | None = None
    imu_accel_unit: str = "auto"
    imu_yaw_check_deg: float | None = 20.0
    output_rate_hz: float = 10.0
    initial_yaw_deg: float | None = None
    initial_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_wait_s: float = 60.0

    def __post_init__(self) -> None:
        check_fields(self, {
            "ins": Rule("config", cls=InsConfig),
            "vslam": Rule("config", cls=VslamConfig),
            "odometry": choice(*ODOMETRY_SOURCES),
            "gnss": choice(*GNSS_MEASUREMENTS),
            "outage_satellites": integer(ge=0, le=64),
            "use_imu": Rule("bool"),
            "kappa1_counts_per_m": number(gt=0),
            "kappa2_track_m": number(gt=0),
            "wheel_signs": optional(signs(2)),
            "body_frame": Rule("text"),
            "imu_extrinsic": choice("auto", "tf", "config"),
            "imu_xyz_rpy": optional(vector(6)),
            "imu_accel_unit": choice("auto", "mps2", "g"),
            "imu_yaw_check_deg": optional(number(gt=0, le=180)),
            "output_rate_hz": number(gt=0, le=1000),
            "initial_yaw_deg": optional(number(ge=-360, le=360)),
            "initial_enu_m": vector(3),
            "start_wait_s": number(gt=0, le=3600),
        })
        if self.imu_extrinsic == "config" and self.imu_xyz_rpy is None:
            raise config_error("imu_xyz_rpy", "imu_extrinsic=config needs imu_xyz_rpy "
                               "(x, y, z m, roll, pitch, yaw rad)")

    @classmethod
    def paper(cls) -> GpsSlamRunConfig:
        """The paper's filter settings (:meth:`InsConfig.paper`), everything else default."""
        return cls(ins=InsConfig.paper())
