"""Bootstrap across dropouts, end points of grazing rays, and the scan-level merge of collinear
features (constructed scans)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pipelines.lines import LinesConfig, LineTracker, ScanSamples, SensorGeometry
from pipelines.lines.synthetic import ScanSimulator
from tests.lines.conftest import ridge_first_face_nees

QUIET = LinesConfig(range_sigma="fixed", v_noise_density_mps_sqrthz=0.0,
                    omega_noise_density_radps_sqrthz=0.0)
BEAMS_90 = np.linspace(-math.pi / 4, math.pi / 4, 181)  # 0.5° steps
BACK = [[6.0, -10.0], [6.0, 10.0]]


def wall_scan(r_mask=None, n=181):
    r = np.full(n, 3.0) / np.cos(BEAMS_90)
    r = r + np.random.default_rng(1).normal(0.0, 0.002, n)
    if r_mask is not None:
        r[r_mask] = np.nan
    return ScanSamples.from_scan(BEAMS_90[0], 0.5 * math.pi / 180, 1e-4, r,
                                 sigma_r=np.full(n, 0.002), range_min_m=0.1, range_max_m=10.0)


def n_walls(rep):
    return int(np.sum(rep.live() & (np.abs(rep.rho - 3.0) < 0.02) & (np.abs(rep.phi) < 0.02)))


def test_a_nan_in_every_5th_sample_does_not_stop_the_bootstrap():
    rep = LineTracker(QUIET).step(wall_scan(np.arange(0, 181, 5)), 0, 0.0)
    assert rep.counts["samples_invalid"] == 37
    assert any(e.op == "add" for e in rep.events)
    assert n_walls(rep) >= 1
    i = int(np.argmin(np.abs(rep.rho - 3.0)))
    assert rep.rho[i] == pytest.approx(3.0, abs=2e-3)


def test_a_gap_longer_than_the_limit_restarts_the_bootstrap_window():
    # 4 valid samples, then 5 invalid ones (a 6-step gap > 4 steps): never 5 in one window
    mask = np.array([k % 9 >= 4 for k in range(181)])
    rep = LineTracker(QUIET).step(wall_scan(mask), 0, 0.0)
    assert not any(e.op == "add" for e in rep.events)
    # with a limit above the gap the same samples start a feature
    rep = LineTracker(replace(QUIET, bootstrap_max_gap_steps=7)).step(wall_scan(mask), 0, 0.0)
    assert any(e.op == "add" for e in rep.events)


def test_a_bounding_ray_nearly_parallel_to_the_line_does_not_move_the_end_point():
    # a wall 1 m to the right, x from 0 to 30 m: the last beams meet it at 1–5°
    beams = np.radians(np.arange(-80.0, -0.99, 0.25))
    seg = np.array([[[0.0, -1.0], [30.0, -1.0]]])
    sim = ScanSimulator(seg, beams, 1e-4, 0.05, sigma_m=0.002, range_max_m=100.0, seed=3,
                        v_mps=0.2, omega_radps=0.05)
    cfg = replace(QUIET, v_noise_density_mps_sqrthz=0.01, omega_noise_density_radps_sqrthz=0.01)
    tr = LineTracker(cfg, SensorGeometry())
    for k in range(6):
        rep = tr.step(sim.scan(k)[0], k, 0.05 * k)
    live = np.flatnonzero(rep.live() & (np.abs(rep.rho - 1.0) < 0.1))
    assert len(live) >= 1
    min_sin = math.sin(cfg.endpoint_min_angle_rad)
    for i in live:
        for s in range(2):
            assert abs(math.sin(rep.ray_phi[i, s] - rep.phi[i])) >= min_sin - 1e-9
        # no end point farther than where a beam meets the wall at the threshold angle
        assert np.all(np.isfinite(rep.endpoints[i]))
        assert np.max(np.abs(rep.endpoints[i, :, 0])) < 1.0 / math.tan(0.1) + 0.5


def test_parts_of_a_wall_either_side_of_an_occluder_merge_at_the_end_of_the_scan():
    box = [[2.0, 0.2], [2.0, 0.5]]  # its shadow on the wall: y 0.3 … 0.75 (0.45 m)
    segs = np.array([[[3.0, -1.0], [3.0, 1.5]], box, BACK], dtype=float)
    sim = ScanSimulator(segs, BEAMS_90, 1e-4, 0.05, sigma_m=0.005, seed=4)
    rep = LineTracker(QUIET).step(sim.scan(0)[0], 0, 0.0)
    assert n_walls(rep) == 1
    merges = [e for e in rep.events if e.op == "merge"]
    assert merges and all(e.sample_index == -1 for e in merges)  # (the back wall's too)
    i = [k for k in range(len(rep.rho)) if rep.live()[k] and abs(rep.rho[k] - 3.0) < 0.02][0]
    ys = np.sort(rep.endpoints[i, :, 1])
    assert ys[0] == pytest.approx(-1.0, abs=0.05) and ys[1] == pytest.approx(1.5, abs=0.05)
    # without the scan-level merge the two parts stay apart
    rep = LineTracker(replace(QUIET, merge_max_gap_m=None)).step(sim.scan(0)[0], 0, 0.0)
    assert n_walls(rep) == 2
    # a gap wider than the limit is not bridged
    rep = LineTracker(replace(QUIET, merge_max_gap_m=0.3)).step(sim.scan(0)[0], 0, 0.0)
    assert n_walls(rep) == 2


def test_duplicate_features_merge_without_counting_their_shared_information_twice():
    tr = LineTracker(replace(QUIET, merge_max_gap_m=None))
    rep = tr.step(wall_scan(), 0, 0.0)
    j = int(np.flatnonzero((tr.alive == 1) & (np.abs(tr.X[:, 0] - 3.0) < 0.02))[0])
    P0 = tr.P[j].copy()
    # a duplicate: the same estimate (fully correlated), as the children of a split
    b = int(np.flatnonzero(tr.alive == 0)[0])
    for arr in (tr.X, tr.P, tr.RAY, tr.RP, tr.nupd):
        arr[b] = arr[j]
    tr.alive[b] = 1
    tr.fid[b] = 999
    tr.config = replace(QUIET, merge_max_gap_m=0.8)
    ev = tr._merge_collinear(1, 0.1)
    assert len(ev) == 1 and ev[0].op == "merge"
    keep = j if tr.alive[j] == 1 else b
    # covariance intersection: the fused covariance is not below the one estimate's
    assert np.allclose(tr.P[keep], P0, rtol=1e-6, atol=1e-15)
    assert rep is not None


# --- the growth test past an end point (convex corners) ------------------------------------------

def _beyond_end(rho, phi, ex, ey, delta, sig, rng, n=5):
    """n beams from the origin past the end point E of the line (ρ, φ), hitting the line turned
    by δ about E (δ = 0: the line itself), with range noise σ."""
    from pipelines.lines.model import normalize_line

    phi2 = phi + delta
    rho2, phi2, _ = normalize_line(ex * math.cos(phi2) + ey * math.sin(phi2), phi2)
    bearing = math.atan2(ey, ex)
    al = bearing + 0.01 * np.arange(1, n + 1)
    r = rho2 / np.cos(phi2 - al) + sig * rng.standard_normal(n)
    return al, r


def test_growth_statistic_is_chi2_1_on_the_line_and_large_where_it_turns():
    from pipelines.lines import kernel as K

    rho, phi = 2.0, 0.0
    ex, ey = 2.0, 0.4
    P = np.diag([1e-6, 1e-6])
    sig = 0.01
    o = np.zeros(5)
    rng = np.random.default_rng(4)
    ts = []
    for _ in range(2000):
        al, r = _beyond_end(rho, phi, ex, ey, 0.0, sig, rng)
        ts.append(K.kink_statistic(rho, phi, P, ex, ey, o, o, al, r, np.full(5, sig ** 2), 5))
    ts = np.array(ts)
    # χ²(1): mean 1, P(T > 10.83) = 0.001
    assert ts.mean() == pytest.approx(1.0, abs=0.1)
    assert (ts > 10.83).mean() < 0.005
    # a = ∂r̂/∂δ of the line turned about E, against a finite difference
    al, r = _beyond_end(rho, phi, ex, ey, 0.0, 0.0, rng)
    _, r_d = _beyond_end(rho, phi, ex, ey, 1e-6, 0.0, rng)
    a_fd = (r_d - r) / 1e-6
    a = ((-math.sin(phi) * (ex - o) + math.cos(phi) * (ey - o) + r * np.sin(phi - al))
         / np.cos(phi - al))
    np.testing.assert_allclose(a, a_fd, rtol=1e-4)
    # the next face past a convex corner, turned by 0.3 rad (3–15 σ off at these samples):
    # beyond the test's χ²(1) bound at 0.999
    al, r = _beyond_end(rho, phi, ex, ey, 0.3, sig, rng)
    assert K.kink_statistic(rho, phi, P, ex, ey, o, o, al, r, np.full(5, sig ** 2), 5) > 10.83


def test_growth_past_a_convex_corner_is_held_back():
    """A ridge (two faces meeting at 110°) seen from 2 m with a 3 cm range σ: the first samples of
    the second face lie inside the gate of the first face's extension. With the growth test the
    first face's line stays within its covariance of the truth (χ² over seeds) and samples are
    refused; without it (the paper's rule) they turn the line. (The end test is off in both, so
    the growth test alone is measured.)"""
    from scipy.stats import chi2

    def nees(prob, seed):
        tr = LineTracker(replace(QUIET, sigma_fixed_m=0.03, grow_test_prob=prob,
                                 end_test_samples=0))
        n, reports = ridge_first_face_nees(tr, seed)
        return n, sum(rep.counts["grow_rejected"] for rep in reports)

    with_test = [nees(0.999, s) for s in range(8)]
    without = [nees(None, s) for s in range(8)]
    assert sum(r for _, r in with_test) > 0 and all(r == 0 for _, r in without)
    assert sum(n for n, _ in without) > chi2.ppf(0.999, 16)
    assert sum(n for n, _ in with_test) < sum(n for n, _ in without) / 2


def test_a_sample_merge_of_duplicates_does_not_count_their_information_twice():
    """Two copies of one estimate (as the children of a split) meet on a sample of the next
    scan and merge there: by covariance intersection the result is the one estimate's, no
    tighter than the same scan through a tracker holding a single copy (variance weighting
    would halve the covariance without a sample)."""
    cfg = replace(QUIET, merge_max_gap_m=None)
    single = LineTracker(cfg)
    single.step(wall_scan(), 0, 0.0)
    dup = LineTracker(cfg)
    dup.step(wall_scan(), 0, 0.0)
    j = int(np.flatnonzero((dup.alive == 1) & (np.abs(dup.X[:, 0] - 3.0) < 0.02))[0])
    b = int(np.flatnonzero(dup.alive == 0)[0])
    for arr in (dup.X, dup.P, dup.RAY, dup.RP, dup.nupd):
        arr[b] = arr[j]
    dup.alive[b] = 1
    dup.fid[b] = 999
    r1 = single.step(wall_scan(), 1, 0.05)
    r2 = dup.step(wall_scan(), 1, 0.05)
    assert any(e.op == "merge" and e.sample_index >= 0 for e in r2.events)
    i1 = int(np.argmin(np.abs(r1.rho - 3.0) + 10 * ~r1.live()))
    i2 = int(np.argmin(np.abs(r2.rho - 3.0) + 10 * ~r2.live()))
    assert np.linalg.det(r2.cov[i2]) >= 0.99 * np.linalg.det(r1.cov[i1])
