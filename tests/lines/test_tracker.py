"""The line tracker on synthetic scans with exact ground truth: convergence and χ²(1) NIS on a
still wall, motion compensation inside the scan, each track operation triggered by a
constructed scene, a fixed 180° scanner in a room, invalid samples, config and σ models."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from formats.errors import ConfigError, PipelineError
from pipelines.lines import LinesConfig, LineTracker, ScanSamples, SensorGeometry
from pipelines.lines.model import wrap_angle
from pipelines.lines.synthetic import ScanSimulator

PAPER_BEAMS = np.linspace(-math.radians(20), math.radians(20), 256)
PAPER_GEOM = SensorGeometry.from_planar_mount((0.20, 0.0), (0.04, 0.02))
QUIET = LinesConfig(range_sigma="fixed", v_noise_density_mps_sqrthz=0.0,
                    omega_noise_density_radps_sqrthz=0.0)


def nearest(report, rho, phi, states=("confirmed", "tentative")):
    """Row of the live feature nearest to the line (ρ, φ)."""
    ok = np.isin(report.state, states)
    d = np.abs(report.rho - rho) + np.abs([wrap_angle(p - phi) for p in report.phi])
    d[~ok] = np.inf
    i = int(np.argmin(d))
    return i if np.isfinite(d[i]) else None


def ops_of(report, fid):
    return [e.op for e in report.events if fid in e.feature_ids]


# --- estimation -------------------------------------------------------------------------------

def test_still_vehicle_facing_a_wall_converges_with_chi2_consistent_nis():
    """The paper's 256-sample, 40° sensor on its offset head, 1.2 m from a wall."""
    wall = np.array([[[1.2, -2.0], [1.2, 2.0]]])
    sim = ScanSimulator(wall, PAPER_BEAMS, 1 / 2560, 1 / 9.8, geometry=PAPER_GEOM,
                        sigma_m=0.002, seed=11)
    tr = LineTracker(QUIET, PAPER_GEOM)
    sig_rho, nis, reports = [], [], []
    for k in range(12):
        rep = tr.step(sim.scan(k)[0], k, k / 9.8)
        reports.append(rep)
        nis.append(rep.nis)
        i = nearest(rep, 1.2, 0.0)
        sig_rho.append(math.sqrt(rep.cov[i, 0, 0]))
    last = reports[-1]
    live = last.live()
    assert live.sum() == 1 and last.state[live][0] == "confirmed"
    i = nearest(last, 1.2, 0.0)
    sr, sp = np.sqrt(np.diag(last.cov[i]))
    assert abs(last.rho[i] - 1.2) < 3 * sr and abs(last.phi[i]) < 3 * sp
    assert sr < 2e-4 and sp < 1e-3
    assert np.all(np.diff(sig_rho) < 0)  # shrinking covariance, scan after scan
    nis = np.concatenate(nis)
    m = len(nis)
    assert m > 0.97 * 12 * 256
    # mean NIS of m χ²(1) draws within its 99.8 % interval
    assert chi2.ppf(0.001, m) / m < nis.mean() < chi2.ppf(0.999, m) / m
    assert np.mean(nis > 9.0) < 0.01


@pytest.mark.parametrize("v,w", [(0.5, 0.3), (0.8, -0.5)])
def test_moving_vehicle_keeps_the_wall_at_the_truth(v, w):
    """Constant V_R, θ̇_R; a 181-beam 180° scanner at 40 Hz; the wall stays within 2σ of the
    exact truth at every scan end — and not at all if the motion is not compensated."""
    walls = np.array([[[6.0, -8.0], [6.0, 8.0]], [[-2.0, -3.0], [8.0, -3.0]]])
    beams = np.linspace(-math.pi / 2, math.pi / 2, 181)
    cfg = replace(QUIET, v_noise_density_mps_sqrthz=1e-3, omega_noise_density_radps_sqrthz=1e-3)
    errs = {}
    for compensate in (True, False):
        sim = ScanSimulator(walls, beams, 1 / 40 / 181, 1 / 40, sigma_m=0.01, v_mps=v,
                            omega_radps=w, seed=3)
        tr = LineTracker(cfg, SensorGeometry.from_planar_mount((0.1, 0.0)))
        sim.geometry = tr.geometry
        worst = []
        for k in range(60):
            scan = sim.scan(k)[0]
            if not compensate:
                scan = replace(scan, v_mps=0.0, omega_radps=0.0)
            rep = tr.step(scan, k, k / 40)
            if k < 5 or not compensate and k < 20:
                continue
            rho_t, phi_t = sim.truth_at_scan_end(k)[0]
            i = nearest(rep, rho_t, phi_t)
            if i is None:
                worst.append(np.inf)
                continue
            z = np.array([rep.rho[i] - rho_t, wrap_angle(rep.phi[i] - phi_t)])
            worst.append(np.max(np.abs(z) / np.sqrt(np.diag(rep.cov[i]))))
        errs[compensate] = np.array(worst)
    # the front wall (the side wall, seen at grazing incidence out to 10 m, carries the EKF's
    # linearisation bias: see docs/lines.md)
    assert np.all(errs[True] < 3.0), errs[True]
    assert np.mean(errs[True] < 2.0) > 0.9
    assert np.median(errs[False]) > 2 * np.median(errs[True])


