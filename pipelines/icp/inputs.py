"""Body-frame inputs (ω, µ) for the filters, and their noise densities.

Sources, in the order a pipeline should prefer them:

- ``nav_msgs/Odometry`` twist (:func:`from_odometry`): ``twist.angular``, ``twist.linear`` as is
  (ROS puts the twist in ``child_frame_id``, i.e. the body).
- Wheel encoder counts (:func:`from_wheel_counts`, paper §V-A): mean count increment / κ1 gives µ_x,
  the count difference / (κ1 κ2) gives ω_z; µ = (µ_x, 0, 0), ω = (0, 0, ω_z).
- An IMU gyro (:func:`from_imu_gyro`) replaces ω when present (rotated into the body frame).
- Nothing (a handheld camera): :func:`constant_velocity` — the last estimated body twist, held
  constant, with the random-walk noise of :func:`constant_velocity_psd`.
"""

from __future__ import annotations

import numpy as np

from formats.errors import PipelineError
from formats.records import Imu, Odometry
from pipelines import lie


def from_odometry(odom: Odometry) -> tuple[np.ndarray, np.ndarray]:
    """``(omega, mu)`` ``(3,)`` rad/s and m/s, body frame, from an Odometry twist."""
    return np.asarray(odom.angular, dtype=np.float64), np.asarray(odom.linear, dtype=np.float64)


def from_wheel_counts(
    d_left_counts: float, d_right_counts: float, dt_s: float, kappa1_counts_per_m: float, kappa2_track_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(omega, mu)`` from encoder count increments over ``dt_s`` (paper §V-A).

    ``µ_x = (Δn_L + Δn_R) / (2 κ1 dt)``, ``ω_z = (Δn_R − Δn_L) / (κ1 κ2 dt)`` (left wheel at +y,
    counter-clockwise positive).

    Raises:
        PipelineError: if ``dt_s`` is not positive.
    """
    if not dt_s > 0.0:
        raise PipelineError(f"wheel encoders: the count interval must be > 0 s, got {dt_s}")
    mu_x = (d_left_counts + d_right_counts) / (2.0 * kappa1_counts_per_m * dt_s)
    omega_z = (d_right_counts - d_left_counts) / (kappa1_counts_per_m * kappa2_track_m * dt_s)
    return np.array([0.0, 0.0, omega_z]), np.array([mu_x, 0.0, 0.0])


def from_imu_gyro(imu: Imu, R_body_imu: np.ndarray | None = None) -> np.ndarray:
    """Body-frame angular rate ``(3,)`` rad/s from an IMU gyro (``R_body_imu`` rotates it in)."""
    w = np.asarray(imu.angular_velocity, dtype=np.float64)
    return w if R_body_imu is None else np.asarray(R_body_imu, dtype=np.float64) @ w


def wheel_noise_psd(
    sigma_mu_x_mps: float, sigma_omega_z_radps: float, off_axis_ratio: float, rate_hz: float
) -> np.ndarray:
    """``Q_psd`` (6, 6) of wheel odometry per the paper: on-axis variances σ², off-axis ``ratio·σ²``.

    ``diag(cov ν_µ) = σ_µx² (1, r, r)``, ``diag(cov ν_ω) = σ_ωz² (r, r, 1)``; the stds are per
    sample at ``rate_hz``, so the density is ``σ² / rate_hz``. Order (ν_ω, ν_µ).
    """
    r = off_axis_ratio
    var = np.array([r, r, 1.0]) * sigma_omega_z_radps**2
    var_mu = np.array([1.0, r, r]) * sigma_mu_x_mps**2
    return np.diag(np.concatenate([var, var_mu]) / rate_hz)


def constant_velocity(T_prev: np.ndarray, T_curr: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Body twist ``(omega, mu)`` that moves ``T_prev`` to ``T_curr`` in ``dt_s`` (held for the next step).

    Raises:
        PipelineError: if ``dt_s`` is not positive.
    """
    if not dt_s > 0.0:
        raise PipelineError(f"constant-velocity prediction: dt must be > 0 s, got {dt_s}")
    xi = lie.se3_log(lie.pose_inv(T_prev) @ T_curr) / dt_s
    return xi[:3], xi[3:]


def constant_velocity_psd(sigma_omega_radps: float, sigma_mu_mps: float, dt_s: float) -> np.ndarray:
    """``Q_psd`` (6, 6) for a constant-velocity prediction over steps of ``dt_s``.

    The held twist is taken to be wrong by a zero-mean error with std ``sigma_omega_radps`` /
    ``sigma_mu_mps`` on each axis, fresh each step; the pose increment error over ``dt_s`` then
    has covariance ``σ² dt²``, i.e. a density ``σ² dt`` (isotropic on each block).
    """
    return np.diag([sigma_omega_radps**2 * dt_s] * 3 + [sigma_mu_mps**2 * dt_s] * 3)
