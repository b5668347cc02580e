"""Synthetic trajectories shared by the evaluation tests."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from formats.records import Trajectory


def make_traj(n: int = 400, rate_hz: float = 50.0, t0_ns: int = 1_700_000_000_000_000_000) -> Trajectory:
    """A smooth 3-D path with varied rotation (a wobbling loop), ``n`` poses."""
    t = np.arange(n) / rate_hz
    xyz = np.stack([2.0 * np.cos(0.3 * t) + 0.1 * t, 1.5 * np.sin(0.4 * t),
                    0.3 * np.sin(0.7 * t)], axis=1)
    rpy = np.stack([0.1 * np.sin(0.9 * t), 0.15 * np.cos(0.5 * t), 0.6 * t], axis=1)
    quat = Rotation.from_euler("xyz", rpy).as_quat()
    t_ns = t0_ns + np.round(t * 1e9).astype(np.int64)
    return Trajectory(t_ns=t_ns, xyz=xyz, quat_xyzw=quat)


def perturb(traj: Trajectory, seed: int, sigma_m: float = 0.05, sigma_rad: float = 0.02
            ) -> Trajectory:
    """A noisy copy (Gaussian position noise, rotation-vector noise), seeded."""
    rng = np.random.default_rng(seed)
    xyz = traj.xyz + rng.normal(0.0, sigma_m, traj.xyz.shape)
    rot = Rotation.from_quat(traj.quat_xyzw) * Rotation.from_rotvec(
        rng.normal(0.0, sigma_rad, traj.xyz.shape))
    return Trajectory(t_ns=traj.t_ns.copy(), xyz=xyz, quat_xyzw=rot.as_quat())


def transform(traj: Trajectory, rot: Rotation, t: np.ndarray, scale: float = 1.0) -> Trajectory:
    """``x -> scale R x + t`` applied to the world frame of ``traj``."""
    xyz = scale * rot.apply(traj.xyz) + t
    q = (rot * Rotation.from_quat(traj.quat_xyzw)).as_quat()
    return Trajectory(t_ns=traj.t_ns.copy(), xyz=xyz, quat_xyzw=q, cov=traj.cov,
                      cov_order=traj.cov_order, cov_frame=traj.cov_frame)


@pytest.fixture
def gt_traj() -> Trajectory:
    return make_traj()
