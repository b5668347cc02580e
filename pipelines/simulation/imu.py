"""Body-motion sensor models shared by the planar scenarios: IMU, odometry, truth poses.

Conventions: ``base_link`` x forward, y left, z up; planar motion with yaw about z.
The IMU measures in ``imu_link`` (aligned with ``base_link`` at its origin): angular
rate and specific force ``f = R^T (a - g)``, ``g = (0, 0, -g0)``, so a robot at rest
reads ``+g0`` on z. The local level frame is treated as inertial: Earth rotation
(7.3e-5 rad/s) and transport rate are below the gyro noise and are not simulated.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from formats.errors import ConfigError
from formats.records import Header, Imu, Odometry, Pose
from pipelines.simulation.base import NON_NEGATIVE, Limit

NS_PER_S = 1_000_000_000
START_NS = 1_700_000_000 * NS_PER_S  # 2023-11-14T22:13:20Z, first stamp of the planar scenarios
Message = tuple[str, int, Any]


def quat_from_yaw(yaw_rad: np.ndarray | float) -> np.ndarray:
    """Rotation about z as ``quat_xyzw``, ``(..., 4)``."""
    h = 0.5 * np.asarray(yaw_rad, dtype=float)
    z = np.zeros_like(h)
    return np.stack([z, z, np.sin(h), np.cos(h)], axis=-1)


def sample_times_ns(start_ns: int, rate_hz: float, duration_s: float) -> np.ndarray:
    """Sample stamps ``start_ns + round(k / rate)`` for every ``k`` with ``k / rate < duration``."""
    n = int(np.ceil(duration_s * rate_hz - 1e-9))
    return start_ns + np.round(np.arange(n) * (NS_PER_S / rate_hz)).astype(np.int64)


def split_tuple_options(cls: type, options: dict[str, Any], *, scenario: str) -> dict[str, Any]:
    """``--set key=a,b,c`` strings -> float tuples for the tuple-of-number fields of ``cls``.

    Raises:
        ConfigError: a string for a field that only takes typed values (nested tuples,
            dataclasses), or a number that does not parse.
    """
    out = dict(options)
    defaults = cls()
    for key, raw in options.items():
        default = getattr(defaults, key, None)
        if not isinstance(raw, str) or default is None or isinstance(default, (bool, int, float, str)):
            continue
        if not (isinstance(default, tuple) and all(isinstance(x, (int, float)) for x in default)):
            raise ConfigError(f"scenario {scenario}: option {key} cannot be given as text")
        try:
            value = tuple(float(x) for x in raw.split(","))
        except ValueError as err:
            raise ConfigError(f"scenario {scenario}: option {key}={raw!r}: expected "
                              f"{len(default)} comma-separated numbers") from err
        if len(value) != len(default):
            raise ConfigError(f"scenario {scenario}: option {key}={raw!r}: expected "
                              f"{len(default)} comma-separated numbers, got {len(value)}")
        out[key] = value
    return out


def merge_streams(*streams: Iterable[Message]) -> Iterator[Message]:
    """Lazily merge time-ordered ``(topic, log_ns, record)`` streams (ties keep argument order)."""
    return heapq.merge(*streams, key=lambda m: m[1])


def chunked(times_ns: np.ndarray, chunk: int = 2000) -> Iterator[np.ndarray]:
    """Consecutive slices of ``times_ns`` so per-sample work stays vectorised but bounded."""
    for i in range(0, times_ns.shape[0], chunk):
        yield times_ns[i:i + chunk]


def pose_records(topic: str, t_ns: np.ndarray, xyz: np.ndarray, yaw_rad: np.ndarray,
                 frame_id: str = "world") -> Iterator[Message]:
    """``PoseStamped`` truth of ``base_link`` (planar: yaw only), one per stamp."""
    q = quat_from_yaw(yaw_rad)
    for i, t in enumerate(t_ns.tolist()):
        yield topic, t, Pose(Header(t, frame_id), xyz[i].copy(), q[i].copy())


@dataclass
class PlanarOdometry:
    """Dead reckoning from measured forward speed and yaw rate (midpoint rule).

    The pose covariance grows as a random walk: per step ``(sigma_v dt)^2`` on x and
    y and ``(sigma_w dt)^2`` on yaw (a diagonal approximation, documented as such);
    the twist covariance is the per-sample measurement variance.
    """

    sigma_v_mps: float
    sigma_w_rads: float
    frame_id: str = "odom"
    child_frame_id: str = "base_link"
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    var_xy: float = 0.0
    var_yaw: float = 0.0
    last_ns: int | None = None

    def step(self, t_ns: int, v_mps: float, w_rads: float) -> Odometry:
        dt = 0.0 if self.last_ns is None else (t_ns - self.last_ns) / NS_PER_S
        self.last_ns = t_ns
        mid = self.yaw + 0.5 * w_rads * dt
        self.x += v_mps * dt * np.cos(mid)
        self.y += v_mps * dt * np.sin(mid)
        self.yaw += w_rads * dt
        self.var_xy += (self.sigma_v_mps * dt) ** 2
        self.var_yaw += (self.sigma_w_rads * dt) ** 2
        pose_cov = np.diag([self.var_xy, self.var_xy, 0.0, 0.0, 0.0, self.var_yaw])
        twist_cov = np.diag([self.sigma_v_mps**2, 0.0, 0.0, 0.0, 0.0, self.sigma_w_rads**2])
        return Odometry(Header(t_ns, self.frame_id), self.child_frame_id,
                        np.array([self.x, self.y, 0.0]), quat_from_yaw(self.yaw),
                        pose_cov, np.array([v_mps, 0.0, 0.0]), np.array([0.0, 0.0, w_rads]),
                        twist_cov)


@dataclass(frozen=True)
class ImuNoise:
    """Per-axis IMU errors at sample rate ``rate_hz``.

    Attributes:
        gyro_noise_rads: white noise std per sample (rad/s); density = std / sqrt(rate).
        gyro_bias_rads: std of the initial gyro bias (rad/s), fixed per run and axis.
        gyro_bias_walk_rads_sqrt_s: bias random walk (rad/s/sqrt(s)).
        accel_noise_ms2: white noise std per sample (m/s^2).
        accel_bias_ms2: std of the initial accelerometer bias (m/s^2).
        accel_bias_walk_ms2_sqrt_s: bias random walk (m/s^2/sqrt(s)).
    """

    gyro_noise_rads: float = 0.005
    gyro_bias_rads: float = 0.002
    gyro_bias_walk_rads_sqrt_s: float = 2e-5
    accel_noise_ms2: float = 0.05
    accel_bias_ms2: float = 0.05
    accel_bias_walk_ms2_sqrt_s: float = 5e-4

    # every error is a standard deviation (checked by base.parse_options)
    LIMITS: ClassVar[dict[str, Limit]] = {
        name: NON_NEGATIVE for name in (
            "gyro_noise_rads", "gyro_bias_rads", "gyro_bias_walk_rads_sqrt_s",
            "accel_noise_ms2", "accel_bias_ms2", "accel_bias_walk_ms2_sqrt_s")}

    @staticmethod
    def none() -> ImuNoise:
        return ImuNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class ImuErrors:
    """Stateful bias random walk + white noise, drawn chunk by chunk from one generator."""

    def __init__(self, noise: ImuNoise, rate_hz: float, rng: np.random.Generator) -> None:
        self.noise = noise
        self.dt_s = 1.0 / rate_hz
        self.rng = rng
        self.bias = np.concatenate([rng.normal(0.0, noise.gyro_bias_rads, 3),
                                    rng.normal(0.0, noise.accel_bias_ms2, 3)])

    def draw(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(n, 6)`` bias [gyro xyz, accel xyz] at each sample and ``(n, 6)`` white noise."""
        nz = self.noise
        walk = np.repeat([[nz.gyro_bias_walk_rads_sqrt_s] * 3 + [nz.accel_bias_walk_ms2_sqrt_s] * 3],
                         n, axis=0) * np.sqrt(self.dt_s)
        steps = self.rng.normal(0.0, 1.0, (n, 6)) * walk
        bias = self.bias + np.cumsum(steps, axis=0) - steps  # bias at sample k, then walk
        self.bias = bias[-1] + steps[-1]
        sig = np.array([nz.gyro_noise_rads] * 3 + [nz.accel_noise_ms2] * 3)
        return bias, self.rng.normal(0.0, 1.0, (n, 6)) * sig


def imu_record(t_ns: int, gyro_rads: np.ndarray, accel_ms2: np.ndarray, noise: ImuNoise,
               frame_id: str = "imu_link") -> Imu:
    """An ``Imu`` without orientation (``orientation_cov[0, 0] = -1``, REP 145)."""
    no_orientation = np.zeros((3, 3))
    no_orientation[0, 0] = -1.0
    return Imu(Header(t_ns, frame_id), np.array([0.0, 0.0, 0.0, 1.0]), no_orientation,
               gyro_rads, np.eye(3) * noise.gyro_noise_rads**2,
               accel_ms2, np.eye(3) * noise.accel_noise_ms2**2)
