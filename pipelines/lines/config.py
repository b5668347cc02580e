"""Parameters of the EKF line-segment tracker (Pears 2000, "Feature extraction and tracking for
scanning range sensors", Robotics and Autonomous Systems 33).

The paper gives the algorithm's structure but few numbers: n = 5 ("typically five") samples to
bootstrap a feature and the split window n δθ_p are stated; the validation gate g, the delete
thresholds, the merge overlap and the vehicle-motion noise are described but not given. Every
such value is a documented field here (see ``docs/lines.md`` for how each was read). Thresholds
that depend on the sensor are expressed so that they scale with it: the gate and the merge
overlap in standard deviations, the split window in angular steps δθ_p of the scan, the motion
noise as densities (independent of the sample rate).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from pipelines.common.checks import (
    Rule,
    check_fields,
    choice,
    config_error,
    integer,
    number,
    optional,
)

_SIGMA_NOTE = "a standard deviation"

LINES_RULES: dict[str, Rule] = {
    "bootstrap_samples": integer(ge=3, note="a line fit with a covariance needs 3 points"),
    "bootstrap_max_sigma_phi_rad": number(gt=0),
    "bootstrap_max_samples": integer(ge=3),
    "bootstrap_max_gap_steps": number(gt=0),
    "bootstrap_chi2_prob": optional(number(gt=0, lt=1, note="a χ² probability; none disables")),
    "gate_sigma": number(gt=0),
    "range_sigma": choice("auto", "intensity", "fixed", "quadratic"),
    "range_sigma_fallback": choice("fixed", "quadratic"),
    "intensity_gain_m": number(gt=0),
    "intensity_sigma_axis": choice("range", "depth"),
    "sigma_fixed_m": number(gt=0, note=_SIGMA_NOTE),
    "sigma_quadratic": Rule("vector", size=3),
    "sigma_min_m": number(gt=0, note="a floor that keeps every range variance positive"),
    "span_truncation": Rule("bool"),
    "v_noise_density_mps_sqrthz": number(ge=0),
    "omega_noise_density_radps_sqrthz": number(ge=0),
    "grow_test_samples": integer(ge=2, note="the test needs two samples past the end point"),
    "grow_test_prob": optional(number(gt=0, lt=1, note="a χ² probability; none disables")),
    "grow_test_turn_sigma": number(ge=0, note="0: a gate failure is never a turn's evidence"),
    "end_test_samples": integer(ge=0, note="0 disables the end test"),
    "end_test_prob": optional(number(gt=0, lt=1, note="a χ² probability; none disables")),
    "split_misses": integer(ge=1),
    "split_window_steps": integer(ge=0),
    "merge_sigma": number(gt=0),
    "merge_interleave_switches": optional(integer(ge=1, note="none disables the test")),
    "merge_max_gap_m": optional(number(ge=0, note="none disables the scan-level merge")),
    "endpoint_min_angle_rad": number(ge=0, lt=1.5),
    "delete_sigma_rho_m": number(gt=0),
    "delete_sigma_phi_rad": number(gt=0),
    "delete_max_range_m": optional(number(gt=0)),
    "delete_min_length_m": number(ge=0),
    "confirm_samples": integer(ge=1),
}


@dataclass(frozen=True)
class LinesConfig:
    """Every threshold of the line tracker, with the paper's value where it gives one.

    Every field is checked on construction (:data:`LINES_RULES`): a bad value is a
    ``ConfigError`` naming the key. Build one from a TOML / ``--set`` mapping with
    :meth:`from_mapping`.

    Attributes:
        bootstrap_samples: n, consecutive unmatched valid samples that start a feature
            (Pears 2000 §3.6 and §4: "typically five"): the fewest a new feature is fitted to.
            Default 5.
        bootstrap_max_sigma_phi_rad: not in the paper. The window keeps growing past n
            unmatched samples until the fit's σ_φ is at most this (or it holds
            ``bootstrap_max_samples``). Five samples over the paper's 0.16° steps span ~2 cm at
            1 m, so σ_φ ≈ 10°; a Gaussian in (ρ, φ) that wide misplaces the true line by the
            curvature ρ (1 − cos Δφ) ≈ 1.5 cm, far outside its ~1 mm width across the line, and
            the EKF then converges to a wrong line with a small covariance (the paper's
            "slightly off" initial estimates and its fragmentation). 0.05 rad (2.9°, a
            curvature offset of ρ (1 − cos σ_φ) ≈ 1.2 mm at 1 m): chosen over the 0.02 rad
            before by measurement, on the held-out ``laser-lines`` seeds 20–31 and the
            ``laser-building`` tour, not the sample log: a face seen at grazing incidence gives
            fewer unmatched samples a scan than 0.02 rad needs and was never started (seeds:
            63 → 71 of 72 visible segments tracked, 98.2 → 98.3 % within 2σ; tour: 80 → 81 of
            81, 83.9 → 93.5 % of visible segment-scans, 96.2 → 95.5 % within 2σ). 0.2 rad
            starts too loose (the sample log: 86.9 % within 2σ).
        bootstrap_max_samples: the most samples a bootstrap window holds (it then slides). 40.
        bootstrap_max_gap_steps: not in the paper. Invalid samples (NaN, ±inf, out of span)
            inside a bootstrap window are skipped, not a reason to restart it: they are no
            evidence about the line. The window restarts only when the beam direction has
            moved more than this many median beam steps |Δα| past the window's newest sample
            (an invalid run of up to this − 1 samples is bridged, e.g. a NaN in every 5th
            sample; a longer hole may hide a range jump). Chosen as 4: one dropout in every
            2–5 samples (gaps of 2–3 steps) keeps the window, while the χ² test still guards
            it against a corner hidden in a short hole. Before this, one NaN in every 5th sample
            stopped every feature from starting.
        bootstrap_chi2_prob: not in the paper. The n bootstrap samples must fit their line:
            Σ (r_i − r̂_i)² / σ_i² ≤ the χ²(n − 2) quantile at this probability, else the oldest
            sample is dropped and the window slides on (keeps a corner or a range jump inside
            the window from starting a bad feature). ``None``: no test. 0.999.
        gate_sigma: g of the validation gate ν² / S ≤ g² (eq. 27: "lies within g standard
            deviations"; the value is not given). 3.0 (g² = 9, P = 0.9973 for χ²(1)).
        range_sigma: per-sample range σ_r: ``"intensity"`` (Appendix B: σ_r = k r² / I, the
            detector σ ∝ 1/I scaled by the triangulation gain ∝ r²), ``"fixed"``
            (``sigma_fixed_m``), ``"quadratic"`` (σ_r = a + b r + c r², ``sigma_quadratic``) or
            ``"auto"`` (the default): in a ``scanloc run``, ``"intensity"`` for a scanner on an
            articulated head (the paper's sensor, whose intensity is the calibrated detector
            signal) and ``"fixed"`` for an ordinary 2-D scanner (head ``fixed``: a SICK's or
            Hokuyo's intensities are in its driver's units, which ``intensity_gain_m`` was not
            calibrated for); a tracker used on its own reads it as ``"intensity"``. Used when
            a scan brings no σ_r of its own.
        range_sigma_fallback: the model for a sample without a usable intensity (no intensity
            channel, or I ≤ 0 / not finite) under ``range_sigma = "intensity"``.
        intensity_gain_m: k of σ_r = k r² / I (m⁻¹ times intensity units). The ``laser-lines``
            simulator's calibration: σ₁ I_max = 1.25e-3 m⁻¹ × 1000 = 1.25.
        intensity_sigma_axis: what the calibration gives: ``"range"`` (σ_r directly, as the
            simulator) or ``"depth"`` (σ_z along the projection axis; eq. 26 then gives
            σ_r = σ_z / cos θ_p).
        sigma_fixed_m: σ_r of the ``"fixed"`` model (2 cm: a SICK / Hokuyo class scanner).
        sigma_quadratic: (a, b, c) of the ``"quadratic"`` model in m, -, m⁻¹. Default
            (0, 0, 1.25e-3): the triangulation law σ₁ r² that the repeatability of Table A.1
            follows up to 1 m (3σ = 0.1 cm at 0.5 m, 0.4 cm at 1 m).
        sigma_min_m: floor on every σ_r.
        span_truncation: not in the paper. A range drawn outside the scan's [range_min,
            range_max] is not reported (REP 117), so near the span's ends the reported samples
            read short (long) on average: with ``True`` each sample's predicted range and
            variance are those of its Gaussian truncated to the span (docs/lines.md, "Range
            span"); ``False`` takes every sample as untruncated, as the paper does. It changes
            nothing where both ends are more than 8 σ_r away (a SICK's or Hokuyo's 2 cm
            against metres of span). On the ``laser-lines`` sample log, whose σ_r grows to
            9 cm at the 2.5 m end, the far samples of the wall beside the path read 0.24 σ
            short, which had tilted the feature started there by 3 σ. True.
        v_noise_density_mps_sqrthz: N_V, density of the white error on V_R. Pears 2000 eq. 9–12
            gives a per-sample σ_VR (Q = (Δt σ sin φ)² ...) without a value, which would make the
            filter depend on the sample rate; as a density the variance added over a time T is
            N² T whatever the rate (paper's form: N² = σ_VR² Δt). The odometry's own share is
            derived from its error process: white σ per message at rate f, integrated by the
            runner over its intervals, gives N = σ / √f (``laser-lines``: 5 mm/s at 50 Hz,
            7.1e-4 m/s/√Hz); a constant scale or bias b adds b τ over a gap τ, which N covers
            while τ ≤ N² / b² (docs/lines.md, "Consistency"). With only that share the
            features are not consistent (held-out seeds 20–31: 88 % of confirmed track-scans
            within 2σ): without process noise the estimate never forgets the errors of its
            start (tail errors of bootstraps of far oblique faces, two features on one face
            sharing its samples), exact odometry included. 0.05 m/s/√Hz with N_θ̇ = 0.01 is
            what those held-out seeds need (97.7 %; N_V = 0.02: 97.5 %; N_θ̇ = 7.1e-4: 91.7 %),
            measured there, not on the sample log (seed 4).
        omega_noise_density_radps_sqrthz: N_θ̇, the same for θ̇_R. 0.01 rad/s/√Hz.
        grow_test_samples: not in the paper (its "ridge overshoot"). A growing feature's
            samples past its end point are held, not applied, until this many m have come;
            then (and at every further one, and when the growth stops) the held samples are
            tested against a line that turns at the end point (one free angle δ, the
            likelihood-ratio statistic T = (aᵀS⁻¹ν)² / aᵀS⁻¹a with a = ∂r̂/∂δ, χ²(1) when they
            lie on the feature's line; ``kernel.kink_statistic``). Past a convex corner the
            first samples of the next face lie inside the gate of the current face's grazing
            extension, and pulled its line round by several σ (``laser-lines``: ``box1_face3``
            by 3–4° with σ_φ 1°, ``ridge_a`` into ``ridge_b``, which was never tracked). If the
            test fails, the held samples are unmatched (they go to the bootstrap window and
            can start the next face) and the feature stops growing in this scan; else the
            oldest is applied, so the end point lags the beam by m − 1 samples. 5 (n, the
            samples of a bootstrap, the fewest that fix a line).
        grow_test_prob: the growth test's χ²(1) probability; ``None``: no test (a sample
            past the end point that passes the gate is applied at once, as in the paper).
            0.999: the test runs once per held sample along a growing wall, so a false stop
            (a split the scan-level merge joins again) is rare along a few hundred samples.
        grow_test_turn_sigma: not in the paper. When a held growth stops because a sample
            fails the gate by less than this many σ (√NIS; a turn, where a jump to another
            surface fails by far more), that sample joins the growth test as evidence (it is not
            applied): the next face's first samples past a convex corner are often too few to
            show the turn alone. The end test takes the valid sample after a feature's run
            (before it, at the start) the same way. 0: the held samples alone decide.
        end_test_samples: not in the paper. After each scan, a feature whose first or last q
            ≤ this many matched samples turn its line (the growth test's statistic about the
            point of the sample before them) gets that sample's ray, and where two features'
            runs meet, the samples the other one explains better by their likelihood ratio go
            to it (:mod:`pipelines.lines.endtest`): the next face's samples past a convex
            corner inside a feature's extent. 0: no test.
        end_test_prob: the end test's χ²(1) probability, Bonferroni-corrected over its
            ``end_test_samples`` trials; ``None``: no test.
        split_misses: consecutive valid samples inside a feature that must fail to match it
            before it splits (§4: "a match fails"; 1 is the paper literally, which splits a
            feature at every 3σ outlier). 3.
        split_window_steps: a feature splits only if the failure happens more than this many
            angular steps δθ_p before its end point (§4: "n δθ_p", n = bootstrap_samples).
            Failures nearer the end erode the end point instead. 5.
        merge_sigma: m: two features that both match a sample merge when their lines overlap
            within their variances, Δᵀ (P₁ + P₂)⁻¹ Δ ≤ m², Δ = (Δρ, Δφ) (§4: "overlap in both
            ρ and φ space"; m not given). Tested jointly rather than per component because
            (ρ, φ) of a segment far from its foot point are strongly correlated. 3.0.
        merge_interleave_switches: not in the paper. A beam sees one surface, so two features
            whose matched samples alternate along a scan (the smaller innovation winning each)
            describe one surface: each fits half of its samples' noise, the two lines settle
            about the sample noise apart with covariances far smaller (``laser-building``: a
            corridor wall held as two features 15 mm apart, σ_ρ 0.3 mm each, for 9 s), and
            the ρ-φ test of the other merges never passes. At the end of a scan two live
            features between which the winner switched at least this many times, with φ
            within ``merge_sigma`` σ (the two faces of a corner may alternate near it), merge
            as the moment-matched mixture of the two. 4: on the tour's first 55 s, pairs on one
            true face switched 38 times a scan (median), pairs on different faces at most 3
            times except at corners (excluded by φ). ``None``: off.
        merge_max_gap_m: not in the paper. Features of one wall on either side of an
            occluding object are never seen by one sample together, so the per-sample merge
            never fires for them (``laser-lines``: ``wall_left`` tracked as ~2 features for the
            whole run, behind ``box0``). At the end of each scan, two live features whose
            lines pass the same joint test (``merge_sigma``) and whose extents along the line
            overlap or leave a gap of at most this are merged. Their errors may be correlated
            (the children of a split share their parent's estimate), so the scan-level merge
            fuses them by covariance intersection, consistent for any correlation (the
            information form of the per-sample merge would count shared information twice).
            0.8 m: above the 0.65 m shadow of ``box0`` on ``wall_left``, below a 0.9 m
            doorway. ``None``: off.
        endpoint_min_angle_rad: not in the paper. A bounding ray set by a measurement (grow,
            erode at the start, the last match kept for a later erode / split) must meet the
            feature line at an angle of at least this: at angle θ an error δ across the line
            or the ray moves the end point by δ / sin θ along the line, so a beam nearly
            parallel to the line (grazing incidence) puts the end point metres away
            (``box1_face2``: 16 m). Below it the ray is not moved and the end point stays at
            the last good one; the sample still updates the line. 0.1 rad (5.7°: a 1 mm error
            moves the end point ≤ 1 cm).
        delete_sigma_rho_m: a feature is deleted at the end of a scan when σ_ρ exceeds this
            (§4: "when either of the infinite line feature variances exceeds a threshold"). 0.3.
        delete_sigma_phi_rad: the same for σ_φ. 0.35 rad (20°).
        delete_max_range_m: optional (§4, "above a maximum range from the vehicle"): delete a
            feature whose nearest point is farther than this. ``None`` (off).
        delete_min_length_m: optional (§4, "below a minimum length"): delete a feature shorter
            than this at the end of a scan. 0 (off).
        confirm_samples: not in the paper. A feature is reported ``confirmed`` once this many
            samples (the bootstrap ones included) have updated it, ``tentative`` before. 15.
    """

    bootstrap_samples: int = 5
    bootstrap_max_sigma_phi_rad: float = 0.05
    bootstrap_max_samples: int = 40
    bootstrap_max_gap_steps: float = 4.0
    bootstrap_chi2_prob: float | None = 0.999
    gate_sigma: float = 3.0
    range_sigma: Literal["auto", "intensity", "fixed", "quadratic"] = "auto"
    range_sigma_fallback: Literal["fixed", "quadratic"] = "fixed"
    intensity_gain_m: float = 1.25
    intensity_sigma_axis: Literal["range", "depth"] = "range"
    sigma_fixed_m: float = 0.02
    sigma_quadratic: tuple[float, float, float] = (0.0, 0.0, 1.25e-3)
    sigma_min_m: float = 1e-4
    span_truncation: bool = True
    v_noise_density_mps_sqrthz: float = 0.05
    omega_noise_density_radps_sqrthz: float = 0.01
    grow_test_samples: int = 5
    grow_test_prob: float | None = 0.999
    grow_test_turn_sigma: float = 6.0
    end_test_samples: int = 6
    end_test_prob: float | None = 0.999
    split_misses: int = 3
    split_window_steps: int = 5
    merge_sigma: float = 3.0
    merge_interleave_switches: int | None = 4
    merge_max_gap_m: float | None = 0.8
    endpoint_min_angle_rad: float = 0.1
    delete_sigma_rho_m: float = 0.3
    delete_sigma_phi_rad: float = 0.35
    delete_max_range_m: float | None = None
    delete_min_length_m: float = 0.0
    confirm_samples: int = 15

    def __post_init__(self) -> None:
        check_fields(self, LINES_RULES, "lines.")
        if self.bootstrap_max_samples < self.bootstrap_samples:
            raise config_error("lines.bootstrap_max_samples",
                               f"must be >= bootstrap_samples ({self.bootstrap_samples}), "
                               f"got {self.bootstrap_max_samples}")
        a, b, c = self.sigma_quadratic
        if min(a, b, c) < 0 or a + b + c <= 0:
            raise config_error("lines.sigma_quadratic",
                               f"need a, b, c >= 0, not all zero, got {self.sigma_quadratic!r}")

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None) -> LinesConfig:
        """A config from a TOML / YAML / ``--set`` mapping of field names to values.

        Raises:
            ConfigError: unknown key (listing the valid ones) or a bad value, one line naming
                the key.
        """
        from formats.config_io import build_config

        return build_config(cls, mapping or {})

    @property
    def gate_g2(self) -> float:
        """g² of eq. 27."""
        return self.gate_sigma * self.gate_sigma

    @property
    def grow_test_chi2_max(self) -> float:
        """The χ²(1) bound of the growth test (inf without the test)."""
        if self.grow_test_prob is None:
            return math.inf
        from scipy.stats import chi2

        return float(chi2.ppf(self.grow_test_prob, 1))

    @property
    def end_test_chi2_max(self) -> float:
        """The end test's χ²(1) bound: ``grow_test_prob`` Bonferroni-corrected over its
        ``end_test_samples`` trials (inf without the test)."""
        if self.end_test_prob is None or self.end_test_samples < 2:
            return math.inf
        from scipy.stats import chi2

        return float(chi2.ppf(1.0 - (1.0 - self.end_test_prob) / self.end_test_samples, 1))

    def bootstrap_chi2_max(self, m: int | None = None) -> float:
        """The χ²(m − 2) bound on the residuals of a bootstrap window of m samples (default n;
        inf without the test)."""
        m = self.bootstrap_samples if m is None else m
        if self.bootstrap_chi2_prob is None or m < 3:
            return math.inf
        from scipy.stats import chi2

        return float(chi2.ppf(self.bootstrap_chi2_prob, m - 2))
