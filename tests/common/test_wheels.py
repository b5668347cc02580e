"""Wheel joint positions read as encoder counts (``pipelines.common.wheels``)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from formats import records as r
from formats.errors import ConfigError, PipelineError
from pipelines.common.wheels import WheelEncoders, WholeCounts


def _js(left: float, right: float) -> r.JointState:
    return r.JointState(r.Header(0, "base_link"), ("left_wheel", "right_wheel"),
                        np.array([left, right]), np.zeros(2), np.zeros(2))


def test_whole_counts_pass_and_the_check_ends_once_the_wheels_have_moved() -> None:
    units = WholeCounts("kappa1_counts_per_m")
    for left, right in [(0.0, 0.0), (0.0, 0.0), (12.0, 13.0)]:
        units.check(left, right)
    assert units.done
    units.check(12.5, 13.25)  # after the wheels moved in whole counts: no longer checked


@pytest.mark.parametrize("samples", [
    [(0.4363, 0.4363)],  # radians at once
    [(0.0, 0.0), (0.0, 0.0), (0.0314, 0.0309)],  # a stationary start at 0 rad, then moving
])
def test_radians_with_the_default_kappa1_are_a_config_error_naming_the_fix(samples) -> None:
    enc = WheelEncoders(3260.0, 0.44, "kappa1_counts_per_m", 3260.0)
    with pytest.raises(ConfigError, match=r"not whole counts.*kappa1_counts_per_m=1/\(wheel radius"):
        for left, right in samples:
            enc.counts(_js(left, right))


def test_a_kappa1_that_was_set_reads_radians_as_given() -> None:
    radius = 0.1
    enc = WheelEncoders(1.0 / radius, 0.44, "kappa1_counts_per_m", 3260.0)  # κ1 = 1/r, set
    assert enc.counts(_js(0.0, 0.0)) == (0.0, 0.0)
    enc.interval(0, 0.0, 0.0)
    assert enc.counts(_js(0.5, 0.5)) == (0.5, 0.5)
    t_prev, v, w = enc.interval(1_000_000_000, 0.5, 0.5)
    assert t_prev == 0 and v == pytest.approx(0.5 * radius) and w == 0.0


def test_a_skid_steer_robot_s_wheels_are_averaged_per_side_and_other_joints_ignored() -> None:
    from pipelines.common.wheels import side_positions, wheel_joints

    names = ("left_arm_joint", "front_left_wheel", "rear_left_wheel", "front_right_wheel",
             "rear_right_wheel", "head_pan")
    joints = wheel_joints(names)
    assert joints == ((1, 2), (3, 4))  # the arm's "left" joint is not a wheel
    assert side_positions([9.0, 10.0, 12.0, 20.0, 22.0, 0.0], joints) == (11.0, 21.0)
    assert side_positions([9.0, 10.0, 12.0], joints) is None  # too few positions
    assert wheel_joints(("l", "left", "right")) == ((1,), (2,))  # no *wheel* names: all joints
    assert wheel_joints(("left_wheel", "left_caster_wheel", "right_wheel")) == ((0,), (2,))
    with pytest.raises(PipelineError, match=r"need joints named \*left\* and \*right\*"):
        wheel_joints(("front_left_wheel", "rear_left_wheel"))


def _drive(enc: WheelEncoders, steps: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Feed cumulative (left, right) counts; the counts ``enc`` returns."""
    return [enc.counts(_js(left, right)) for left, right in steps]


def _path(d_left: float, d_right: float, n: int, start=(0.0, 0.0)) -> list[tuple[float, float]]:
    return [(start[0] + k * d_left, start[1] + k * d_right) for k in range(n + 1)]


KAPPA1 = 1000.0  # counts per metre


def test_one_side_counting_backwards_is_a_config_error_naming_the_fix() -> None:
    """Driving straight with the right side counting down looks like spinning in place: at
    2 m of wheel travel the run stops with the key and the value that reads it forward."""
    for d_left, d_right, fix in [(10.0, -10.0, "[1, -1]"), (-10.0, 10.0, "[-1, 1]")]:
        enc = WheelEncoders(KAPPA1, 0.44, signs_key="wheel_signs")
        _drive(enc, _path(d_left, d_right, 150))  # 1.5 m: not judged yet
        with pytest.raises(ConfigError, match=rf"turned opposite ways.*spun 1\.4 turns.*"
                                              rf"wheel_signs={re.escape(fix)}"):
            _drive(enc, _path(d_left, d_right, 60, (150 * d_left, 150 * d_right)))


def test_forward_driving_and_a_half_turn_on_the_spot_pass_and_the_check_ends() -> None:
    enc = WheelEncoders(KAPPA1, 0.44, signs_key="wheel_signs")
    spin = _path(5.0, -5.0, 140)  # 0.7 m a side: a half turn on the spot first
    _drive(enc, spin + _path(10.0, 10.0, 200, spin[-1])[1:])
    assert enc._directions is not None and enc._directions.done
    last = spin[-1][0] + 2000.0, spin[-1][1] + 2000.0
    _drive(enc, _path(10.0, -10.0, 400, last))  # spinning later is no longer judged


def test_wheel_signs_turn_a_side_around_and_set_ones_are_not_checked() -> None:
    enc = WheelEncoders(KAPPA1, 0.44, signs=(1, -1), signs_key="wheel_signs")
    got = _drive(enc, _path(10.0, -10.0, 400))
    assert got[-1] == (4000.0, 4000.0) and enc._directions is None
    kept = WheelEncoders(KAPPA1, 0.44, signs=(1, 1), signs_key="wheel_signs")  # set: as it is
    assert _drive(kept, _path(10.0, -10.0, 400))[-1] == (4000.0, -4000.0)


@pytest.mark.parametrize("value", [(1, 0), (1, -2), (1,), (1.0, float("nan"))])
def test_wheel_signs_must_be_two_values_each_one_or_minus_one(value) -> None:
    from pipelines.lines.runconfig import LinesRunConfig

    with pytest.raises(ConfigError, match="wheel_signs"):
        LinesRunConfig(wheel_signs=value)
