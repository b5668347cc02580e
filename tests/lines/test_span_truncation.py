"""The range span's cut (``lines.span_truncation``): a reading outside [range_min, range_max]
is not reported, so a reported sample is its Gaussian truncated to the span. The kernel's
moments against scipy's truncated normal, the slope ∂E/∂r̂ against finite differences, and a
still scanner whose wall runs out to the span's end: unbiased and χ²-consistent with the model,
tilted without it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2, truncnorm

from formats.errors import ConfigError
from pipelines.lines import LinesConfig, LineTracker, SensorGeometry
from pipelines.lines.kernel import span_truncation
from pipelines.lines.synthetic import ScanSimulator

CASES = [  # r̂, σ, range_min, range_max
    (2.4, 0.08, 0.4, 2.5),    # near the far end: the laser-lines sample log's wall
    (2.5, 0.08, 0.4, 2.5),    # at the end: half the Gaussian cut
    (2.7, 0.08, 0.4, 2.5),    # predicted beyond it: what is reported sits just inside
    (0.45, 0.05, 0.4, 2.5),   # near the near end
    (1.0, 0.4, 0.8, 1.3),     # both ends within a σ
    (1.0, 0.01, 0.0, math.inf),  # a SICK at 1 m: nothing cut
]


@pytest.mark.parametrize("r_hat,sigma,rmin,rmax", CASES)
def test_moments_are_those_of_scipys_truncated_normal(r_hat, sigma, rmin, rmax):
    """Inside the span: the moments of N(r̂, σ²) cut to it. A prediction beyond an end (a
    surface there returns nothing, so the sample's surface is inside) takes the shift and
    variance at that end."""
    out = np.zeros(2)
    span_truncation(r_hat, sigma, rmin, rmax, out)
    rc = min(max(r_hat, rmin), rmax)
    ref = truncnorm((rmin - rc) / sigma, (rmax - rc) / sigma, loc=rc, scale=sigma)
    mean, var = ref.stats(moments="mv")
    assert rc + out[0] == pytest.approx(float(mean), abs=1e-9 * sigma)
    assert sigma * sigma * out[1] == pytest.approx(float(var), rel=1e-7)


def test_beyond_an_end_the_shift_and_variance_stay_those_at_the_end():
    """At the end half the Gaussian is cut: m = −σ √(2/π), g = 1 − 2/π; no further."""
    at, past = np.zeros(2), np.zeros(2)
    span_truncation(2.5, 0.08, 0.4, 2.5, at)
    span_truncation(3.5, 0.08, 0.4, 2.5, past)
    assert np.array_equal(at, past)
    assert at[0] == pytest.approx(-0.08 * math.sqrt(2 / math.pi), rel=1e-6)
    assert at[1] == pytest.approx(1 - 2 / math.pi, rel=1e-6)


@pytest.mark.parametrize("r_hat,sigma,rmin,rmax", [c for c in CASES if c[2] < c[0] < c[3]])
def test_the_slope_of_the_truncated_mean_is_its_variance_over_sigma_squared(r_hat, sigma, rmin,
                                                                            rmax):
    """g = ∂E[r]/∂r̂ (σ held): what makes ν' = (r − r̂ − m)/g, R' = σ²/g the linearised
    truncated model."""
    out = np.zeros(2)
    h = 1e-6
    span_truncation(r_hat + h, sigma, rmin, rmax, out)
    up = r_hat + h + out[0]
    span_truncation(r_hat - h, sigma, rmin, rmax, out)
    down = r_hat - h + out[0]
    span_truncation(r_hat, sigma, rmin, rmax, out)
    assert (up - down) / (2 * h) == pytest.approx(out[1], rel=1e-5)


def test_far_from_both_ends_nothing_changes_exactly():
    out = np.zeros(2)
    span_truncation(10.0, 0.02, 0.1, 30.0, out)
    assert out[0] == 0.0 and out[1] == 1.0
    span_truncation(1e3, 1.0, 0.0, math.inf, out)
    assert out[0] == 0.0 and out[1] == 1.0


BEAMS = np.linspace(-math.radians(40), math.radians(40), 161)
PHI_W = 0.35  # the wall's normal: its far end (≈ 3.3 m) on one side of the fan only


def _wall_runs(seeds, truncation, scans=10, sigma=0.05, rmax=2.3):
    """A still fixed scanner 2 m from a turned wall whose ranges run from 2 m past
    ``rmax``; a reading beyond ``rmax`` is reported +inf. Final (ρ, φ) error and covariance of
    the feature with the most information, per seed."""
    n = np.array([math.cos(PHI_W), math.sin(PHI_W)])
    t = np.array([-n[1], n[0]])
    wall = np.array([[2.0 * n - 4.0 * t, 2.0 * n + 4.0 * t]])
    cfg = LinesConfig(range_sigma="fixed", v_noise_density_mps_sqrthz=0.0,
                      omega_noise_density_radps_sqrthz=0.0, span_truncation=truncation)
    out = []
    for seed in seeds:
        sim = ScanSimulator(wall, BEAMS, 1e-4, 0.05, sigma_m=sigma, range_max_m=rmax, seed=seed)
        tr = LineTracker(cfg, SensorGeometry())
        for k in range(scans):
            rep = tr.step(sim.scan(k)[0], k, 0.05 * k)
        live = np.nonzero(rep.live())[0]
        i = live[np.argmin([rep.cov[j, 1, 1] for j in live])]
        out.append((np.array([rep.rho[i] - 2.0, rep.phi[i] - PHI_W]), rep.cov[i]))
    return out


def test_a_wall_out_to_the_spans_end_is_not_tilted_and_its_nees_is_chi2():
    """Without the model the far samples read short (the long draws are cut) and turn the
    line towards the sensor by ~4 mrad (≈ 2 σ_φ) on every seed; with it the mean error is
    within noise of zero and the NEES of 24 independent runs sums to χ²(48)."""
    seeds = range(24)
    runs = _wall_runs(seeds, truncation=True)
    dphi = np.array([e[1] for e, _ in runs])
    sem = dphi.std(ddof=1) / math.sqrt(len(dphi))
    assert abs(dphi.mean()) < 3 * sem
    nees = sum(float(e @ np.linalg.solve(P, e)) for e, P in runs)
    assert chi2.ppf(0.001, 2 * len(runs)) < nees < chi2.ppf(0.999, 2 * len(runs))

    old = np.array([e[1] for e, _ in _wall_runs(seeds, truncation=False)])
    old_sem = old.std(ddof=1) / math.sqrt(len(old))
    assert old.mean() < -5 * old_sem and old.mean() < -2e-3


def test_with_both_ends_far_the_model_changes_nothing():
    """A 2 cm scanner 2 m from its wall with a 30 m span: identical estimates either way."""
    res = {}
    for truncation in (True, False):
        rows = _wall_runs([3], truncation, scans=4, sigma=0.02, rmax=30.0)
        res[truncation] = rows[0]
    assert np.array_equal(res[True][0], res[False][0])
    assert np.array_equal(res[True][1], res[False][1])


def test_the_switch_is_a_checked_boolean():
    assert LinesConfig.from_mapping({"span_truncation": False}).span_truncation is False
    with pytest.raises(ConfigError, match="span_truncation"):
        LinesConfig.from_mapping({"span_truncation": "maybe"})
