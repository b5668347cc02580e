"""Differential-drive robot: exact trajectory, floor sway, wheel encoders and odometry.

The ground motion is driven by the *commanded* wheel speeds, piecewise constant,
so the planar pose has a closed form (straight segments and circular arcs). Slip
acts on what the encoders count: the wheels turn by the commanded amount times a
random factor, so dead reckoning from the counts drifts while the truth does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class Segment:
    """Constant commanded wheel surface speeds for ``duration_s`` (m/s, left and right)."""

    duration_s: float
    v_left_mps: float
    v_right_mps: float


@dataclass(frozen=True)
class DiffDrive:
    """Commanded motion of a differential-drive robot from a planar start pose.

    Attributes:
        segments: commanded wheel speeds in order; the robot is still after the last.
        track_width_m: kappa_2, distance between the wheel contact points.
        start_xy_m: ``(x, y)`` of ``base_link`` at t = 0, world frame.
        start_yaw_rad: heading at t = 0.
    """

    segments: tuple[Segment, ...]
    track_width_m: float
    start_xy_m: tuple[float, float]
    start_yaw_rad: float

    def _knots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Segment start times, start poses ``(K, 3)`` [x, y, yaw], and v, omega per segment."""
        t0 = [0.0]
        poses = [np.array([*self.start_xy_m, self.start_yaw_rad], float)]
        v, w = [], []
        for seg in self.segments:
            vi = 0.5 * (seg.v_left_mps + seg.v_right_mps)
            wi = (seg.v_right_mps - seg.v_left_mps) / self.track_width_m
            poses.append(_advance(poses[-1], vi, wi, seg.duration_s))
            t0.append(t0[-1] + seg.duration_s)
            v.append(vi)
            w.append(wi)
        v.append(0.0)
        w.append(0.0)
        return np.array(t0), np.stack(poses), np.array(v), np.array(w)

    def planar(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact planar pose and body velocities at times ``t_s`` (seconds since start).

        Returns:
            ``xy_yaw`` ``(N, 3)`` [x m, y m, yaw rad], forward speed ``v`` ``(N,)`` m/s,
            yaw rate ``omega`` ``(N,)`` rad/s.
        """
        t_s = np.atleast_1d(np.asarray(t_s, float))
        t0, poses, v, w = self._knots()
        k = np.clip(np.searchsorted(t0, t_s, side="right") - 1, 0, len(t0) - 1)
        dt = t_s - t0[k]
        return _advance(poses[k], v[k], w[k], dt), v[k], w[k]

    def wheel_distance(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commanded cumulative distance rolled by the left and right wheel (m) at ``t_s``."""
        t_s = np.atleast_1d(np.asarray(t_s, float))
        out = np.zeros((2, t_s.shape[0]))
        start = 0.0
        for seg in self.segments:
            dt = np.clip(t_s - start, 0.0, seg.duration_s)
            out[0] += seg.v_left_mps * dt
            out[1] += seg.v_right_mps * dt
            start += seg.duration_s
        return out[0], out[1]

    @property
    def motion_end_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))


def _advance(pose: np.ndarray, v: np.ndarray | float, w: np.ndarray | float,
             dt: np.ndarray | float) -> np.ndarray:
    """Closed-form unicycle integration: straight line if omega = 0, else a circular arc."""
    pose = np.asarray(pose, float)
    x, y, th = pose[..., 0], pose[..., 1], pose[..., 2]
    v, w, dt = (np.asarray(a, float) for a in (v, w, dt))
    dth = w * dt
    small = np.abs(w) < 1e-12
    w_safe = np.where(small, 1.0, w)
    # arc: x += v/w (sin(th + w dt) - sin th), y -= v/w (cos(th + w dt) - cos th)
    dx = np.where(small, v * dt * np.cos(th), v / w_safe * (np.sin(th + dth) - np.sin(th)))
    dy = np.where(small, v * dt * np.sin(th), -v / w_safe * (np.cos(th + dth) - np.cos(th)))
    return np.stack([x + dx, y + dy, th + dth], axis=-1)


