"""The scan-level merge of two features that take turns at one surface's samples
(``merge_interleave_switches``): duplicates on one wall drift apart by the sample noise and
stay apart without it; features at different depths and the faces of a corner are never
merged by it (constructed scans)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from pipelines.lines import LinesConfig, LineTracker
from pipelines.lines.synthetic import ScanSimulator

QUIET = LinesConfig(range_sigma="fixed", v_noise_density_mps_sqrthz=0.0,
                    omega_noise_density_radps_sqrthz=0.0)
BEAMS_90 = np.linspace(-math.pi / 4, math.pi / 4, 181)  # 0.5° steps
WALL = [[3.0, -4.0], [3.0, 4.0]]  # ρ = 3 m, φ = 0 from the still vehicle


def _track(cfg: LinesConfig, segments, scans: int, seed: int = 5, duplicate_at: int | None = None):
    """A still vehicle scanning ``segments`` with σ = 1 cm; with ``duplicate_at`` the wall's
    feature is split after that scan into two copies 7.5 mm either side of it with σ_ρ 0.3 mm
    (what two features on one wall become once each fits its half of the samples)."""
    sim = ScanSimulator(np.array(segments, dtype=float), BEAMS_90, 1e-4, 0.05, sigma_m=0.01,
                        seed=seed)
    tr = LineTracker(cfg)
    reports = []
    for k in range(scans):
        reports.append(tr.step(sim.scan(k)[0], k, 0.05 * k))
        if k == duplicate_at:
            j = int(np.flatnonzero((tr.alive == 1) & (np.abs(tr.X[:, 0] - 3.0) < 0.02))[0])
            b = int(np.flatnonzero(tr.alive == 0)[0])
            for arr in (tr.X, tr.P, tr.RAY, tr.RP, tr.nupd, tr.age):
                arr[b] = arr[j]
            tr.alive[b] = 1
            tr.fid[b] = 999
            tr.X[j, 0], tr.X[b, 0] = 3.0 - 0.0075, 3.0 + 0.0075
            tr.P[j] = tr.P[b] = np.diag([0.0003 ** 2, 0.0003 ** 2])
    return tr, reports


def _on_wall(tr: LineTracker) -> np.ndarray:
    return np.flatnonzero((tr.alive == 1) & (np.abs(tr.X[:, 0] - 3.0) < 0.03)
                          & (np.abs(tr.X[:, 1]) < 0.02))


def test_duplicates_that_take_turns_at_a_walls_samples_merge_and_the_survivor_is_unbiased():
    cfg = replace(QUIET, merge_max_gap_m=None)
    tr, reps = _track(cfg, [WALL], 25, duplicate_at=2)
    merges = [e for r in reps for e in r.events
              if e.op == "merge" and "took turns" in e.reason]
    assert merges and merges[0].scan_index == 3 and 999 in merges[0].feature_ids
    (i,) = _on_wall(tr)
    nees_rho = (tr.X[i, 0] - 3.0) ** 2 / tr.P[i, 0, 0]
    assert nees_rho < 9.0, (tr.X[i, 0], math.sqrt(tr.P[i, 0, 0]))


def test_without_the_test_the_duplicates_stay_apart_by_about_the_sample_noise():
    cfg = replace(QUIET, merge_max_gap_m=None, merge_interleave_switches=None)
    tr, _ = _track(cfg, [WALL], 25, duplicate_at=2)
    rows = _on_wall(tr)
    assert len(rows) == 2  # the per-sample merge's ρ-φ test never passes again
    rho = np.sort(tr.X[rows, 0])
    assert rho[1] - rho[0] > 0.008  # each fits its half of the noise (±0.8 σ)
    worst = max((tr.X[r, 0] - 3.0) ** 2 / tr.P[r, 0, 0] for r in rows)
    assert worst > 25.0  # and claims to know ρ to a fraction of a millimetre


def test_a_box_in_front_of_the_wall_and_the_faces_of_a_corner_are_not_merged_by_it():
    box = [[2.7, -0.3], [2.7, 0.3]]  # 0.3 m in front of the wall: contiguous runs of samples
    tr, reps = _track(QUIET, [WALL, box], 10)
    assert not [e for r in reps for e in r.events if "took turns" in e.reason]
    assert np.any((tr.alive == 1) & (np.abs(tr.X[:, 0] - 2.7) < 0.02))
    assert len(_on_wall(tr)) >= 1
    # a concave corner: near it the samples lie in both faces' gates
    corner = [[[3.0, -4.0], [3.0, 0.0]], [[3.0, 0.0], [5.0, 2.0]]]
    tr, reps = _track(QUIET, corner, 10)
    assert not [e for r in reps for e in r.events if "took turns" in e.reason]
    phis = tr.X[tr.alive == 1, 1]
    assert np.any(np.abs(phis) < 0.02) and np.any(np.abs(np.abs(phis) - math.pi / 4) < 0.03)