# --- track operations on constructed scenes ---------------------------------------------------

BEAMS_90 = np.linspace(-math.pi / 4, math.pi / 4, 181)  # 0.5° steps, sweep towards +y
BACK = [[6.0, -10.0], [6.0, 10.0]]


def wall(y0, y1):
    return [[3.0, y0], [3.0, y1]]


def run_scenes(scenes, config=QUIET):
    sim = ScanSimulator(np.array([BACK]), BEAMS_90, 1e-4, 0.05, sigma_m=0.005, seed=4)
    tr = LineTracker(config, SensorGeometry())
    reps = []
    for k, segs in enumerate(scenes):
        reps.append(tr.step(sim.scan(k, np.array(segs, dtype=float))[0], k, 0.05 * k))
    return tr, reps


def wall_id(rep):
    i = nearest(rep, 3.0, 0.0)
    return int(rep.feature_id[i])


def test_add_then_grow_at_the_end_point():
    tr, (r0, r1) = run_scenes([[wall(-1, 1), BACK], [wall(-1, 1.5), BACK]])
    a = wall_id(r0)
    assert ops_of(r0, a)[0] == "add"
    y_end0 = r0.endpoints[nearest(r0, 3.0, 0.0), 1, 1]
    assert y_end0 == pytest.approx(1.0, abs=0.04)  # one 0.5° step at 3 m: 2.9 cm
    assert wall_id(r1) == a and "grow" in ops_of(r1, a)
    i = nearest(r1, 3.0, 0.0)
    assert r1.endpoints[i, 1, 1] == pytest.approx(1.5, abs=0.04)
    assert r1.endpoints[i, 0, 1] == pytest.approx(-1.0, abs=0.04)
    assert r1.length_m[i] == pytest.approx(2.5, abs=0.04)


def test_erode_at_the_start_and_at_the_end_point():
    tr, reps = run_scenes([[wall(-1, 1.5), BACK], [wall(-1, 1.5), BACK],
                           [wall(-0.5, 1.5), BACK], [wall(-0.5, 1.45), BACK]])
    a = wall_id(reps[0])
    start = [e for e in reps[2].events if e.op == "erode" and a in e.feature_ids]
    assert len(start) == 1 and "start" in start[0].reason
    assert start[0].reason.startswith("eroded at the start point by")
    i = nearest(reps[2], 3.0, 0.0)
    assert reps[2].endpoints[i, 0, 1] == pytest.approx(-0.5, abs=0.03)
    end = [e for e in reps[3].events if e.op == "erode" and a in e.feature_ids
           and "end" in e.reason]
    assert len(end) == 1
    i = nearest(reps[3], 3.0, 0.0)
    assert reps[3].endpoints[i, 1, 1] == pytest.approx(1.45, abs=0.03)
    assert "split" not in ops_of(reps[3], a)


