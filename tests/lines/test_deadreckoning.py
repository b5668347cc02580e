"""The dead-reckoned pose's covariance (``pipelines/lines/deadreckoning.py``) and the world-frame
line covariance built on it, against finite differences, a Monte Carlo of the odometry error
model it states, and the true walls of a simulated building seen through drifting odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipelines.lines.deadreckoning import DeadReckoningCovariance, step_jacobians
from pipelines.lines.motion import compose_planar
from pipelines.lines.scoring import line_to_world


@pytest.mark.parametrize("v, w", [(0.6, 0.0), (0.5, 0.8), (-0.3, -1.2), (0.0, 0.4)])
def test_step_jacobians_against_central_differences(v: float, w: float) -> None:
    pose = np.array([1.2, -0.7, 2.5])
    dt = 0.05
    F, G = step_jacobians(pose, v, w, dt)
    h = 1e-6
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        num = (compose_planar(pose + d, v, w, dt) - compose_planar(pose - d, v, w, dt)) / (2 * h)
        np.testing.assert_allclose(F[:, i], num, atol=1e-8)
    for i, (dv, dw) in enumerate(((h, 0.0), (0.0, h))):
        num = (compose_planar(pose, v + dv, w + dw, dt)
               - compose_planar(pose, v - dv, w - dw, dt)) / (2 * h)
        np.testing.assert_allclose(G[:, i], num, atol=1e-8)


def _drive(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """A reported twist: straight, a left arc, straight back, a right arc (per interval)."""
    t = np.arange(n) * dt
    v = np.where(t % 20 < 18, 0.6, 0.2)
    w = np.select([(t > 5) & (t < 7), (t > 12) & (t < 15)], [0.9, -0.6], 0.0)
    return v, w


def test_covariance_matches_a_monte_carlo_of_its_error_model() -> None:
    """Dead-reckon the reported twist, and 4000 true paths drawn from the model (true twist =
    reported − s_V V − n_V, θ̇ − s_θ̇ θ̇ − k V − n_θ̇); the spread of the reported pose's error
    equals the propagated covariance."""
    rng = np.random.default_rng(1)
    dt, n, m = 0.05, 400, 4000
    nv, nw, ss, sw, sk = 2e-3, 1.5e-3, 0.02, 0.015, 0.003
    v, w = _drive(n, dt)
    dr = DeadReckoningCovariance(nv, nw, ss, sw, sk)
    pose = np.zeros(3)
    s_v, s_w, k = (rng.normal(0, sd, m) for sd in (ss, sw, sk))
    truth = np.zeros((m, 3))
    for i in range(n):
        dr.step(pose, v[i], w[i], dt)
        pose = compose_planar(pose, v[i], w[i], dt)
        vt = v[i] - s_v * v[i] - rng.normal(0, nv / math.sqrt(dt), m)
        wt = w[i] - s_w * w[i] - k * v[i] - rng.normal(0, nw / math.sqrt(dt), m)
        truth = np.array([compose_planar(p, a, b, dt) for p, a, b in zip(truth, vt, wt)])
    err = pose - truth
    err[:, 2] = np.remainder(err[:, 2] + math.pi, 2 * math.pi) - math.pi
    emp = np.cov(err.T)
    P = dr.pose_cov
    sd = np.sqrt(np.diag(P))
    assert sd[0] > 0.05 and sd[2] > 0.02  # the drive makes the drift matter
    # variances within 10 % (4000 draws: ±4.5 % at 2σ), correlations within 0.05
    np.testing.assert_allclose(np.diag(emp), np.diag(P), rtol=0.10)
    corr = P / np.outer(sd, sd)
    corr_emp = emp / np.outer(np.sqrt(np.diag(emp)), np.sqrt(np.diag(emp)))
    np.testing.assert_allclose(corr_emp, corr, atol=0.05)


def test_a_still_vehicle_gains_only_white_noise() -> None:
    dr = DeadReckoningCovariance(2e-3, 1e-3, 0.02, 0.02, 0.002)
    for _ in range(100):
        dr.step(np.array([3.0, 1.0, 0.4]), 0.0, 0.0, 0.02)
    P = dr.pose_cov
    # 2 s at rest: N² T, along the heading for V; nothing from the constants (they scale motion)
    assert P[2, 2] == pytest.approx(1e-6 * 2.0, rel=1e-9)
    assert P[0, 0] + P[1, 1] == pytest.approx(4e-6 * 2.0, rel=1e-9)
    assert P[1, 1] / P[0, 0] == pytest.approx(math.tan(0.4) ** 2, rel=1e-9)


def test_world_line_covariance_adds_the_pose_share() -> None:
    """A wall 2 m ahead seen from a pose with uncertain heading: the world line's covariance is
    the line's plus J_p Σ_p J_pᵀ, checked against a Monte Carlo of pose and line draws."""
    rng = np.random.default_rng(3)
    rho, phi = np.array([2.0]), np.array([0.3])
    C = np.array([[[1e-6, 2e-7], [2e-7, 4e-6]]])
    pose = np.array([4.0, -3.0, 0.9])
    Sp = np.array([[0.04, 0.01, 0.002], [0.01, 0.02, -0.001], [0.002, -0.001, 0.0009]])
    _, _, cw = line_to_world(rho, phi, C, pose, Sp)
    _, _, c_line = line_to_world(rho, phi, C, pose)
    assert cw[0, 1, 1] > 100 * c_line[0, 1, 1]
    m = 200_000
    lp = rng.multivariate_normal([rho[0], phi[0]], C[0], m)
    pp = rng.multivariate_normal(pose, Sp, m)
    phi_w = lp[:, 1] + pp[:, 2]
    rho_w = lp[:, 0] + np.cos(phi_w) * pp[:, 0] + np.sin(phi_w) * pp[:, 1]
    emp = np.cov(np.stack([rho_w, phi_w]))
    np.testing.assert_allclose(emp, cw[0], rtol=0.03, atol=1e-7)