@dataclass(frozen=True)
class FloorSway:
    """Smooth floor unevenness as a function of the position on the floor.

    roll, pitch and heave are each a sum of two plane waves in (x, y) with random
    directions, wavelengths and phases; amplitudes are half the bound each, so
    ``|roll|, |pitch| <= amplitude_rad`` and ``|heave| <= heave_m`` everywhere.
    """

    amplitude_rad: float
    heave_m: float
    k_xy: np.ndarray  # (3, 2, 2) wave vectors [roll/pitch/heave, wave, xy], rad/m
    phase: np.ndarray  # (3, 2) rad

    @classmethod
    def random(cls, rng: np.random.Generator, amplitude_rad: float = np.deg2rad(1.0),
               heave_m: float = 0.01, wavelength_m: tuple[float, float] = (0.6, 1.8)) -> FloorSway:
        lam = rng.uniform(*wavelength_m, size=(3, 2))
        ang = rng.uniform(0.0, 2 * np.pi, size=(3, 2))
        k = (2 * np.pi / lam)[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        return cls(amplitude_rad, heave_m, k, rng.uniform(0.0, 2 * np.pi, size=(3, 2)))

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """``(N, 3)`` [roll rad, pitch rad, heave m] at floor positions ``xy`` ``(N, 2)``."""
        waves = np.sin(np.einsum("nj,cwj->ncw", xy, self.k_xy) + self.phase)  # (N, 3, 2)
        scale = np.array([self.amplitude_rad, self.amplitude_rad, self.heave_m]) / 2.0
        return waves.sum(axis=2) * scale


@dataclass(frozen=True)
class RobotMotion:
    """Full 6-DoF truth: planar drive plus floor sway; ``base_link`` at ``base_height_m`` + heave."""

    drive: DiffDrive
    sway: FloorSway
    base_height_m: float = 0.0

    def pose(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``T_world_base`` at ``t_s``: positions ``(N, 3)`` m and ``quat_xyzw`` ``(N, 4)``.

        Rotation ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (ZYX Euler, ROS convention).
        """
        xyth, _, _ = self.drive.planar(t_s)
        rph = self.sway(xyth[:, :2])
        xyz = np.column_stack([xyth[:, 0], xyth[:, 1], self.base_height_m + rph[:, 2]])
        rot = Rotation.from_euler("ZYX", np.column_stack([xyth[:, 2], rph[:, 1], rph[:, 0]]))
        return xyz, rot.as_quat()


@dataclass(frozen=True)
class EncoderModel:
    """Wheel encoders: counts = floor(kappa_1 * distance the wheel surface turned).

    The wheels turn by the commanded distance of each sample interval times
    ``(1 + scale_w + slip_w,k)``: ``scale_w`` ~ N(0, scale_std) fixed per run and
    wheel (effective radius error), ``slip_w,k`` ~ N(0, slip_std) per interval.
    """

    counts_per_m: float = 7880.0
    slip_std: float = 0.02
    scale_std: float = 0.005

    def counts(self, drive: DiffDrive, t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Cumulative integer counts ``(N, 2)`` [left, right] (as float) at sample times ``t_s``."""
        dl, dr = drive.wheel_distance(t_s)
        inc = np.diff(np.column_stack([dl, dr]), axis=0, prepend=0.0)  # (N, 2) m per interval
        scale = rng.normal(0.0, self.scale_std, size=2)
        slip = rng.normal(0.0, self.slip_std, size=inc.shape)
        turned = np.cumsum(inc * (1.0 + scale + slip), axis=0)
        return np.floor(turned * self.counts_per_m)


def dead_reckon(counts: np.ndarray, t_s: np.ndarray, counts_per_m: float,
                track_width_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The robot's own odometry from encoder counts (frame ``odom`` = pose at the first sample).

    Midpoint integration of ds = (dc_l + dc_r) / (2 kappa_1), dtheta = (dc_r - dc_l) / (kappa_1 kappa_2).

    Returns:
        ``xy_yaw`` ``(N, 3)``, forward speed ``v`` ``(N,)`` m/s, yaw rate ``omega`` ``(N,)`` rad/s
        (rates over the interval ending at each sample; 0 at the first).
    """
    dc = np.diff(counts, axis=0, prepend=counts[:1])
    ds = (dc[:, 0] + dc[:, 1]) / (2.0 * counts_per_m)
    dth = (dc[:, 1] - dc[:, 0]) / (counts_per_m * track_width_m)
    th = np.cumsum(dth)
    th_mid = th - 0.5 * dth
    x = np.cumsum(ds * np.cos(th_mid))
    y = np.cumsum(ds * np.sin(th_mid))
    dt = np.diff(t_s, prepend=t_s[0])
    dt_safe = np.where(dt > 0, dt, 1.0)
    return (np.column_stack([x, y, th]), np.where(dt > 0, ds / dt_safe, 0.0),
            np.where(dt > 0, dth / dt_safe, 0.0))