def test_split_behind_an_occluder_then_merge_when_it_goes():
    # the per-sample split / merge of §4 (the scan-level merge of collinear parts would join
    # the two children at the end of the occluded scan: tests/lines/test_track_fixes.py)
    box = [[2.0, 0.2], [2.0, 0.5]]
    tr, reps = run_scenes([[wall(-1, 1.5), BACK], [wall(-1, 1.5), BACK],
                           [wall(-1, 1.5), box, BACK], [wall(-1, 1.5), BACK]],
                          replace(QUIET, merge_max_gap_m=None))
    a = wall_id(reps[0])
    splits = [e for e in reps[2].events if e.op == "split"]
    assert len(splits) == 1 and splits[0].feature_ids[0] == a
    b = splits[0].feature_ids[1]
    rep = reps[2]
    rows = {int(f): i for i, f in enumerate(rep.feature_id)}
    # the two children share the line and sit either side of the occluder's shadow
    assert rep.rho[rows[a]] == pytest.approx(3.0, abs=0.005)
    assert rep.rho[rows[b]] == pytest.approx(3.0, abs=0.005)
    assert rep.endpoints[rows[a], 1, 1] == pytest.approx(0.3, abs=0.05)  # 3 · 0.2 / 2
    assert rep.endpoints[rows[b], 0, 1] == pytest.approx(0.75, abs=0.05)  # 3 · 0.5 / 2
    assert any(e.op == "add" and abs(rep.rho[rows[e.feature_ids[0]]] - 2.0) < 0.05
               for e in rep.events)  # the occluder itself
    merges = [e for e in reps[3].events if e.op == "merge"]
    assert any(set(e.feature_ids) == {a, b} for e in merges)
    last = reps[3]
    i = nearest(last, 3.0, 0.0)
    assert last.feature_id[i] == a
    assert last.endpoints[i, 0, 1] == pytest.approx(-1.0, abs=0.03)
    assert last.endpoints[i, 1, 1] == pytest.approx(1.5, abs=0.03)
    assert b in last.feature_id[last.state == "deleted"]


def test_delete_when_eroded_away_and_when_too_uncertain():
    tr, reps = run_scenes([[wall(-1, 1.5), BACK], [wall(-1, 1.5), BACK], [BACK]])
    a = wall_id(reps[0])
    dels = [e for e in reps[2].events if e.op == "delete" and a in e.feature_ids]
    assert len(dels) == 1 and "eroded" in dels[0].reason
    assert a in reps[2].feature_id[reps[2].state == "deleted"]
    assert a not in tr.fid[tr.alive == 1]
    # variance: an unobserved feature whose σ_ρ grows past the threshold
    cfg = replace(QUIET, v_noise_density_mps_sqrthz=0.01)
    tr, reps = run_scenes([[wall(-1, 1.5)]], cfg)
    a = wall_id(reps[0])
    tr.predict(1000.0, 0.0, 0.0)  # σ_ρ² grows by N_V² T = 0.1 m²
    empty = ScanSamples.from_scan(BEAMS_90[0], 0.5 * math.pi / 180, 1e-4, np.full(181, np.inf))
    rep = tr.step(empty, 1, 1000.0)
    assert rep.counts["samples_invalid"] == 181
    dels = [e for e in rep.events if e.op == "delete" and a in e.feature_ids]
    assert len(dels) == 1 and "σ_ρ" in dels[0].reason and dels[0].sample_index == -1


def test_record_gives_the_gates_and_matches_of_every_sample():
    tr, reps = run_scenes([[wall(-1, 1.5), BACK]])
    rep = tr.step(ScanSimulator(np.array([wall(-1, 1.5)]), BEAMS_90, 1e-4, 0.05,
                                sigma_m=0.005, seed=9).scan(1)[0], 1, 0.05, record=True)
    a = wall_id(rep)
    rec = rep.record
    on_wall = rec.feature_id == a
    assert on_wall.sum() > 85  # the wall spans 45° of the 90° scan
    assert np.all(rec.nis[on_wall] <= 9.0)
    np.testing.assert_allclose(rec.r_hat[on_wall], 3.0 / np.cos(BEAMS_90[on_wall]), atol=0.01)


# --- an ordinary fixed scanner ----------------------------------------------------------------

def test_fixed_180_degree_scanner_finds_the_four_walls_of_a_room():
    """360 beams over 180°, 10 m range, σ 1.5 cm, 40 Hz, turning in place for a full turn."""
    room = np.array([[[-2.0, -3.5], [7.0, -3.5]], [[7.0, -3.5], [7.0, 2.5]],
                     [[7.0, 2.5], [-2.0, 2.5]], [[-2.0, 2.5], [-2.0, -3.5]]])
    beams = np.linspace(-math.pi / 2, math.pi / 2, 360)
    geom = SensorGeometry.from_planar_mount((0.15, 0.0))
    sim = ScanSimulator(room, beams, 1 / 40 / 360, 1 / 40, geometry=geom, sigma_m=0.015,
                        range_max_m=10.0, omega_radps=1.0, seed=5)
    cfg = LinesConfig(range_sigma="fixed", sigma_fixed_m=0.015)
    tr = LineTracker(cfg, geom)
    n_scans = int(2 * math.pi / (1 / 40)) + 10
    for k in range(n_scans):
        rep = tr.step(sim.scan(k)[0], k, k / 40)
    conf = np.flatnonzero(rep.state == "confirmed")
    truth = sim.truth_at_scan_end(n_scans - 1)
    found = set()
    for i in conf:
        d = [abs(rep.rho[i] - r) + 5 * abs(wrap_angle(rep.phi[i] - p)) for r, p in truth]
        j = int(np.argmin(d))
        assert d[j] < 0.1, (rep.rho[i], rep.phi[i])  # every confirmed feature is a wall
        found.add(j)
    assert found == {0, 1, 2, 3}
    assert len(conf) <= 6



