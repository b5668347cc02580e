"""The scan-level end test (``pipelines/lines/endtest.py``): the frames it brings samples into,
its statistics on constructed samples (false alarms at its level, the turn found where it is),
and a convex corner that the paper's rule lets into a feature's extent."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pipelines.lines import LinesConfig, LineTracker
from pipelines.lines import endtest as E
from pipelines.lines.model import wrap_angle
from pipelines.lines.motion import compose_planar
from tests.lines.conftest import ridge_first_face_nees

QUIET = LinesConfig(range_sigma="fixed", v_noise_density_mps_sqrthz=0.0,
                    omega_noise_density_radps_sqrthz=0.0)


def test_frames_to_last_is_the_composed_unicycle() -> None:
    rng = np.random.default_rng(2)
    n = 50
    dt = rng.uniform(1e-4, 5e-3, n)
    v = rng.uniform(-1.0, 1.5, n)
    w = rng.uniform(-2.0, 2.0, n)
    w[::7] = 0.0
    poses = [np.zeros(3)]  # frame k in frame 0
    for k in range(1, n):
        poses.append(compose_planar(poses[-1], v[k], w[k], dt[k]))
    last = poses[-1]
    c, s = math.cos(last[2]), math.sin(last[2])
    got = E.frames_to_last(dt, v, w)
    for k in (0, 13, n - 1):
        p = poses[k]
        want = np.array([c * (p[0] - last[0]) + s * (p[1] - last[1]),
                         -s * (p[0] - last[0]) + c * (p[1] - last[1]),
                         wrap_angle(p[2] - last[2])])
        np.testing.assert_allclose(got[k, :2], want[:2], atol=1e-12)
        assert wrap_angle(got[k, 2] - want[2]) == pytest.approx(0.0, abs=1e-12)


def _samples(rho, phi, n, sig, rng, turn_at=None, delta=0.0):
    """n beams from the origin on the line (ρ, φ), the last ones on a line turned by δ about the
    point of sample ``turn_at``; returns origins, angles, ranges, variances."""
    al = phi + np.linspace(-0.5, 0.5, n)
    r = (rho / np.cos(phi - al))
    if turn_at is not None:
        e = r[turn_at] * np.array([math.cos(al[turn_at]), math.sin(al[turn_at])])
        phi2 = phi + delta
        rho2 = e @ np.array([math.cos(phi2), math.sin(phi2)])
        tail = slice(turn_at + 1, n)
        r[tail] = rho2 / np.cos(phi2 - al[tail])
    r = r + rng.normal(0.0, sig, n)
    return np.zeros(n), np.zeros(n), al, r, np.full(n, sig * sig)


def test_kinked_tail_false_alarms_at_its_level() -> None:
    rng = np.random.default_rng(0)
    cfg = LinesConfig()
    t2 = cfg.end_test_chi2_max
    P = np.diag([1e-6, 1e-6])
    alarms = sum(E.kinked_tail(2.0, 0.3, P, *_samples(2.0, 0.3, 40, 0.01, rng),
                               cfg.end_test_samples, t2) > 0 for _ in range(3000))
    assert alarms <= 3000 * (1 - cfg.end_test_prob) * 3 + 2  # level 1e-3 (Bonferroni: ≤)


def test_kinked_tail_finds_the_turn() -> None:
    rng = np.random.default_rng(1)
    cfg = LinesConfig()
    P = np.diag([1e-7, 1e-7])
    found = [E.kinked_tail(2.0, 0.3, P, *_samples(2.0, 0.3, 40, 0.005, rng, turn_at=35,
                                                     delta=0.6),
                           cfg.end_test_samples, cfg.end_test_chi2_max) for _ in range(50)]
    assert np.mean(np.isin(found, [3, 4, 5])) > 0.9  # 4 samples past the turn


def test_likelier_tail() -> None:
    own = np.array([0.5, 1.0, 0.2, 6.0, 7.5, 8.0])
    oth = np.array([9.0, 8.0, 7.0, 0.3, 0.1, 0.4])
    ok = np.array([False, True, True, True, True, True])
    assert E.likelier_tail(own, oth, ok, 14.0) == 3
    assert E.likelier_tail(own, oth, ok, 30.0) == 0  # not enough evidence
    ok[-2] = False  # the run must reach the end inside the other's gate
    assert E.likelier_tail(own, oth, ok, 1.0) == 1


def test_a_convex_corner_the_paper_lets_in_is_pushed_back_out() -> None:
    """A ridge (two faces at 110°) from 2 m, 3 cm range σ, with the growth test off (the
    paper's rule: the first samples past the end point are applied at once, and the end ray
    moves onto the next face). The end test pulls the ray back each scan: the first face's
    line stays much closer to the truth (NEES over seeds) and it records its erosions."""
    def run(end_samples, seed):
        tr = LineTracker(replace(QUIET, sigma_fixed_m=0.03, grow_test_prob=None,
                                 end_test_samples=end_samples))
        n, reports = ridge_first_face_nees(tr, seed)
        return n, sum("end test" in e.reason for rep in reports for e in rep.events)

    on = [run(6, s) for s in range(8)]
    off = [run(0, s) for s in range(8)]
    assert sum(x for _, x in on) > 0 and all(x == 0 for _, x in off)
    assert sum(n for n, _ in on) < sum(n for n, _ in off) / 2


@pytest.mark.parametrize("turn_after", [0, 2, 4])
def test_a_refused_growth_keeps_the_samples_before_its_turn(turn_after: int) -> None:
    """Six held samples past a feature's end point, the first ``turn_after`` still on its line
    and the rest on a face turned by 60° there: the change point the refusal splits at."""
    from pipelines.lines import kernel as Kn

    rho, phi = 2.0, 0.0  # the line x = 2, end point at y = 0.3 (the sweep goes to +y)
    X = np.array([[rho, phi]])
    P = np.array([np.diag([1e-8, 1e-8])])
    RAY = np.zeros((1, 2, 2))
    Kn.beam_line(0.0, 0.0, math.atan2(0.3, 2.0), RAY[0, 1])
    y = 0.3 + 0.02 * np.arange(1, 7)
    x = np.full(6, 2.0)
    corner = np.array([2.0, y[turn_after - 1] if turn_after else 0.3])
    d = np.array([math.cos(math.radians(120)), math.sin(math.radians(120))])  # 60° turn
    for i in range(turn_after, 6):
        s = (y[i] - corner[1]) / d[1]
        x[i], y[i] = corner + s * d
    al = np.arctan2(y, x)
    r = np.hypot(x, y)
    g = np.zeros(6)
    keep = Kn._grow_keep(X, P, RAY, 0, g.copy(), g.copy(), al, r, np.full(6, 1e-6), 6, 6,
                         np.zeros(2), np.zeros(2))
    assert keep == turn_after


@pytest.mark.parametrize("noise_seed", [None, 1])
def test_the_sample_that_stops_a_run_near_the_line_is_the_end_tests_witness(noise_seed) -> None:
    """A feature on the face x = 2 whose end ray sits three beams past a convex corner (the
    next face turns away by 34°): those three samples pass its gate (offsets 0–2.7 cm, σ 1 cm)
    and the one after fails it by a little. Alone the three do not show the turn; with the
    sample that stopped the run (``grow_test_turn_sigma``) they do, and the end ray moves
    back to the corner."""
    from pipelines.lines import ScanSamples
    from pipelines.lines import kernel as Kn
    from pipelines.lines.synthetic import cast

    step = math.radians(0.5)
    beams = -0.2 + step * np.arange(70)
    segs = np.array([[[2.0, -1.0], [2.0, 0.3]], [[2.0, 0.3], [2.6, 1.2]]])
    r = cast(np.zeros((70, 2)), beams, segs)
    if noise_seed is not None:
        r = r + np.random.default_rng(noise_seed).normal(0.0, 0.01, 70)
    first_b = int(np.searchsorted(beams, math.atan2(0.3, 2.0)))  # first beam on the next face

    def run(turn_sigma):
        tr = LineTracker(replace(QUIET, sigma_fixed_m=0.01, grow_test_turn_sigma=turn_sigma))
        tr._compact(8)
        tr.alive[0], tr.fid[0], tr.nupd[0], tr._next_id[0] = 1, 0, 100, 1
        tr.X[0] = (2.0, 0.0)
        tr.P[0] = np.diag([1e-6, 1e-6])
        Kn.beam_line(0.0, 0.0, beams[0] - 0.5 * step, tr.RAY[0, 0])
        Kn.beam_line(0.0, 0.0, beams[first_b + 2] + 0.5 * step, tr.RAY[0, 1])
        scan = ScanSamples.from_scan(beams[0], step, 1e-5, r, sigma_r=np.full(70, 0.01),
                                     range_min_m=0.1, range_max_m=10.0)
        rep = tr.step(scan, 0, 0.0)
        i = int(np.flatnonzero(rep.feature_id == 0)[0])
        return [e for e in rep.events if "end test" in e.reason], float(rep.endpoints[i, 1, 1])

    ev, end_y = run(6.0)
    assert [e.sample_index for e in ev] == [first_b] and end_y == pytest.approx(0.3, abs=0.005)
    ev, end_y = run(0.0)  # no witness: the three stay inside the extent
    assert ev == [] and end_y > 0.33
