"""Scenes shared by the line-tracker tests."""

from __future__ import annotations

import math

import numpy as np

from pipelines.lines import LineTracker
from pipelines.lines.model import wrap_angle
from pipelines.lines.synthetic import ScanSimulator, segment_line_world

RIDGE_BEAMS = np.linspace(-math.radians(25), math.radians(25), 320)


def ridge_world() -> tuple[np.ndarray, float, float]:
    """A ridge: two faces meeting at 110° in an apex 2 m ahead; returns the world and the
    (ρ, φ) of the face the sweep reaches first."""
    apex = np.array([2.0, 0.0])
    a = apex + np.array([math.cos(math.radians(125)), math.sin(math.radians(125))])
    b = apex + np.array([math.cos(math.radians(-125)), math.sin(math.radians(-125))])
    world = np.array([[a, apex], [apex, b]])
    rt, pt = segment_line_world(world[1])
    return world, rt, pt


def ridge_first_face_nees(tracker: LineTracker, seed: int, scans: int = 20,
                          sigma_m: float = 0.03) -> tuple[float, list]:
    """Run ``tracker`` over the ridge from a still vehicle; the NEES of the live feature
    nearest the first face after the last scan, and every report."""
    world, rt, pt = ridge_world()
    sim = ScanSimulator(world, RIDGE_BEAMS, 1 / 4000, 0.1, sigma_m=sigma_m, seed=seed)
    reports = [tracker.step(sim.scan(k)[0], k, 0.1 * k) for k in range(scans)]
    rep = reports[-1]
    live = np.flatnonzero(rep.live())
    i = live[int(np.argmin([abs(rep.rho[j] - rt) + abs(wrap_angle(rep.phi[j] - pt))
                            for j in live]))]
    e = np.array([rep.rho[i] - rt, wrap_angle(rep.phi[i] - pt)])
    return float(e @ np.linalg.solve(rep.cov[i], e)), reports
