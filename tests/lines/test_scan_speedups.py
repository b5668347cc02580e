"""The compiled and vectorised shortcuts of the line tracker's scan loop against the plain code
they stand in for: the scoring ray cast against the simulators' NumPy ``cast_rays``, and the
scan-level merge's all-pairs screen against the exact pairwise test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipelines.lines.raycast import cast_rays
from pipelines.lines.tracker import LineTracker, endpoints_of
from pipelines.simulation.laser import cast_rays as cast_rays_reference


def _random_world(rng: np.random.Generator, n_seg: int) -> np.ndarray:
    a = rng.uniform(-5, 5, (n_seg, 2))
    return np.stack([a, a + rng.uniform(-3, 3, (n_seg, 2))], axis=1)


@pytest.mark.parametrize("seed", range(5))
def test_ray_cast_equals_the_numpy_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    seg = _random_world(rng, 60)
    # rays through segment end points and along segments (u = 0, 1; parallel rays) too
    origin = rng.uniform(-4, 4, (500, 2))
    ang = rng.uniform(-math.pi, math.pi, 500)
    tgt = seg[rng.integers(0, 60, 100), rng.integers(0, 2, 100)]
    ang[:100] = np.arctan2(tgt[:, 1] - origin[:100, 1], tgt[:, 0] - origin[:100, 0])
    e = seg[:50, 1] - seg[:50, 0]
    origin[100:150] = seg[:50, 0] - e
    ang[100:150] = np.arctan2(e[:, 1], e[:, 0])
    r, k = cast_rays(origin, ang, seg)
    r_ref, k_ref, _ = cast_rays_reference(origin, ang, seg)
    np.testing.assert_array_equal(k, k_ref)
    np.testing.assert_allclose(r, r_ref, rtol=1e-12, atol=0.0)
    assert np.isinf(r).any() and np.isfinite(r).any()


def test_ray_cast_without_segments_hits_nothing() -> None:
    r, k = cast_rays(np.zeros((3, 2)), np.zeros(3), np.zeros((0, 2, 2)))
    assert np.all(np.isinf(r)) and np.all(k == -1)


def _tracker_with_features(rng: np.random.Generator, n: int) -> LineTracker:
    """n live features: groups of near-duplicates of a few lines, some far apart, some with
    rays that give no end point, some with near-singular covariances."""
    tr = LineTracker()
    tr._alloc(n + 4)
    base = rng.uniform([0.5, -math.pi], [4.0, math.pi], (4, 2))
    g = rng.integers(0, 4, n)
    tr.X[:n] = base[g] + rng.normal(0.0, [0.004, 0.003], (n, 2))
    tr.X[:n, 1] = (tr.X[:n, 1] + math.pi) % (2 * math.pi) - math.pi
    sig = rng.uniform([1e-4, 1e-4], [5e-3, 4e-3], (n, 2))
    c = rng.uniform(-0.99, 0.99, n)
    tr.P[:n, 0, 0], tr.P[:n, 1, 1] = sig[:, 0] ** 2, sig[:, 1] ** 2
    tr.P[:n, 0, 1] = tr.P[:n, 1, 0] = c * sig[:, 0] * sig[:, 1]
    tr.P[:3] *= np.array([[1.0, 1.0], [1.0, 1.0 + 1e-15]])  # near-singular
    # rays from the sensor (ρ = 0, normal angle = bearing + π/2) at bearings either side of
    # the line's foot point; the last two parallel to their line: no end point
    off = np.sort(rng.uniform(-0.9, 0.9, (n, 2)), axis=1)
    tr.RAY[:n, :, 0] = 0.0
    tr.RAY[:n, :, 1] = tr.X[:n, 1, None] + off + math.pi / 2
    tr.RAY[n - 2:n, 1, 1] = tr.X[n - 2:n, 1]
    tr.alive[:n] = 1
    tr.fid[:n] = np.arange(n)
    return tr


@pytest.mark.parametrize("seed", range(8))
def test_merge_screen_keeps_every_pair_the_exact_test_accepts(seed: int) -> None:
    rng = np.random.default_rng(seed)
    tr = _tracker_with_features(rng, 24)
    live = np.flatnonzero(tr.alive == 1)
    ends = endpoints_of(tr.X[live, 0], tr.X[live, 1], tr.RAY[live, :, 0], tr.RAY[live, :, 1])
    a, b = tr._merge_candidates(live, ends)
    screened = set(zip(a.tolist(), b.tolist()))
    accepted = {(p, q) for p in range(len(live)) for q in range(p + 1, len(live))
                if tr._mergeable(live[p], live[q], ends[p], ends[q])}
    assert accepted, "the constructed features give no mergeable pair: the test is empty"
    assert accepted <= screened
    assert len(screened) < len(live) * (len(live) - 1) // 2  # the screen does drop pairs
    assert list(zip(a.tolist(), b.tolist())) == sorted(screened)  # the exact loop's order
