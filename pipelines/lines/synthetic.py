"""Exact synthetic scans of 2-D segment worlds for the line tracker's tests and benchmark.

A vehicle drives at constant V_R and θ̇_R (exact unicycle motion); each range sample is cast
from the projection centre O_p at its own sample time (so the scan is distorted by the motion
exactly as a real one), and the true lines can be expressed in ``base_link`` at any time.
"""

from __future__ import annotations

import math

import numpy as np

from pipelines.lines.model import normalize_line
from pipelines.lines.tracker import ScanSamples, SensorGeometry


def unicycle(pose0: tuple[float, float, float], v_mps: float, omega_radps: float,
             t_s: np.ndarray) -> np.ndarray:
    """``(N, 3)`` world poses (x, y, yaw) at times ``t_s`` from ``pose0`` (exact)."""
    x0, y0, th0 = pose0
    t = np.asarray(t_s, dtype=float)
    th = th0 + omega_radps * t
    if abs(omega_radps) < 1e-12:
        return np.column_stack([x0 + v_mps * t * math.cos(th0), y0 + v_mps * t * math.sin(th0), th])
    k = v_mps / omega_radps
    return np.column_stack([x0 + k * (np.sin(th) - math.sin(th0)),
                            y0 - k * (np.cos(th) - math.cos(th0)), th])


def cast(origin_xy: np.ndarray, angle: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Nearest hit range of rays on segments ``(S, 2, 2)`` (inf: no hit)."""
    d = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    a = segments[:, 0]
    e = segments[:, 1] - a
    w = a[None] - origin_xy[:, None]

    def cross(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]

    den = cross(d[:, None], e[None])
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    r = cross(w, e[None]) / den
    u = cross(w, d[:, None]) / den
    hit = ok & (r > 0) & (u >= 0) & (u <= 1)
    return np.where(hit, r, np.inf).min(axis=1) if len(segments) else np.full(len(angle), np.inf)


def segment_line_world(seg: np.ndarray) -> tuple[float, float]:
    """The infinite line of a segment ``(2, 2)`` as normalised (ρ, φ), world frame."""
    t = seg[1] - seg[0]
    phi = math.atan2(t[0], -t[1])  # normal ⟂ t
    rho = seg[0, 0] * math.cos(phi) + seg[0, 1] * math.sin(phi)
    rho, phi, _ = normalize_line(rho, phi)
    return rho, phi


def line_in_body(rho_w: float, phi_w: float, pose: np.ndarray) -> tuple[float, float]:
    """A world line (ρ, φ) in ``base_link`` at ``pose`` (x, y, yaw)."""
    rho = rho_w - pose[0] * math.cos(phi_w) - pose[1] * math.sin(phi_w)
    rho, phi, _ = normalize_line(rho, phi_w - pose[2])
    return rho, phi


class ScanSimulator:
    """Scans of ``segments`` (world, ``(S, 2, 2)``) from a vehicle at constant V_R, θ̇_R.

    Args:
        segments: the world.
        theta_p: ``(N,)`` beam angles in the laser frame.
        sample_dt_s: time between samples; scan_period_s: time between scan starts.
        geometry: the sensor offsets; theta_h: head angle (scalar or callable of time).
        sigma_m: range noise σ; range_max_m / range_min_m: the span, a reading beyond it (or a
            surface beyond range_max_m) reported as ±inf.
        pose0, v_mps, omega_radps: the motion.
    """

    def __init__(self, segments: np.ndarray, theta_p: np.ndarray, sample_dt_s: float,
                 scan_period_s: float, geometry: SensorGeometry | None = None,
                 theta_h: float = 0.0, sigma_m: float = 0.01, range_max_m: float = math.inf,
                 range_min_m: float = 0.0, pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 v_mps: float = 0.0, omega_radps: float = 0.0, seed: int = 0) -> None:
        self.segments = np.asarray(segments, dtype=float)
        self.theta_p = np.asarray(theta_p, dtype=float)
        self.sample_dt_s = sample_dt_s
        self.scan_period_s = scan_period_s
        self.geometry = geometry if geometry is not None else SensorGeometry()
        self.theta_h = theta_h
        self.sigma_m = sigma_m
        self.range_max_m = range_max_m
        self.range_min_m = range_min_m
        self.pose0 = pose0
        self.v_mps = v_mps
        self.omega_radps = omega_radps
        self.rng = np.random.default_rng(seed)

    def times(self, k: int) -> np.ndarray:
        return k * self.scan_period_s + self.sample_dt_s * np.arange(len(self.theta_p))

    def pose(self, t_s: np.ndarray | float) -> np.ndarray:
        return unicycle(self.pose0, self.v_mps, self.omega_radps, np.atleast_1d(t_s))

    def scan(self, k: int, segments: np.ndarray | None = None,
             noise: bool = True) -> tuple[ScanSamples, np.ndarray]:
        """Scan ``k`` (optionally of other ``segments``): its samples and the true ranges.

        ``dt_s[0]`` is the time from the previous scan's last sample (0 for scan 0).
        """
        segs = self.segments if segments is None else np.asarray(segments, dtype=float)
        t = self.times(k)
        poses = self.pose(t)
        th_h = np.full(len(t), float(self.theta_h))
        o_body = self.geometry.projection_centre(th_h)
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        origin = poses[:, :2] + np.column_stack([c * o_body[:, 0] - s * o_body[:, 1],
                                                 s * o_body[:, 0] + c * o_body[:, 1]])
        true = cast(origin, poses[:, 2] + th_h + self.theta_p, segs)
        sig = self.sigma_m
        r = true.copy()
        if noise:
            finite = np.isfinite(true)
            r[finite] = true[finite] + sig * self.rng.standard_normal(int(finite.sum()))
        # outside the span nothing is reported (REP 117), decided on the reading as a sensor does
        r[(true > self.range_max_m) | (r > self.range_max_m)] = np.inf
        r[(r < self.range_min_m) & np.isfinite(r)] = -np.inf
        dt = np.full(len(t), self.sample_dt_s)
        dt[0] = 0.0 if k == 0 else self.scan_period_s - self.sample_dt_s * (len(t) - 1)
        return ScanSamples(dt, self.theta_p, th_h, r, self.v_mps, self.omega_radps,
                           sigma_r=np.full(len(t), float(sig)), range_min_m=self.range_min_m,
                           range_max_m=self.range_max_m), true

    def truth_at_scan_end(self, k: int) -> list[tuple[float, float]]:
        """Every segment's line in ``base_link`` at scan ``k``'s last sample."""
        pose = self.pose(self.times(k)[-1])[0]
        return [line_in_body(*segment_line_world(sg), pose) for sg in self.segments]
