"""Wheel encoders (``sensor_msgs/JointState`` of cumulative counts) as a body twist, shared by the
pipelines that read them.

The joints are those named ``*left*`` and ``*right*`` (case-insensitive; among the ``*wheel*``
ones when there are any), found in the first message, each side's averaged (a skid-steer robot's
front and rear wheels). Consecutive samples give the forward speed and yaw rate over their interval
(Berrabah et al. 2011, eq. 10): ``v = (v_l + v_r) / 2``, ``ω = (v_r − v_l) / κ2`` with each wheel's
``v = Δn / (κ1 Δt)``.

Each side's counts are taken to grow when its wheel rolls forward (a ros_control joint state
does so on both sides); a driver whose one side counts down going forward (a mirrored motor or
axis) is read with ``wheel_signs`` (left, right: each 1 or −1). While ``wheel_signs`` is unset
(both counting up), :class:`WheelDirections` watches the first ``DECIDE_TRAVEL_M`` of wheel travel: sides
that turned opposite ways all that time — the robot spinning in place for several turns without
moving — stop the run naming the key, where it would otherwise have made a wrong trajectory
without a word.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from formats import records as r
from formats.errors import ConfigError, DataError, PipelineError

MAX_SPEED_MPS = 100.0  # a twist beyond these is a bad sample (skipped with --skip-bad)
MAX_RATE_RADPS = 100.0
DECIDE_TRAVEL_M = 2.0  # wheel travel (mean of both sides) after which the directions are judged
SPIN_FRACTION = 0.05  # forward travel below this fraction of the turning travel: spinning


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


class WheelDirections:
    """Guards the sides' count directions while ``wheel_signs`` (``key``) is unset.

    Over the first :data:`DECIDE_TRAVEL_M` of wheel travel it sums the forward part
    ``|Δl + Δr| / 2`` and the turning part ``|Δl − Δr| / 2`` of each interval (metres). With one
    side counting backwards they swap: a robot driving forward seems to spin in place. Forward
    travel below :data:`SPIN_FRACTION` of the turning travel is that (a real robot does not spin
    several turns on the spot before it drives anywhere): a ``ConfigError`` naming the key and
    the likely value (the side counting down while the other counts up is the reversed one, for
    a robot that drove forward). Either way the check then stops."""

    def __init__(self, key: str, kappa2_track_m: float) -> None:
        self.key, self.kappa2 = key, kappa2_track_m
        self._forward = self._turning = 0.0
        self._left = 0.0  # the left side's net travel, m
        self._last: tuple[float, float] | None = None
        self.done = False

    def check(self, left_m: float, right_m: float) -> None:
        """Each sample's cumulative (left, right) wheel travel, m, in message order."""
        if self.done:
            return
        last, self._last = self._last, (left_m, right_m)
        if last is None:
            return
        d_left_m, d_right_m = left_m - last[0], right_m - last[1]
        self._forward += abs(d_left_m + d_right_m) / 2
        self._turning += abs(d_left_m - d_right_m) / 2
        self._left += d_left_m
        if self._forward + self._turning < DECIDE_TRAVEL_M:
            return
        self.done = True
        if self._forward < SPIN_FRACTION * self._turning:
            turns = 2 * self._turning / self.kappa2 / (2 * math.pi)
            fix = "[1, -1]" if self._left > 0 else "[-1, 1]"
            raise ConfigError(
                f"wheel encoders: the left and right wheels turned opposite ways through the "
                f"first {self._forward + self._turning:.1f} m of wheel travel (the robot would "
                f"have spun {turns:.1f} turns in place and moved {self._forward:.2f} m): one "
                f"side counts backwards? Set {self.key}={fix} (left, right; {self.key}=[1, 1] "
                "keeps the counts as they are, for a robot that did spin)")


class WheelEncoders:
    """Cumulative counts in, one twist per interval between consecutive samples out.

    ``kappa1_key``, ``kappa1_default``: κ1's configuration key and default; while κ1 is at its
    default the positions are checked to be counts (:class:`WholeCounts`); once set, they are
    taken in its units. ``signs`` (left, right): each side's counts are multiplied by its sign
    (−1: counts down going forward); ``None`` (a ``signs_key`` left unset) reads both as
    counting up and checks that they do (:class:`WheelDirections`).
    """

    def __init__(self, kappa1_counts_per_m: float, kappa2_track_m: float, kappa1_key: str = "",
                 kappa1_default: float | None = None, signs: Sequence[float] | None = None,
                 signs_key: str = "") -> None:
        self.kappa1, self.kappa2 = kappa1_counts_per_m, kappa2_track_m
        self._joints: tuple[tuple[int, ...], tuple[int, ...]] | None = None
        self._last: tuple[int, float, float] | None = None  # (t_ns, left, right) taken
        self._units = WholeCounts(kappa1_key) \
            if kappa1_key and kappa1_counts_per_m == kappa1_default else None
        self._signs = (1.0, 1.0) if signs is None else (float(signs[0]), float(signs[1]))
        self._directions = WheelDirections(signs_key, kappa2_track_m) \
            if signs_key and signs is None else None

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
        if self._directions is not None:
            self._directions.check(left / self.kappa1, right / self.kappa1)
        return self._signs[0] * left, self._signs[1] * right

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
