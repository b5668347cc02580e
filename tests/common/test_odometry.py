"""``pipelines.common.odometry.OdometryTwist``: Odometry messages whose twist is all zero while
their pose moves get the body twist from consecutive poses."""

from __future__ import annotations

import dataclasses

import numpy as np

from formats import records as r
from pipelines import lie
from pipelines.common.odometry import OdometryTwist

S = 10**9


def _odom(t_ns: int, T: np.ndarray, omega=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0)) -> r.Odometry:
    return r.Odometry(r.Header(t_ns, "odom"), "base_link", T[:3, 3].copy(),
                      lie.matrix_to_quat(T[:3, :3]), np.zeros((6, 6)), np.asarray(v, float),
                      np.asarray(omega, float), np.zeros((6, 6)))


def test_a_zero_twist_on_a_moving_pose_is_the_twist_between_the_poses() -> None:
    """A constant body twist (an arc with climb and roll rate) sampled at 20 Hz: the twist from
    each pair of poses is that twist (exact for a constant twist: the SE(3) log)."""
    xi = np.array([0.02, -0.01, 0.4, 1.2, 0.05, 0.03])  # rad/s, m/s
    twists = OdometryTwist()
    got = [twists.twist(k * S // 20, _odom(k * S // 20, lie.se3_exp(xi * k / 20)))
           for k in range(40)]
    assert not got[0].from_pose and not np.any(got[0].v)  # nothing to difference yet
    for k, tw in enumerate(got[1:], start=1):
        assert tw.from_pose and tw.t_prev_ns == (k - 1) * S // 20
        np.testing.assert_allclose(np.r_[tw.omega, tw.v], xi, atol=1e-9)
    assert twists.from_pose == 39


def test_a_published_twist_a_standing_robot_and_a_bad_pose_are_left_as_they_are() -> None:
    Rz = lie.so3_exp(np.array([0.0, 0.0, 0.3]))
    twists = OdometryTwist()
    T = lie.pose(Rz, np.array([1.0, 2.0, 0.0]))
    still = [twists.twist(k * S, _odom(k * S, T)) for k in range(3)]  # not moving
    assert not any(tw.from_pose for tw in still) and not np.any(still[-1].v)
    moved = lie.pose(Rz, np.array([1.5, 2.0, 0.0]))
    published = twists.twist(3 * S, _odom(3 * S, moved, omega=(0, 0, 0.1), v=(0.5, 0, 0)))
    assert not published.from_pose and published.v[0] == 0.5 and published.omega[2] == 0.1
    bad = dataclasses.replace(_odom(4 * S, moved), quat_xyzw=np.zeros(4))
    assert not twists.twist(4 * S, bad).from_pose
    huge = dataclasses.replace(_odom(4 * S + 1, moved), quat_xyzw=np.full(4, 1e300))
    with np.errstate(over="raise"):  # a corrupt, finite quaternion: not a pose, no overflow
        assert not twists.twist(4 * S + 1, huge).from_pose
    again = twists.twist(5 * S, _odom(5 * S, lie.pose(Rz, np.array([2.0, 2.0, 0.0]))))
    assert again.from_pose and again.t_prev_ns == 3 * S  # from the last good pose, over 2 s
    np.testing.assert_allclose(again.v, Rz.T @ np.array([0.5, 0.0, 0.0]) / 2.0, atol=1e-12)
    np.testing.assert_allclose(again.omega, 0.0, atol=1e-12)
    assert twists.from_pose == 1


def test_a_pose_that_jumps_with_a_zero_twist_is_a_data_error_and_the_next_interval_is_fine() -> None:
    import pytest

    from formats.errors import DataError

    twists = OdometryTwist()
    twists.twist(0, _odom(0, lie.pose(np.eye(3), np.array([50.0, 0.0, 0.0]))))
    with pytest.raises(DataError, match="reset of the odometry"):
        twists.twist(S // 50, _odom(S // 50, lie.pose(np.eye(3), np.zeros(3))))  # back to 0
    tw = twists.twist(2 * S // 50, _odom(2 * S // 50, lie.pose(np.eye(3), [0.01, 0.0, 0.0])))
    np.testing.assert_allclose(tw.v, [0.5, 0.0, 0.0], atol=1e-9)  # from the reset pose on
