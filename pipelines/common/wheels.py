"""Wheel encoders (``sensor_msgs/JointState`` of cumulative counts) as a body twist, shared by the
pipelines that read them.

The joints are those named ``*left*`` and ``*right*`` (case-insensitive; among the ``*wheel*``
ones when there are any), found in the first message, each side's averaged (a skid-steer robot's
front and rear wheels). Consecutive samples give the forward speed and yaw rate over their interval
(Berrabah et al. 2011, eq. 10): ``v = (v_l + v_r) / 2``, ``ω = (v_r − v_l) / κ2`` with each wheel's
``v = Δn / (κ1 Δt)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from formats import records as r
from formats.errors import ConfigError, DataError, PipelineError

MAX_SPEED_MPS = 100.0  # a twist beyond these is a bad sample (skipped with --skip-bad)
MAX_RATE_RADPS = 100.0


def wheel_joints(names: Sequence[str]) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Indices of the left and of the right wheel joints among ``names``: the joints named
    ``*left*`` and ``*right*`` (case-insensitive), among those named ``*wheel*`` when any is
    (a ``/joint_states`` with arm or head joints too), casters excepted. A skid-steer robot's
    several wheels per side are averaged (:func:`side_positions`).

    Raises:
        PipelineError: no left or no right wheel joint.
    """
    low = [n.lower() for n in names]
    wheels = [i for i, n in enumerate(low) if "wheel" in n] or list(range(len(low)))
    wheels = [i for i in wheels if "caster" not in low[i]]  # free-turning, not driven
    left = tuple(i for i in wheels if "left" in low[i] and "right" not in low[i])
    right = tuple(i for i in wheels if "right" in low[i] and "left" not in low[i])
    if not left or not right:
        raise PipelineError("wheel encoders: need joints named *left* and *right*, "
                            f"got {list(names)}")
    return left, right


def side_positions(position: Sequence[float], joints: tuple[tuple[int, ...], tuple[int, ...]]
                   ) -> tuple[float, float] | None:
    """The (left, right) wheel positions of a sample, each side's joints averaged; ``None`` if it
    has too few positions."""
    left, right = joints
    if len(position) <= max(*left, *right):
        return None
    return (math.fsum(float(position[i]) for i in left) / len(left),
            math.fsum(float(position[i]) for i in right) / len(right))


def wheel_twist(d_left_counts: float, d_right_counts: float, dt_s: float,
                kappa1_counts_per_m: float, kappa2_track_m: float) -> tuple[float, float]:
    """Forward speed (m/s) and yaw rate (rad/s) from encoder count increments over ``dt_s``
    (Berrabah et al. 2011, eq. 10, each wheel's ``α r = Δn / (κ1 dt)``).

    Raises:
        DataError: non-finite values, or ``dt_s``, ``κ1``, ``κ2`` not > 0.
    """
    vals = (d_left_counts, d_right_counts, dt_s, kappa1_counts_per_m, kappa2_track_m)
    if not all(math.isfinite(v) for v in vals) or min(vals[2:]) <= 0:
        raise DataError(f"wheel_twist: need finite counts and dt, κ1, κ2 > 0, got {vals}")
    # v_l = Δn_l / (κ1 dt),  v_r = Δn_r / (κ1 dt)
    v_l = d_left_counts / (kappa1_counts_per_m * dt_s)
    v_r = d_right_counts / (kappa1_counts_per_m * dt_s)
    # v = (v_r + v_l) / 2,  ω = (v_r − v_l) / κ2
    return 0.5 * (v_l + v_r), (v_r - v_l) / kappa2_track_m


class WholeCounts:
    """Guards reading wheel joint positions as encoder counts.

    A ``JointState`` of revolute wheel joints normally holds radians (a ros_control joint state
    controller publishes them); read as counts with a counts-per-metre κ1 they make the robot
    seem to stand still. Until the wheels have moved, every sample is checked: a position with a
    fractional part, while κ1 is still its default (``key``), is a ``ConfigError`` naming the fix
    — κ1 = 1 / wheel radius (rad per metre) reads radians with the same formula."""

    def __init__(self, key: str) -> None:
        self.key = key
        self._first: tuple[float, float] | None = None
        self.done = False

    def check(self, left: float, right: float) -> None:
        if self.done:
            return
        if not (float(left).is_integer() and float(right).is_integer()):
            raise ConfigError(
                f"wheel encoders: joint positions {left!r}, {right!r} are not whole counts "
                f"(radians, as a joint state controller publishes?) and {self.key} is at its "
                f"default: set {self.key}=1/(wheel radius in m) to read radians, or "
                "--set odometry=odom to use the log's Odometry")
        if self._first is None:
            self._first = (left, right)
        elif (left, right) != self._first:
            self.done = True  # moved, in whole counts: they are counts


class WheelEncoders:
    """Cumulative counts in, one twist per interval between consecutive samples out.

    ``kappa1_key``, ``kappa1_default``: κ1's configuration key and default; while κ1 is at its
    default the positions are checked to be counts (:class:`WholeCounts`); once set, they are
    taken in its units.
    """

    def __init__(self, kappa1_counts_per_m: float, kappa2_track_m: float, kappa1_key: str = "",
                 kappa1_default: float | None = None) -> None:
        self.kappa1, self.kappa2 = kappa1_counts_per_m, kappa2_track_m
        self._joints: tuple[tuple[int, ...], tuple[int, ...]] | None = None
        self._last: tuple[int, float, float] | None = None  # (t_ns, left, right) taken
        self._units = WholeCounts(kappa1_key) \
            if kappa1_key and kappa1_counts_per_m == kappa1_default else None

    def counts(self, js: r.JointState) -> tuple[float, float] | None:
        """The (left, right) counts of a sample, ``None`` if it has too few positions.

        Raises:
            PipelineError: the joints cannot be told apart (:func:`wheel_joints`).
            DataError: a count is not finite.
        """
        if self._joints is None:
            self._joints = wheel_joints(js.name)
        sides = side_positions(js.position, self._joints)
        if sides is None:
            return None
        left, right = sides
        if not (math.isfinite(left) and math.isfinite(right)):
            raise DataError(f"wheel encoder counts must be finite, got {left!r}, {right!r}")
        if self._units is not None:
            self._units.check(left, right)
        return left, right

    def interval(self, t_ns: int, left: float, right: float) -> tuple[int, float, float] | None:
        """Take the counts at ``t_ns``: ``(t_prev_ns, v, ω)`` over the interval since the previous
        sample, ``None`` for the first sample or one not after it.

        Raises:
            DataError: an implausible twist (the counts are then not taken).
        """
        last, self._last = self._last, (int(t_ns), left, right)
        if last is None or t_ns <= last[0]:
            return None
        v, w = wheel_twist(left - last[1], right - last[2], (t_ns - last[0]) * 1e-9,
                           self.kappa1, self.kappa2)
        if not (abs(v) <= MAX_SPEED_MPS and abs(w) <= MAX_RATE_RADPS):
            self._last = last  # the bad counts are not taken
            raise DataError(f"wheel encoder speed {v:g} m/s / rate {w:g} rad/s is not plausible")
        return last[0], v, w
