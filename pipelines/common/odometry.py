"""The body twist of ``nav_msgs/Odometry`` messages, shared by the pipelines that read them.

An Odometry message carries a pose (``header.frame_id`` → ``child_frame_id``) and a twist in the
child (body) frame. Many publishers fill only the pose — visual odometry, scan matchers, some
robot drivers — and leave the twist all zero: read as it is, the robot stands still however far
its pose moves, and a run makes a wrong trajectory without a word. :class:`OdometryTwist` takes
the twist as published unless it is exactly zero in all six components while the pose moved
since the previous message; then it is the mean body twist over the interval between the two
poses, ``ξ = log(T_prev⁻¹ T) / Δt`` (rotation, translation; ``pipelines.lie.se3_log``), and it
says so (``from_pose``): a caller applies it to that interval, not from this message on. A pose
that jumps (an odometry reset) gives a twist beyond the wheels' plausibility limits: a
``DataError`` for that message (skipped with ``--skip-bad``), the next interval starting from
the new pose.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from dataclasses import dataclass

import numpy as np

from formats import records as r
from formats.errors import DataError
from pipelines import lie
from pipelines.common.wheels import MAX_RATE_RADPS, MAX_SPEED_MPS

MOVED_M = 1e-6  # a pose change beyond these is motion (below: a robot standing still)
MOVED_RAD = 1e-6


@dataclass(frozen=True)
class Twist:
    """A body twist: ``omega`` (3,) rad/s, ``v`` (3,) m/s. ``from_pose``: the mean over
    ``[t_prev_ns, t_ns]`` from two poses (the message's twist was all zero)."""

    omega: np.ndarray
    v: np.ndarray
    from_pose: bool = False
    t_prev_ns: int = 0


class OdometryTwist:
    """Odometry messages in time order in, their body twists out (see the module docstring);
    ``from_pose`` counts the twists taken from the poses."""

    def __init__(self) -> None:
        self._last: tuple[int, np.ndarray] | None = None  # (t_ns, T_parent_child)
        self.from_pose = 0

    def twist(self, t_ns: int, rec: r.Odometry) -> Twist:
        omega = np.asarray(rec.angular, dtype=np.float64)
        v = np.asarray(rec.linear, dtype=np.float64)
        T = _pose(rec)
        last, self._last = self._last, (int(t_ns), T) if T is not None else self._last
        if np.any(omega) or np.any(v) or T is None or last is None or t_ns <= last[0]:
            return Twist(omega, v)
        xi = lie.se3_log(lie.pose_inv(last[1]) @ T)
        if np.linalg.norm(xi[:3]) <= MOVED_RAD and np.linalg.norm(xi[3:]) <= MOVED_M:
            return Twist(omega, v)  # standing still: the zero twist is right
        dt = (t_ns - last[0]) * 1e-9
        omega, v = xi[:3] / dt, xi[3:] / dt
        if not (np.abs(v).max() <= MAX_SPEED_MPS and np.abs(omega).max() <= MAX_RATE_RADPS):
            raise DataError(f"odometry pose moved {np.linalg.norm(xi[3:]):.3g} m and "
                            f"{np.linalg.norm(xi[:3]):.3g} rad in {dt:.3g} s with a zero twist "
                            "(a reset of the odometry?): not a plausible motion")
        self.from_pose += 1
        return Twist(omega, v, True, last[0])

    def report(self, counts: MutableMapping[str, int], notes: list[str]) -> None:
        """Put ``odometry_twist_from_pose`` in a run's ``counts`` and a note in its ``notes``
        when any twist was taken from the poses."""
        n = self.from_pose
        if n:
            counts["odometry_twist_from_pose"] = n
            notes.append(f"{n} Odometry messages had an all-zero twist while their pose moved (a "
                         "publisher that fills only the pose): their body twist was taken from "
                         "consecutive poses (counts.odometry_twist_from_pose)")


def _pose(rec: r.Odometry) -> np.ndarray | None:
    """``T_parent_child`` (4, 4) of the message, ``None`` for a pose that is not one."""
    p = np.asarray(rec.position, dtype=np.float64)
    q = np.asarray(rec.quat_xyzw, dtype=np.float64)
    # |q_i| ≤ 2 first: the norm of a huge (corrupt) quaternion would overflow
    if not (np.all(np.isfinite(p)) and np.all(np.abs(q) <= 2.0)
            and 0.5 < np.linalg.norm(q) < 2):
        return None
    return lie.pose(lie.quat_to_matrix(q), p)
