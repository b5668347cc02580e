"""The IMU yaw check (``pipelines/gps_slam/imu_check.py``) on constructed drives: the turn
recovered, a constant gravity leak ignored, no verdict for a robot that never accelerates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipelines.gps_slam.imu_check import ImuYawCheck
from pipelines.lie import matrix_to_rpy, pose_from_xyz_rpy


def _drive(check: ImuYawCheck, yaw_deg: float, seconds: float = 60.0, leak=(0.0, 0.0),
           accel: bool = True, seed: int = 0) -> None:
    """A robot weaving and changing speed (odometry at 50 Hz, IMU at 100 Hz, noisy), its IMU
    turned by ``yaw_deg`` about z; ``leak``: a constant tilt's gravity in the IMU's x, y."""
    rng = np.random.default_rng(seed)
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    R_ib = np.array([[c, s], [-s, c]])  # body -> IMU axes
    for k in range(int(seconds * 100)):
        t = k * 0.01
        v = 1.0 + (0.5 * math.sin(0.7 * t) if accel else 0.0)
        dv = 0.35 * math.cos(0.7 * t) if accel else 0.0
        w = 0.3 * math.sin(0.4 * t) if accel else 0.0
        a_body = np.array([dv, v * w])
        f = R_ib @ a_body + np.asarray(leak) + rng.normal(0, 0.05, 2)
        check.imu(np.array([f[0], f[1], 9.81]))
        if k % 2 == 0:
            check.twist(int(t * 1e9), v + rng.normal(0, 0.005), w + rng.normal(0, 0.005))
        if check.done:
            return


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, -90.0, 180.0])
def test_the_turn_is_recovered_whatever_the_constant_gravity_leak(yaw_deg: float) -> None:
    check = ImuYawCheck()
    _drive(check, yaw_deg, leak=(0.3, -0.2))
    res = check.result
    assert check.done and res is not None and res.agreement > 0.9
    err = (res.yaw_deg - yaw_deg + 180.0) % 360.0 - 180.0
    assert abs(err) < 2.0
    assert (check.turned(20.0) is None) == (abs(yaw_deg) <= 20.0)


def test_a_robot_that_never_accelerates_gets_no_verdict() -> None:
    check = ImuYawCheck()
    _drive(check, 90.0, seconds=30.0, accel=False)
    assert check.result is None and check.turned(20.0) is None


def test_matrix_to_rpy_inverts_pose_from_xyz_rpy() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        rpy = rng.uniform([-math.pi, -1.5, -math.pi], [math.pi, 1.5, math.pi])
        R = pose_from_xyz_rpy([0, 0, 0, *rpy])[:3, :3]
        np.testing.assert_allclose(matrix_to_rpy(R), rpy, atol=1e-9)