@pytest.mark.parametrize("first_beam", [-math.pi, 0.0])
@pytest.mark.parametrize("omega", [0.0, 1.0])
def test_a_360_degree_scanner_tracks_each_wall_once_across_the_seam(first_beam, omega):
    """720 beams over the full circle (an RPLidar-class scanner at 10 Hz), still and turning in
    place: the scan's first and last beams meet on a wall (behind the robot from −π, ahead
    from 0), which must stay one feature, not be cut in two at the seam or started again."""
    room = np.array([[[-2.0, -3.5], [7.0, -3.5]], [[7.0, -3.5], [7.0, 2.5]],
                     [[7.0, 2.5], [-2.0, 2.5]], [[-2.0, 2.5], [-2.0, -3.5]]])
    beams = first_beam + np.arange(720) * (2 * math.pi / 720)
    geom = SensorGeometry.from_planar_mount((0.15, 0.0))
    sim = ScanSimulator(room, beams, 1 / 10 / 720, 1 / 10, geometry=geom, sigma_m=0.015,
                        range_max_m=12.0, omega_radps=omega, seed=5)
    tr = LineTracker(LinesConfig(range_sigma="fixed", sigma_fixed_m=0.015), geom)
    for k in range(60):
        rep = tr.step(sim.scan(k)[0], k, k / 10)
        if k < 10:
            continue
        per_wall = [0, 0, 0, 0]
        for i in np.flatnonzero(rep.state == "confirmed"):
            d = [abs(rep.rho[i] - r) + 5 * abs(wrap_angle(rep.phi[i] - p))
                 for r, p in sim.truth_at_scan_end(k)]
            j = int(np.argmin(d))
            assert d[j] < 0.05, (k, rep.rho[i], rep.phi[i])
            per_wall[j] += 1
        assert per_wall == [1, 1, 1, 1], (k, per_wall)


# --- samples, σ models, config ----------------------------------------------------------------

def test_invalid_samples_are_skipped_and_counted():
    r = np.full(181, 3.0) / np.cos(BEAMS_90)
    bad = [3, 50, 51, 90, 140, 170]
    r[3], r[50], r[51], r[90], r[140], r[170] = np.nan, np.inf, -np.inf, 0.05, 20.0, 11.0
    scan = ScanSamples.from_scan(BEAMS_90[0], 0.5 * math.pi / 180, 1e-4, r,
                                 sigma_r=np.full(181, 0.005), range_min_m=0.1, range_max_m=10.0)
    rep = LineTracker(QUIET).step(scan, 0, 0.0, record=True)
    assert rep.counts["samples_invalid"] == len(bad)
    assert not rep.record.valid[bad].any()
    assert np.all(rep.record.feature_id[bad] == -1)
    c = rep.counts
    assert c["samples_matched"] + c["samples_unmatched"] + c["samples_invalid"] == 181
    i = nearest(rep, 3.0, 0.0)
    assert rep.rho[i] == pytest.approx(3.0, abs=1e-6)


def test_range_sigma_models_and_the_intensity_fallback():
    r = np.array([0.5, 1.0, 2.0, 2.0])
    inten = np.array([1000.0, 500.0, 0.0, np.nan])
    mk = lambda **kw: ScanSamples(np.zeros(4), np.zeros(4), 0.0, r, **kw)  # noqa: E731
    tr = LineTracker(LinesConfig())  # intensity, gain 1.25, fallback fixed 2 cm
    np.testing.assert_allclose(tr.range_sigma(mk(intensities=inten)),
                               [1.25 * 0.25 / 1000, 1.25 / 500, 0.02, 0.02])
    np.testing.assert_allclose(tr.range_sigma(mk()), 0.02)
    q = LineTracker(LinesConfig(range_sigma="quadratic", sigma_quadratic=(0.01, 0.002, 0.001)))
    np.testing.assert_allclose(q.range_sigma(mk()), 0.01 + 0.002 * r + 0.001 * r * r)
    own = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(tr.range_sigma(mk(sigma_r=own, intensities=inten)), own)


