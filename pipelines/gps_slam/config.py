"""Parameters of the GPS/INS/encoder integration filter EKF-I (Berrabah et al. 2011, §3).

The paper gives the filter's structure (INS error-state mechanisation, eq. 7–9; wheel speed and
yaw rate, eq. 10; a GPS bias state, eq. 5–6) but none of its noise values
(see ``docs/references.md``). The defaults match the ``outdoor-gps`` simulator
(``docs/simulate-outdoor-laser.md``, ``pipelines.simulation.imu.ImuNoise``).

Noise densities from per-sample standard deviations: a white noise of std σ per sample at rate
``f`` (Hz) has the power spectral density ``N² = σ² / f``, i.e. ``N = σ / √f``; the simulator's
gyro 0.005 rad/s per sample at 100 Hz is ``N_g = 0.005 / √100 = 5e-4 rad/s/√Hz`` and its
accelerometer 0.05 m/s² per sample is ``N_a = 5e-3 m/s²/√Hz``. Over a step ``dt`` the angle
error then has variance ``N_g² dt`` (= ``(σ dt)²`` at ``dt = 1/f``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pipelines.common.checks import (
    Rule,
    check_fields,
    config_error,
    number,
    optional,
    vector,
)

C_MPS = 299_792_458.0  # speed of light: clock errors in range units
_SIGMA_NOTE = "a standard deviation; a zero would make the covariance singular"

# What every InsConfig field must hold (its docstring gives meaning and units); the vectors'
# elements are checked in InsConfig.__post_init__.
INS_RULES: dict[str, Rule] = {
    "gyro_noise_density_radps_sqrthz": number(gt=0, note=_SIGMA_NOTE),
    "accel_noise_density_mps2_sqrthz": number(gt=0, note=_SIGMA_NOTE),
    "gyro_bias_walk_radps_sqrts": number(ge=0),
    "accel_bias_walk_mps2_sqrts": number(ge=0),
    "gyro_bias_sigma_radps": number(gt=0, note=_SIGMA_NOTE),
    "accel_bias_sigma_mps2": number(gt=0, note=_SIGMA_NOTE),
    "gps_bias_sigma_m": vector(3),
    "gps_bias_tau_s": number(gt=0),
    "gps_fallback_sigma_m": vector(3),
    "gps_covariance_includes_bias": Rule("bool"),
    "gps_gate_probability": optional(number(gt=0, lt=1,
                                            note="a χ² probability; none disables the gate")),
    "wheel_sigma_mps": number(gt=0, note=_SIGMA_NOTE),
    "wheel_sigma_radps": number(gt=0, note=_SIGMA_NOTE),
    "nonholonomic": Rule("bool"),
    "nhc_sigma_mps": number(gt=0, note=_SIGMA_NOTE),
    "initial_position_sigma_m": number(gt=0, note=_SIGMA_NOTE),
    "initial_velocity_sigma_mps": number(gt=0, note=_SIGMA_NOTE),
    "initial_tilt_sigma_rad": number(gt=0, le=3.2, note=_SIGMA_NOTE),
    "initial_heading_sigma_rad": number(gt=0, le=3.2, note=_SIGMA_NOTE),
    "align_window_s": number(ge=0),
    "heading_min_travel_m": number(gt=0),
    "clock_bias_psd_m2_s": number(ge=0),
    "clock_drift_psd_m2_s3": number(ge=0),
    "initial_clock_bias_sigma_m": number(gt=0, note=_SIGMA_NOTE),
    "initial_clock_drift_sigma_mps": number(gt=0, note=_SIGMA_NOTE),
}


@dataclass(frozen=True)
class InsConfig:
    """Noise model and initialisation of the error-state INS (:mod:`pipelines.gps_slam.ins`).

    Every field is checked on construction (:data:`INS_RULES`; the three-vectors must hold
    positive numbers): a bad value is a ``ConfigError`` naming ``ins.KEY``.

    Attributes (units in the names; vectors are ENU east, north, up):
        gyro_noise_density_radps_sqrthz: gyro white noise N_g (default 5e-4 = 0.005 rad/s per
            sample at 100 Hz, see the module docstring).
        accel_noise_density_mps2_sqrthz: accelerometer white noise N_a (default 5e-3 = 0.05 m/s²
            per sample at 100 Hz).
        gyro_bias_walk_radps_sqrts: gyro bias random walk (rad/s/√s), the PSD's square root.
        accel_bias_walk_mps2_sqrts: accelerometer bias random walk (m/s²/√s).
        gyro_bias_sigma_radps: initial std of each gyro bias (turn-on bias).
        accel_bias_sigma_mps2: initial std of each accelerometer bias.
        gps_bias_sigma_m: stationary std σ_b of the GPS position bias, a first-order Gauss–Markov
            process ḃ = −b/τ + w, PSD 2σ_b²/τ (the position-domain stand-in for the paper's clock
            bias of eq. 6, which needs pseudo-ranges).
        gps_bias_tau_s: its correlation time τ.
        gps_fallback_sigma_m: std of a fix without a covariance (position_covariance_type 0),
            read like a reported one (``gps_covariance_includes_bias``: white (2.6, 2.6, 4.0)).
        gps_covariance_includes_bias: a fix's covariance is its total error (white + the slowly
            varying part the bias state models: the simulator reports diag(σ² + σ_b²)), so
            ``update_gps`` subtracts the bias's stationary variance from it
            (:func:`pipelines.gps_slam.ins.gps_white_covariance`); ``False``: it is white only.
        gps_gate_probability: innovation gate: a fix whose NIS exceeds the χ²(3 dof) quantile at
            this probability is rejected (0.999 → 16.27); ``None`` accepts every fix.
        wheel_sigma_mps: std of one encoder forward-speed sample (1 % slip at 2.5 m/s
            and one-count quantisation over a 20 ms interval: about 0.02 m/s).
        wheel_sigma_radps: std of one encoder yaw-rate sample (√2 · 1 % · 2.5 m/s / 0.6 m ≈
            0.06 rad/s on the simulator): σ_w of wheel dead reckoning, and of ``update_yaw_rate``
            (which also needs the gyro's own sample noise, and is biased while moving by the
            wheels' differential scale error: ~0.003 rad/s on the simulator).
        nonholonomic: apply the non-holonomic constraint (no lateral or vertical body velocity).
        nhc_sigma_mps: its std (skid, suspension).
        initial_position_sigma_m: initial position std (each axis).
        initial_velocity_sigma_mps: initial velocity std (each axis).
        initial_tilt_sigma_rad: initial roll and pitch std (stationary alignment: about
            accel bias / g = 0.005 rad).
        initial_heading_sigma_rad: initial yaw std (heading from the GPS track).
        align_window_s: stationary samples averaged by ``align_stationary`` (the simulated
            robot moves from t = 0, so a runner should prefer a known initial pose there).
        heading_min_travel_m: ``heading_from_track`` waits for this straight-line displacement.
        clock_bias_psd_m2_s: PSD ``q_b`` of the receiver clock bias's white noise (ḃ = d + ν_b,
            eq. 5–6; used by ``ErrorStateIns(..., clock=True)``), in range units.
        clock_drift_psd_m2_s3: PSD ``q_d`` of the clock drift's random walk (ḋ = ν_d).
            Defaults: a temperature-compensated crystal oscillator (TCXO), from its Allan
            variance parameters h0 = 2e-19, h-2 = 2e-20 (Brown & Hwang, *Introduction to Random
            Signals and Applied Kalman Filtering*, 3rd ed. 1997, ch. 11): ``q_b = c² h0 / 2 =
            8.99e-3 m²/s`` and ``q_d = c² 2π² h-2 = 3.55e-2 m²/s³`` (c = 299 792 458 m/s; the
            flicker term h-1 is left out of the two-state model).
        initial_clock_bias_sigma_m: initial std of the clock bias: 30 m (100 ns), a start from a
            receiver's single-point solution; use ~3e5 m (1 ms) for a cold start.
        initial_clock_drift_sigma_mps: initial std of the clock drift: 1 m/s (3.3 ns/s), a start
            from a Doppler solution; a TCXO's free frequency offset (~1 ppm) is ~300 m/s.
    """

    gyro_noise_density_radps_sqrthz: float = 5e-4
    accel_noise_density_mps2_sqrthz: float = 5e-3
    gyro_bias_walk_radps_sqrts: float = 2e-5
    accel_bias_walk_mps2_sqrts: float = 5e-4
    gyro_bias_sigma_radps: float = 0.002
    accel_bias_sigma_mps2: float = 0.05
    gps_bias_sigma_m: tuple[float, float, float] = (1.5, 1.5, 3.0)
    gps_bias_tau_s: float = 100.0
    gps_fallback_sigma_m: tuple[float, float, float] = (3.0, 3.0, 5.0)
    gps_covariance_includes_bias: bool = True
    gps_gate_probability: float | None = 0.999
    wheel_sigma_mps: float = 0.02
    wheel_sigma_radps: float = 0.06
    nonholonomic: bool = True
    nhc_sigma_mps: float = 0.05
    initial_position_sigma_m: float = 3.0
    initial_velocity_sigma_mps: float = 0.1
    initial_tilt_sigma_rad: float = 0.01
    initial_heading_sigma_rad: float = 0.1
    align_window_s: float = 1.0
    heading_min_travel_m: float = 20.0
    clock_bias_psd_m2_s: float = C_MPS**2 * 2e-19 / 2.0  # c² h0 / 2
    clock_drift_psd_m2_s3: float = C_MPS**2 * 2.0 * math.pi**2 * 2e-20  # c² 2π² h-2
    initial_clock_bias_sigma_m: float = 30.0
    initial_clock_drift_sigma_mps: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self, INS_RULES, "ins.")
        for name in ("gps_bias_sigma_m", "gps_fallback_sigma_m"):
            if not all(v > 0 for v in getattr(self, name)):
                raise config_error(f"ins.{name}", f"every element must be > 0 ({_SIGMA_NOTE}), "
                                                  f"got {getattr(self, name)!r}")

    @property
    def gps_gate_nis(self) -> float:
        """The NIS above which a fix is rejected: the χ²(3) quantile at ``gps_gate_probability``
        (inf without a gate)."""
        return self.gps_gate_nis_dof(3)

    def gps_gate_nis_dof(self, dof: int) -> float:
        """The gate for a fix measuring ``dof`` axes (2: a 2-D fix): the χ²(dof) quantile."""
        p = self.gps_gate_probability
        return math.inf if p is None else chi2_ppf(p, dof)

    @classmethod
    def paper(cls) -> InsConfig:
        """The paper's EKF-I (Berrabah et al. 2011, §3): its text gives no noise values, so every
        number is the default. Its structure is kept: wheel speed and yaw rate as measurements
        (eq. 10) and a velocity along the heading (planar model, eq. 4: the constraint is on)."""
        return cls(nonholonomic=True)


def chi2_cdf(x: float, dof: int) -> float:
    """``P(χ²_dof ≤ x)`` for an integer ``dof >= 1`` (closed forms, no SciPy)."""
    if x <= 0.0:
        return 0.0
    h = 0.5 * x
    if dof % 2 == 0:
        # 1 − e^{−x/2} Σ_{i < k/2} (x/2)^i / i!
        term = total = 1.0
        for i in range(1, dof // 2):
            term *= h / i
            total += term
        return 1.0 - math.exp(-h) * total
    # erf(√(x/2)) − e^{−x/2} Σ_{i=1}^{(k−1)/2} (x/2)^{i−½} / Γ(i + ½)
    term, total = math.sqrt(h) / math.gamma(1.5), 0.0
    for i in range(1, (dof + 1) // 2):
        total += term
        term *= h / (i + 0.5)
    return math.erf(math.sqrt(h)) - math.exp(-h) * total


def chi2_ppf(prob: float, dof: int) -> float:
    """The χ² quantile ``x`` with ``chi2_cdf(x, dof) = prob`` (bisection to a relative 1e-12)."""
    if not 0.0 < prob < 1.0 or dof < 1:
        raise ValueError(f"chi2_ppf: need 0 < prob < 1 and dof >= 1, got {prob}, {dof}")
    lo, hi = 0.0, 2.0 * dof
    while chi2_cdf(hi, dof) < prob:
        lo, hi = hi, 2.0 * hi
    while hi - lo > 1e-12 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_cdf(mid, dof) < prob else (lo, mid)
    return 0.5 * (lo + hi)
