"""The covariance of the odometry's dead-reckoned pose, so the odometry-frame line map carries it.

The tracker's features live in the vehicle frame; the line map (``segments_world.*``, the
``*_world`` columns of ``tracks.parquet``) places them with the dead-reckoned odometry pose
(x, y, ψ), which drifts without bound. A world-frame line is only as certain as that pose, so
its covariance is ``J_l C J_lᵀ + J_p Σ_p J_pᵀ`` (:func:`pipelines.lines.scoring.line_to_world`).

Error model of wheel odometry (the usual one: Borenstein & Feng 1996's systematic errors plus a
white part), per interval of Δt with reported V_R, θ̇_R:

- white noise on the interval means, densities N_V (m/s/√Hz) and N_θ̇ (rad/s/√Hz): variance
  N² / Δt each;
- three random constants, drawn once per run: the distance scale error s_V (wheel radius),
  the turn scale error s_θ̇ (wheel base) and the curvature drift k (rad per metre: unequal wheel
  radii turn a straight drive into an arc). The true twist is then
  ``V = V_R − s_V V_R − n_V``, ``θ̇ = θ̇_R − s_θ̇ θ̇_R − k V_R − n_θ̇`` (first order).

State ``z = (δx, δy, δψ, s_V, s_θ̇, k)``; one interval (the unicycle of eq. 2–4,
:func:`~pipelines.lines.model.motion_increment`):

``Φ = [[F, −G B], [0, I]]``, ``F = ∂(pose ⊕ Δ)/∂pose``, ``G = R(ψ) ∂Δ/∂(V_R, θ̇_R)``,
``B = [[V_R, 0, 0], [0, θ̇_R, V_R]]``, ``Q = G diag(N_V², N_θ̇²) Gᵀ / Δt``;
``P ← Φ P Φᵀ + Q`` (pose block only for Q). The pose starts exact (it defines the odometry
frame), the constants with their variances and no correlation.
"""

from __future__ import annotations

import math

import numpy as np

from pipelines.lines.model import motion_increment, motion_jacobian


class DeadReckoningCovariance:
    """Propagates the dead-reckoned pose's covariance interval by interval.

    Args:
        noise_v: N_V, white speed noise density, m/s/√Hz.
        noise_omega: N_θ̇, white yaw-rate noise density, rad/s/√Hz.
        scale_sigma: σ of the distance scale error s_V (fraction).
        yaw_scale_sigma: σ of the turn scale error s_θ̇ (fraction).
        drift_sigma_radpm: σ of the curvature drift k, rad/m.
    """

    def __init__(self, noise_v: float, noise_omega: float, scale_sigma: float,
                 yaw_scale_sigma: float, drift_sigma_radpm: float) -> None:
        self._n2 = np.array([noise_v ** 2, noise_omega ** 2])
        self.P = np.zeros((6, 6))
        self.P[3:, 3:] = np.diag([scale_sigma ** 2, yaw_scale_sigma ** 2,
                                  drift_sigma_radpm ** 2])

    @property
    def pose_cov(self) -> np.ndarray:
        """``(3, 3)`` covariance of (x, y, ψ) in the odometry frame (m², m rad, rad²)."""
        return self.P[:3, :3].copy()

    def step(self, pose: np.ndarray, v: float, w: float, dt_s: float) -> None:
        """One interval from ``pose`` (x, y, ψ; the pose before it) at ``(v, w)`` for ``dt_s``."""
        if not dt_s > 0.0:
            return
        F, G = step_jacobians(pose, v, w, dt_s)
        B = np.array([[v, 0.0, 0.0], [0.0, w, v]])
        Phi = np.eye(6)
        Phi[:3, :3] = F
        Phi[:3, 3:] = -G @ B
        P = Phi @ self.P @ Phi.T
        P[:3, :3] += (G * (self._n2 / dt_s)) @ G.T
        self.P = 0.5 * (P + P.T)


def step_jacobians(pose: np.ndarray, v: float, w: float,
                   dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``F = ∂(pose ⊕ Δ)/∂pose`` (3×3) and ``G = ∂(pose ⊕ Δ)/∂(V_R, θ̇_R)`` (3×2) of one
    unicycle interval (:func:`pipelines.lines.motion.compose_planar`)."""
    dx, dy, _ = motion_increment(v, w, dt_s)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    F = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return F, R @ motion_jacobian(v, w, dt_s)