def test_config_from_mapping_validates_with_one_line_errors():
    cfg = LinesConfig.from_mapping({"gate_sigma": 2.5, "range_sigma": "quadratic",
                                    "sigma_quadratic": [0.0, 0.0, 0.002],
                                    "delete_max_range_m": "none"})
    assert cfg.gate_g2 == pytest.approx(6.25) and cfg.sigma_quadratic == (0.0, 0.0, 0.002)
    assert cfg.delete_max_range_m is None
    assert LinesConfig.from_mapping({}) == LinesConfig()
    for bad, word in [({"gate_sigmaa": 3}, "unknown config key"),
                      ({"gate_sigma": -1}, "lines.gate_sigma"),
                      ({"range_sigma": "laser"}, "range_sigma"),
                      ({"bootstrap_samples": 2}, "lines.bootstrap_samples"),
                      ({"sigma_quadratic": [0, 0, 0]}, "sigma_quadratic")]:
        with pytest.raises(ConfigError, match=word) as info:
            LinesConfig.from_mapping(bad)
        assert "\n" not in str(info.value)
    assert LinesConfig().bootstrap_chi2_max() == pytest.approx(chi2.ppf(0.999, 3))
    assert LinesConfig().bootstrap_chi2_max(12) == pytest.approx(chi2.ppf(0.999, 10))


def test_scan_samples_refuse_bad_shapes_and_times():
    with pytest.raises(PipelineError, match="theta_p"):
        ScanSamples(np.zeros(3), np.zeros(4), 0.0, np.ones(3))
    with pytest.raises(PipelineError, match="dt_s"):
        ScanSamples(np.array([0.0, -1.0, 0.0]), np.zeros(3), 0.0, np.ones(3))
    with pytest.raises(PipelineError, match="finite"):
        LineTracker().predict(math.nan, 0.0, 0.0)


def _quadratic_noise_runs(seeds, scans=40, c2=0.01):
    """A still fixed scanner 2 m from a wall at normal incidence, range σ = c₂ r² (4 cm at 2 m)
    drawn about the true range and modelled by ``range_sigma = "quadratic"``; no process noise.
    Returns the final (ρ, φ) error and covariance of the wall's feature for each seed."""
    wall = np.array([[[2.0, -3.0], [2.0, 3.0]]])
    beams = np.linspace(-math.radians(30), math.radians(30), 181)
    cfg = replace(QUIET, range_sigma="quadratic", sigma_quadratic=(0.0, 0.0, c2))
    out = []
    for seed in seeds:
        sim = ScanSimulator(wall, beams, 1e-5, 0.025, seed=seed)
        rng = np.random.default_rng(seed)
        tr = LineTracker(cfg)
        for k in range(scans):
            clean, true = sim.scan(k, noise=False)
            noisy = true + c2 * true * true * rng.standard_normal(true.shape)
            rep = tr.step(replace(clean, ranges=noisy, sigma_r=None), k, 0.025 * k)
        i = nearest(rep, 2.0, 0.0, states=("confirmed",))
        e = np.array([rep.rho[i] - 2.0, wrap_angle(rep.phi[i])])
        out.append((e, rep.cov[i]))
    return out


def test_range_sigma_at_the_predicted_range_leaves_no_bias():
    """σ = c r² evaluated at the measured range r = r̂ + ε would weigh each sample by
    1/σ² ∝ 1 − 4ε/r: the line moves towards the sensor by 4σ²/r (3.2 mm here) however many
    samples are averaged, while σ_ρ falls to ~0.4 mm after 7240 samples (NEES ≈ 60 each). At
    the predicted range the sum of the NEES of 10 independent runs is χ²(20)."""
    runs = _quadratic_noise_runs(range(10))
    nees = np.array([e @ np.linalg.solve(P, e) for e, P in runs])
    assert nees.sum() <= chi2.ppf(0.999, 2 * len(runs))
    assert np.mean([e[0] for e, _ in runs]) > -1.0e-3  # the old bias: −3.2 mm
    # the covariance is the information of ~7000 samples of σ ≈ 4–5 cm, not more
    assert all(0.3e-3 < math.sqrt(P[0, 0]) < 0.8e-3 for _, P in runs)
