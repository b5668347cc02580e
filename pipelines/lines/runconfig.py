"""What ``scanloc run --pipeline lines`` uses beside the tracker's own parameters.

The tracker (:class:`~pipelines.lines.config.LinesConfig`) is the table ``tracker``; everything
else here says where its inputs come from: the vehicle motion (``/odom`` or wheel encoders), the
head angle (a ``JointState``, a dynamic transform, or none for a fixed scanner), the sensor's
offsets (TF, or these keys), the true segments to score against and which scans to draw.
"""

from __future__ import annotations

import math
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
)
from pipelines.lines.config import LinesConfig

ODOMETRY_SOURCES = ("auto", "odom", "wheel_encoders", "none")
ODOM_TWIST_MODES = ("instant", "interval")
HEAD_MODES = ("auto", "joint", "tf", "fixed")
MAX_PLOT_SCANS = 12  # scan figures drawn at most (each is a two-panel figure)


@dataclass(frozen=True)
class LinesRunConfig:
    """Everything the run uses; ``tracker`` holds the line tracker's parameters.

    Attributes:
        tracker: gates, bootstrap, track management and noise models (:class:`LinesConfig`,
            ``docs/lines.md``).
        odometry: where V_R and θ̇_R come from: ``auto`` (``/odom`` when the log has it, else
            wheel encoders), ``odom`` (``nav_msgs/Odometry`` twist, body frame) or
            ``wheel_encoders`` (``JointState`` cumulative counts of the joints ``*left*`` and
            ``*right*``, with κ1, κ2) or ``none`` (a still platform, e.g. a scanner on a tripod
            or a parked robot: no odometry is read, the vehicle does not move, the dead-reckoned
            pose stays at the origin with no covariance). Each scan gets the time average over
            the span from the previous scan's last sample to its own last sample.
        odom_twist: what the twist of an ``Odometry`` message stamped t_i holds: ``instant``
            (the velocity at t_i, the message's definition: between two messages the twist is
            interpolated linearly, so the interval (t_{i−1}, t_i] gets the mean of the two) or
            ``interval`` (the mean velocity over (t_{i−1}, t_i], as a driver that differences
            wheel encoders publishes it, and the ``laser-building`` simulator: that interval
            gets it exactly; read as ``instant`` it lags by half a message period, e.g. 0.01 rad
            of heading at 1 rad/s and 50 Hz).
        odom_noise_v, odom_noise_omega: the odometry's white noise densities N_V (m/s/√Hz) and
            N_θ̇ (rad/s/√Hz), and
        odom_scale_sigma, odom_yaw_scale_sigma, odom_drift_sigma_radpm: σ of its systematic
            errors (random constants per run): distance scale (fraction; wheel radius), turn
            scale (fraction; wheel base) and curvature drift (rad per metre driven; unequal
            wheel radii). Only the odometry-frame line map uses them: its covariance includes
            the dead-reckoned pose's (``pipelines/lines/deadreckoning.py``). The defaults are a
            calibrated differential drive's (2 %, 2 %, 0.002 rad/m; 1e-3 white); set them from
            your robot's calibration residuals.
        kappa1_counts_per_m: encoder counts per metre of wheel travel (κ1); 1 / wheel radius for
            wheel joints in radians (at the default, positions that are not whole counts stop the
            run naming this key).
        kappa2_track_m: distance between the wheels (κ2), m.
        wheel_signs: (left, right) direction of each side's counts: 1 counts up rolling forward,
            −1 down (a mirrored motor or joint axis). ``None`` (the default): both count up, and
            a robot that seems to spin in place through its first 2 m of wheel travel stops the
            run naming this key (``[1, 1]`` set explicitly is not checked).
        head: the head angle θ_h per sample: ``auto`` (``joint`` when the log has a head
            ``JointState`` (role ``head_joints``), else ``tf`` when the chain ``body_frame`` ->
            the scan's frame holds a dynamic transform, else ``fixed``), ``joint`` (the joint
            angle, interpolated at each sample's time, plus the mount's yaw), ``tf`` (the yaw of
            ``body_frame`` -> ``head_frame`` at each sample's time) or ``fixed`` (an ordinary 2-D
            scanner: θ_h is the scanner's constant mounting yaw, the head model is off).
        head_joint: the joint of the head ``JointState``; empty: the only joint, else the one
            whose name contains ``head``.
        head_mount_frame: the frame the head turns in (its rotation axis is its origin's z
            axis): ``base_link`` -> this frame gives l, e and the zero direction of the joint.
        head_frame: the turning head's frame (``head_frame`` -> the scan's frame gives r₀, φ₀).
        body_frame: the vehicle frame the features are expressed in.
        sensor_l_m, sensor_e_m: the head axis (fixed scanner: the scanner) ahead of and to the
            left of ``body_frame``, m; ``none``: from TF (else 0, with a note).
        sensor_r0_m, sensor_phi0_rad: O_p (where the beams leave) seen from the head axis: its
            distance r₀ and the direction φ₀ from O_p to the axis in the head frame (Pears 2000
            eq. 15–19, ``docs/lines.md``); ``none``: from TF (else 0: O_p on the axis).
        sensor_yaw_rad: the head's zero direction (fixed scanner: its mounting yaw) in
            ``body_frame``, rad; ``none``: from TF (else 0, facing forward).
        sensor_upside_down: a fixed scanner mounted upside down (its z axis down in
            ``body_frame``: its beam angles turn the other way there); ``none``: from TF (else
            upright).
        segments: true segments to score against (``.segments.json``, world frame); ``none``:
            ``<log stem>.segments.json`` beside the log when it exists.
        plot_scans: scan indices (0 = first scan) drawn with their samples, gates and
            segments; empty: four scans spread over the run.
        max_beams: a LaserScan with more samples than this is refused as bad data.
        motion_wait_s: a scan waits (message time) this long after its last sample for the
            odometry and head angle to cover it; then it is processed with the last values held
            (counted as ``scans_motion_extrapolated``).
        score_every: score one scan in this many against the true segments (the ray cast costs
            about as much as the tracker on a 721-beam scan in a large building).
    """

    tracker: LinesConfig = field(default_factory=LinesConfig)
    odometry: str = "auto"
    odom_twist: str = "instant"
    odom_noise_v: float = 1e-3
    odom_noise_omega: float = 1e-3
    odom_scale_sigma: float = 0.02
    odom_yaw_scale_sigma: float = 0.02
    odom_drift_sigma_radpm: float = 0.002
    kappa1_counts_per_m: float = 3260.0
    kappa2_track_m: float = 0.60
    wheel_signs: tuple[int, int] | None = None
    head: str = "auto"
    head_joint: str = ""
    head_mount_frame: str = "sensor_mount"
    head_frame: str = "sensor_head"
    body_frame: str = "base_link"
    sensor_l_m: float | None = None
    sensor_e_m: float | None = None
    sensor_r0_m: float | None = None
    sensor_phi0_rad: float | None = None
    sensor_yaw_rad: float | None = None
    sensor_upside_down: bool | None = None
    segments: str | None = None
    plot_scans: tuple[int, ...] = ()
    max_beams: int = 16384
    motion_wait_s: float = 0.5
    score_every: int = 1

    def __post_init__(self) -> None:
        check_fields(self, {
            "tracker": Rule("config", cls=LinesConfig),
            "odometry": choice(*ODOMETRY_SOURCES),
            "odom_twist": choice(*ODOM_TWIST_MODES),
            "odom_noise_v": number(ge=0),
            "odom_noise_omega": number(ge=0),
            "odom_scale_sigma": number(ge=0, le=1),
            "odom_yaw_scale_sigma": number(ge=0, le=1),
            "odom_drift_sigma_radpm": number(ge=0, le=10),
            "kappa1_counts_per_m": number(gt=0),
            "kappa2_track_m": number(gt=0),
            "wheel_signs": optional(signs(2)),
            "head": choice(*HEAD_MODES),
            "head_joint": Rule("any"),
            "head_mount_frame": Rule("text"),
            "head_frame": Rule("text"),
            "body_frame": Rule("text"),
            "sensor_l_m": optional(number(ge=-100, le=100)),
            "sensor_e_m": optional(number(ge=-100, le=100)),
            "sensor_r0_m": optional(number(ge=0, le=100)),
            "sensor_phi0_rad": optional(number(ge=-2 * math.pi, le=2 * math.pi)),
            "sensor_yaw_rad": optional(number(ge=-2 * math.pi, le=2 * math.pi)),
            "sensor_upside_down": optional(Rule("bool")),
            "segments": optional(Rule("text")),
            "plot_scans": Rule("any"),
            "max_beams": integer(ge=2, le=1_000_000),
            "motion_wait_s": number(gt=0, le=60),
            "score_every": integer(ge=1),
        })
        if not isinstance(self.head_joint, str):
            raise config_error("head_joint", f"expected a joint name (text), got {self.head_joint!r}")
        scans = self.plot_scans
        if not isinstance(scans, tuple) or not all(
                isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in scans):
            raise config_error("plot_scans", f"expected a list of scan indices >= 0, got {scans!r}")
        if len(scans) > MAX_PLOT_SCANS:
            raise config_error("plot_scans", f"at most {MAX_PLOT_SCANS} scans, got {len(scans)}")

    @classmethod
    def paper(cls) -> LinesRunConfig:
        """The paper's sensor: range σ from the intensity (Appendix B), the head model on."""
        return cls(tracker=LinesConfig(range_sigma="intensity"), head="joint")

    @classmethod
    def planar(cls) -> LinesRunConfig:
        """An ordinary fixed 2-D scanner (SICK, Hokuyo: 180–360°, 0.25–1° steps, metres of
        range): the head model off, a fixed range σ of 2 cm (``tracker.sigma_fixed_m``)."""
        return cls(tracker=LinesConfig(range_sigma="fixed"), head="fixed")
