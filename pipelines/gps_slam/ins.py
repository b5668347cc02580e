"""The integration filter EKF-I (Berrabah et al. 2011, §3): an error-state INS in local ENU.

Nominal state (:class:`InsState`): IMU position ``p`` and velocity ``v`` in ENU (m, m/s),
attitude ``R = R_enu_body``, gyro and accelerometer biases ``b_g``, ``b_a`` (body, rad/s, m/s²)
and the GPS position bias ``b_gps`` (ENU, m; the position-domain stand-in for the receiver clock
bias of eq. 5–6). Sensors: ``ω_m = ω + b_g + n_g``, ``f_m = f + b_a + n_a``, specific force
``f = Rᵀ (a − g)``, ``g = (0, 0, −g0)``.

Error state δx (18), in this order, with ``x = x̂ ⊞ δx`` (:func:`boxplus`)::

    δp = p − p̂   δv = v − v̂   R = R̂ Exp(δθ)  (δθ in the body frame: right perturbation)
    δb_g = b_g − b̂_g   δb_a = b_a − b̂_a   δb_gps = b_gps − b̂_gps

Optionally (``ErrorStateIns(..., clock=True)``) two more, ``ICLK = 18:20``: the receiver clock
bias ``b`` (m, c·δt) and drift ``d`` (m/s), eq. 5–6 of the paper, for pseudo-range fusion::

    δb = b − b̂   δd = d − d̂      ḃ = d + ν_b,  ḋ = ν_d   (PSDs q_b m²/s, q_d m²/s³)

discretised exactly (Brown & Hwang, *Introduction to Random Signals and Applied Kalman
Filtering*, 3rd ed. 1997, ch. 11, the two-state clock model)::

    Φ_clk = [[1, dt], [0, 1]]   Q_clk = [[q_b dt + q_d dt³/3, q_d dt²/2], [q_d dt²/2, q_d dt]]

in the IMU and the kinematic propagation alike; the nominal clock follows ``b⁺ = b + d dt``
(also without the clock states, which then are never corrected and have no covariance).

Continuous error dynamics (cf. eq. 9, with ``ω̂ = ω_m − b̂_g``, ``f̂ = f_m − b̂_a``; Earth rate,
7.3e-5 rad/s, and transport rate are ignored: below these gyros' noise, and not simulated)::

    δṗ = δv
    δv̇ = −R̂ [f̂]× δθ − R̂ δb_a − R̂ n_a
    δθ̇ = −[ω̂]× δθ − δb_g − n_g
    δḃ_g = n_bg,  δḃ_a = n_ba,  δḃ_gps = −δb_gps / τ + n_gps   (PSD 2 σ_b² / τ)

Discretisation: ``Φ = I + A dt + ½ (A dt)² + ⅙ (A dt)³`` with A at the mid-step attitude (so the
``½ Ȧ dt²`` of a turning R̂ is in), ``Q_d = ½ (Φ Q_c Φᵀ + Q_c) dt``, and the GPS-bias block exact
(``e^{−dt/τ}``, ``σ_b² (1 − e^{−2dt/τ})``). The IMU noises are isotropic per block, so
``G Q_c Gᵀ`` with ``G = diag(0, −R̂, −I, I, I, I)`` is diagonal and independent of R̂.

IMU input (:meth:`ErrorStateIns.propagate_imu`): the reading passed is the one taken at the start
of the interval (the filter's time), held to ``t_ns``: "propagate to the new stamp with the
previous sample, then keep the new one". A plain hold lags by half a sample (1.6 cm after the
simulated 242 s); the held reading is therefore extrapolated linearly from the one before it
(Adams–Bashforth 2; 3.9 mm) when that one is at most 0.1 s older. Gaps over 50 ms are sub-stepped.

Updates: Joseph form, ``P`` symmetrised; the correction is injected (``R ← R Exp(δθ̂)``, the rest
added) and ``P ← G P Gᵀ`` with the reset Jacobian ``G = diag(I, I, I − ½[δθ̂]×, I, I, I)``
(``δθ⁺ = Log(Exp(−δθ̂) Exp(δθ))``).

:class:`ErrorStateIns` checks its inputs and runs each propagation step and update in the
compiled kernels of :mod:`pipelines.gps_slam.kernels`; :func:`imu_step_reference` and
:func:`update_reference` are the same equations in NumPy (the kernels' test reference). No I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from formats.errors import DataError, PipelineError
from pipelines import lie
from pipelines.common.wheels import wheel_twist  # noqa: F401  (eq. 10; part of this API)
from pipelines.gps_slam import kernels
from pipelines.gps_slam.config import InsConfig

IP, IV, ITH, IBG, IBA, IBP = (slice(3 * i, 3 * i + 3) for i in range(6))
ICLK = slice(18, 20)  # receiver clock bias b (m) and drift d (m/s), with clock=True
NS_PER_S = 1_000_000_000
MAX_STEP_NS = 50_000_000  # longer IMU gaps are integrated in sub-steps
MAX_SAMPLE_GAP_NS = 100_000_000  # extrapolate from the previous reading only if this recent
_I3 = np.eye(3)


def _arr(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """Float64 copy of ``value``; a wrong shape is a bug (PipelineError), NaN/inf bad data."""
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise PipelineError(f"ins {name}: expected shape {shape}, got {arr.shape}")
    if not all(map(math.isfinite, arr.ravel().tolist())):
        raise DataError(f"ins {name}: not finite: {arr.tolist()}")
    return arr


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def _renormalise(R: np.ndarray) -> np.ndarray:
    """``R (3I − RᵀR) / 2``: a Newton step to the nearest rotation (an SVD per step costs more)."""
    return 0.5 * R @ (3.0 * _I3 - R.T @ R)


@dataclass
class InsState:
    """Nominal INS state at ``t_ns`` (frames and units in the module docstring)."""

    t_ns: int
    p_enu: np.ndarray
    v_enu: np.ndarray
    R_enu_body: np.ndarray
    b_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b_a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b_gps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b_clk: float = 0.0  # receiver clock bias, m (c·δt)
    d_clk: float = 0.0  # receiver clock drift, m/s

    def copy(self) -> InsState:
        return InsState(int(self.t_ns), self.p_enu.copy(), self.v_enu.copy(),
                        self.R_enu_body.copy(), self.b_g.copy(), self.b_a.copy(), self.b_gps.copy(),
                        float(self.b_clk), float(self.d_clk))


def _pack(x: InsState) -> np.ndarray:
    """The nominal state as the kernels' vector (``kernels.NX``)."""
    return np.concatenate([x.p_enu, x.v_enu, np.reshape(x.R_enu_body, 9), x.b_g, x.b_a, x.b_gps,
                           [x.b_clk, x.d_clk]]).astype(np.float64)


def _unpack(t_ns: int, xn: np.ndarray) -> InsState:
    """An :class:`InsState` whose arrays are views of the vector ``xn``."""
    k = kernels
    return InsState(t_ns, xn[k.XP:k.XP + 3], xn[k.XV:k.XV + 3], xn[k.XR:k.XR + 9].reshape(3, 3),
                    xn[k.XBG:k.XBG + 3], xn[k.XBA:k.XBA + 3], xn[k.XBP:k.XBP + 3],
                    float(xn[k.XCLK]), float(xn[k.XCLK + 1]))


@dataclass(frozen=True)
class UpdateResult:
    """One update: applied (or gated out), its NIS ``yᵀ S⁻¹ y`` and degrees of freedom."""

    accepted: bool
    nis: float
    dof: int


def boxplus(x: InsState, dx: np.ndarray) -> InsState:
    """``x ⊞ δx``: ``R Exp(δθ)`` for the attitude, addition for the rest; ``δx`` (18,), or (20,)
    with the clock's ``(δb, δd)`` last."""
    clk = (x.b_clk + dx[18], x.d_clk + dx[19]) if len(dx) == 20 else (x.b_clk, x.d_clk)
    return InsState(x.t_ns, x.p_enu + dx[IP], x.v_enu + dx[IV],
                    _renormalise(x.R_enu_body @ lie.so3_exp(dx[ITH])),
                    x.b_g + dx[IBG], x.b_a + dx[IBA], x.b_gps + dx[IBP], *clk)


def boxminus(x: InsState, x_hat: InsState, clock: bool = False) -> np.ndarray:
    """``x ⊟ x̂`` (18,), or (20,) with ``clock``: the δx with ``x = x̂ ⊞ δx``
    (``δθ = Log(R̂ᵀ R)``)."""
    parts = [x.p_enu - x_hat.p_enu, x.v_enu - x_hat.v_enu,
             lie.so3_log(x_hat.R_enu_body.T @ x.R_enu_body), x.b_g - x_hat.b_g,
             x.b_a - x_hat.b_a, x.b_gps - x_hat.b_gps]
    if clock:
        parts.append([x.b_clk - x_hat.b_clk, x.d_clk - x_hat.d_clk])
    return np.concatenate(parts)


def error_dynamics(R: np.ndarray, omega_hat: np.ndarray, f_hat: np.ndarray,
                   gps_tau_s: float) -> np.ndarray:
    """``A`` (18, 18) of ``δẋ = A δx + G n`` at attitude ``R``, bias-corrected ``ω̂``, ``f̂``."""
    A = np.zeros((18, 18))
    # δṗ = δv
    A[IP, IV] = _I3
    # δv̇ = −R̂ [f̂]× δθ − R̂ δb_a
    A[IV, ITH] = -R @ lie.hat(f_hat)
    A[IV, IBA] = -R
    # δθ̇ = −[ω̂]× δθ − δb_g
    A[ITH, ITH] = -lie.hat(omega_hat)
    A[ITH, IBG] = -_I3
    # δḃ_gps = −δb_gps / τ
    A[IBP, IBP] = -_I3 / gps_tau_s
    return A


def strapdown_step(x: InsState, omega_m: np.ndarray, f_m: np.ndarray, dt_s: float,
                   gravity_ms2: float, gps_tau_s: float) -> InsState:
    """Nominal mechanisation over ``dt_s`` (eq. 7–8 in the local frame, Earth rate ignored); raw
    gyro rate ``omega_m`` (mean over the step) and specific force ``f_m`` (at mid-step)."""
    w, f = omega_m - x.b_g, f_m - x.b_a
    R = x.R_enu_body
    # a = R(t + dt/2) f̂ + g: the force's direction at mid-step (second order)
    a = R @ lie.so3_exp(0.5 * w * dt_s) @ f + np.array([0.0, 0.0, -gravity_ms2])
    return InsState(
        x.t_ns + int(round(dt_s * NS_PER_S)),
        # p⁺ = p + v dt + ½ a dt²
        x.p_enu + x.v_enu * dt_s + 0.5 * a * dt_s**2,
        # v⁺ = v + a dt
        x.v_enu + a * dt_s,
        # R⁺ = R Exp(ω̂ dt)
        _renormalise(R @ lie.so3_exp(w * dt_s)),
        x.b_g.copy(), x.b_a.copy(),
        # b_gps⁺ = e^{−dt/τ} b_gps (the Gauss–Markov mean)
        x.b_gps * math.exp(-dt_s / gps_tau_s),
        # b⁺ = b + d dt (eq. 5: the clock drifts at d)
        x.b_clk + x.d_clk * dt_s, x.d_clk)


def clock_transition(dt_s: float, q_b: float, q_d: float) -> tuple[np.ndarray, np.ndarray]:
    """``Φ_clk``, ``Q_clk`` (2, 2) of the clock (b, d) over ``dt_s`` for ``ḃ = d + ν_b``,
    ``ḋ = ν_d`` with PSDs ``q_b`` (m²/s), ``q_d`` (m²/s³): exact (Brown & Hwang 1997, ch. 11)."""
    Phi = np.array([[1.0, dt_s], [0.0, 1.0]])
    Q = np.array([[q_b * dt_s + q_d * dt_s**3 / 3.0, q_d * dt_s**2 / 2.0],
                  [q_d * dt_s**2 / 2.0, q_d * dt_s]])
    return Phi, Q


def initial_covariance(cfg: InsConfig, clock: bool = False) -> np.ndarray:
    """Diagonal ``P0`` (18, 18) from the configured sigmas (attitude: roll, pitch, yaw); (20, 20)
    with ``clock`` (``initial_clock_bias_sigma_m``, ``initial_clock_drift_sigma_mps`` last)."""
    s = np.concatenate([[cfg.initial_position_sigma_m] * 3, [cfg.initial_velocity_sigma_mps] * 3,
                        [cfg.initial_tilt_sigma_rad] * 2, [cfg.initial_heading_sigma_rad],
                        [cfg.gyro_bias_sigma_radps] * 3, [cfg.accel_bias_sigma_mps2] * 3,
                        cfg.gps_bias_sigma_m])
    if clock:
        s = np.concatenate([s, [cfg.initial_clock_bias_sigma_m,
                                cfg.initial_clock_drift_sigma_mps]])
    return np.diag(s**2)


def process_noise_psd(cfg: InsConfig) -> np.ndarray:
    """``Q_c``'s diagonal (18,): the PSDs of (δp, δv, δθ, δb_g, δb_a, δb_gps)."""
    return np.concatenate([np.zeros(3), [cfg.accel_noise_density_mps2_sqrthz**2] * 3,
                           [cfg.gyro_noise_density_radps_sqrthz**2] * 3,
                           [cfg.gyro_bias_walk_radps_sqrts**2] * 3,
                           [cfg.accel_bias_walk_mps2_sqrts**2] * 3,
                           2.0 * np.square(cfg.gps_bias_sigma_m) / cfg.gps_bias_tau_s])


def imu_step_reference(x: InsState, P: np.ndarray, omega_m: np.ndarray, f_m: np.ndarray,
                       dt: float, cfg: InsConfig,
                       gravity_ms2: float) -> tuple[InsState, np.ndarray]:
    """One IMU step in NumPy, the reference of ``kernels.imu_step``: ``P`` (18 or 20 square)
    propagated with Φ and Q_d (module docstring) at the mid-step attitude, then
    :func:`strapdown_step`. Returns the new state (``t_ns`` advanced by ``dt``) and ``P``."""
    n, tau = P.shape[0], cfg.gps_bias_tau_s
    q = process_noise_psd(cfg)
    w_hat = omega_m - x.b_g
    R_mid = x.R_enu_body @ lie.so3_exp(0.5 * w_hat * dt)
    Adt = np.zeros((n, n))
    Adt[:18, :18] = error_dynamics(R_mid, w_hat, f_m - x.b_a, tau) * dt
    A2 = Adt @ Adt
    # Φ = I + A dt + ½ (A dt)² + ⅙ (A dt)³   (the cube: δp from δb_g, R̂ [f̂]× dt³ / 6)
    Phi = np.eye(n) + Adt + 0.5 * A2 + A2 @ Adt / 6.0
    # Q_d = ½ (Φ Q_c Φᵀ + Q_c) dt
    Qd = np.zeros((n, n))
    Qd[:18, :18] = 0.5 * (Phi[:18, :18] * q @ Phi[:18, :18].T + np.diag(q)) * dt
    exact_blocks(Phi, Qd, dt, cfg)
    # P⁻ = Φ P Φᵀ + Q_d
    P = _sym(Phi @ P @ Phi.T + Qd)
    return strapdown_step(x, omega_m, f_m, dt, gravity_ms2, tau), P


def exact_blocks(Phi: np.ndarray, Qd: np.ndarray, dt: float, cfg: InsConfig) -> float:
    """Set the exactly discretised blocks of ``Φ`` and ``Q_d`` in place: the GPS bias
    (``e^{−dt/τ}``, ``σ_b² (1 − e^{−2dt/τ})``) and, in a 20-state filter, the receiver clock
    (:func:`clock_transition`). Returns ``e^{−dt/τ}``, the bias mean's decay."""
    e = math.exp(-dt / cfg.gps_bias_tau_s)
    Phi[IBP, IBP] = e * _I3
    Qd[IBP, IBP] = np.diag(np.square(cfg.gps_bias_sigma_m) * (1.0 - e * e))
    if Phi.shape[0] == 20:
        Phi[ICLK, ICLK], Qd[ICLK, ICLK] = clock_transition(dt, cfg.clock_bias_psd_m2_s,
                                                           cfg.clock_drift_psd_m2_s3)
    return e


def kinematic_step_reference(x: InsState, P: np.ndarray, v: float, wz: float, sv: float,
                             sw: float, dt: float,
                             cfg: InsConfig) -> tuple[InsState, np.ndarray]:
    """One dead-reckoning step in NumPy (:meth:`ErrorStateIns.propagate_kinematic`), the reference
    of ``kernels.kinematic_step``: speed ``v``, yaw rate ``wz``, their per-step stds ``sv``,
    ``sw``. Returns the new state (``t_ns`` advanced by ``dt``) and ``P``."""
    N = P.shape[0]
    R, u = x.R_enu_body, np.array([v, 0.0, 0.0])
    E, E_half = lie.so3_exp([0.0, 0.0, wz * dt]), lie.so3_exp([0.0, 0.0, 0.5 * wz * dt])
    R1, d_body = R @ E, E_half @ u * dt * float(np.sinc(0.5 * wz * dt / math.pi))
    F = np.eye(N)
    # δθ⁺ = Eᵀ δθ + e_z n_ω dt
    F[ITH, ITH] = E.T
    # δp⁺ = δp − R [d]× δθ + R E½ e_x n_v dt   (d: the body-frame chord)
    F[IP, ITH] = -R @ lie.hat(d_body)
    # δv⁺ = −R⁺ [u]× Eᵀ δθ + R⁺ e_x n_v   (the old velocity is replaced)
    F[IV, IV] = 0.0
    F[IV, ITH] = -R1 @ lie.hat(u) @ E.T
    G = np.zeros((N, 2))
    G[IP, 0], G[IV, 0], G[8, 1] = R @ E_half[:, 0] * dt, R1[:, 0], dt
    walks = np.zeros(N)
    walks[9:15] = process_noise_psd(cfg)[9:15]
    Qd = G @ np.diag([sv**2, sw**2]) @ G.T + np.diag(walks * dt)  # the biases' random walk
    e = exact_blocks(F, Qd, dt, cfg)
    # P⁻ = F P Fᵀ + Q_d
    P = _sym(F @ P @ F.T + Qd)
    x1 = InsState(x.t_ns + int(round(dt * NS_PER_S)), x.p_enu + R @ d_body, R1 @ u,
                  _renormalise(R1), x.b_g.copy(), x.b_a.copy(), x.b_gps * e,
                  x.b_clk + x.d_clk * dt, x.d_clk)
    return x1, P


def update_reference(x: InsState, P: np.ndarray, y: np.ndarray, H: np.ndarray, Rm: np.ndarray,
                     gate: float) -> tuple[InsState, np.ndarray, bool, float]:
    """One EKF update in NumPy, the reference of ``kernels.update``: ``(x⁺, P⁺, accepted, NIS)``
    (``x``, ``P`` unchanged when the NIS exceeds ``gate``)."""
    n = P.shape[0]
    # S = H P Hᵀ + R
    S = _sym(H @ P @ H.T + Rm)
    # NIS = yᵀ S⁻¹ y, gated before anything changes
    nis = float(y @ np.linalg.solve(S, y))
    if not nis <= gate:
        return x, P, False, nis
    # K = P Hᵀ S⁻¹
    K = np.linalg.solve(S, H @ P).T
    # P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ   (Joseph form: stays PSD under round-off)
    IKH = np.eye(n) - K @ H
    P = IKH @ P @ IKH.T + K @ Rm @ K.T
    # δx̂ = K y, injected: x̂ ← x̂ ⊞ δx̂
    dx = K @ y
    x = boxplus(x, dx)
    # reset: δθ⁺ = Log(Exp(−δθ̂) Exp(δθ)) ≈ (I − ½[δθ̂]×) δθ − δθ̂, so P ← G P Gᵀ
    Gr = np.eye(n)
    Gr[ITH, ITH] = _I3 - 0.5 * lie.hat(dx[ITH])
    return x, _sym(Gr @ P @ Gr.T), True, nis


def _axes(update: str, axes: tuple[int, ...]) -> list[int]:
    """The rows an update measures, as a list; ``PipelineError`` unless distinct and in 0–2."""
    ix = list(axes)
    if not ix or len(set(ix)) != len(ix) or not set(ix) <= {0, 1, 2}:
        raise PipelineError(f"ins {update}: axes must be distinct 0-2, got {axes}")
    return ix


def gps_white_covariance(R_reported: np.ndarray, bias_sigma_m: tuple[float, ...] | np.ndarray,
                         keep_fraction: float = 0.1) -> np.ndarray:
    """White part of a fix's total covariance, ``R − diag(σ_b²)``: each variance keeps at least
    ``keep_fraction`` of the reported one, every eigenvalue that fraction of the smallest."""
    d = np.diag(R_reported)
    W = R_reported - np.diag(np.minimum(np.square(bias_sigma_m), (1.0 - keep_fraction) * d))
    w, V = np.linalg.eigh(_sym(W))
    return _sym(V @ np.diag(np.maximum(w, keep_fraction * float(d.min()))) @ V.T)


def gps_model(x: InsState, lever_arm_body: np.ndarray,
              n_states: int = 18) -> tuple[np.ndarray, np.ndarray]:
    """Antenna position ``h = p + R l + b_gps`` (3,) and its Jacobian ``H`` (3, ``n_states``)."""
    R = x.R_enu_body
    H = np.zeros((3, n_states))
    H[:, IP] = _I3
    H[:, ITH] = -R @ lie.hat(lever_arm_body)  # R Exp(δθ) l ≈ R l − R [l]× δθ
    H[:, IBP] = _I3
    return x.p_enu + R @ lever_arm_body + x.b_gps, H


def body_velocity_model(x: InsState, omega_body: np.ndarray, lever_arm_body: np.ndarray,
                        omega_is_raw: bool = False,
                        n_states: int = 18) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame velocity of the point ``l``: ``h = Rᵀ v + ω̂ × l`` (3,) and ``H``
    (3, ``n_states``).

    ``omega_body`` is the bias-corrected rate ω̂, a known input; with ``omega_is_raw`` it is the
    raw gyro rate and ``ω̂ = ω − b̂_g`` depends on the state (``H`` gets a δb_g block).
    """
    R, v = x.R_enu_body, x.v_enu
    w = omega_body - x.b_g if omega_is_raw else omega_body
    H = np.zeros((3, n_states))
    Rt = R.T
    H[:, IV] = Rt
    H[:, ITH] = lie.hat(Rt @ v)  # Exp(−δθ) R̂ᵀ v ≈ R̂ᵀ v + [R̂ᵀ v]× δθ
    if omega_is_raw:
        H[:, IBG] = lie.hat(lever_arm_body)  # (−δb_g) × l = [l]× δb_g
    return Rt @ v + lie.hat(w) @ lever_arm_body, H


class ErrorStateIns:
    """Error-state EKF: IMU strapdown (or wheel dead reckoning) with GPS, wheel-speed,
    non-holonomic and yaw-rate updates.

    18 error states ``δp(3) δv(3) δθ(3) δb_g(3) δb_a(3) δb_gps(3)``: ``δp = p − p̂``,
    ``δv = v − v̂`` (ENU), ``R = R̂ Exp(δθ)`` (δθ body frame, right perturbation), biases
    additive; with ``clock`` two more, the receiver clock bias and drift ``δb δd`` at
    :data:`ICLK` (N = 20). :attr:`P` is their covariance; :meth:`pose_cov_body` the repo's pose
    convention.

    Args:
        cfg: noise model and initial sigmas.
        state: initial nominal state (copied).
        P0: ``(N, N)`` initial covariance; default :func:`initial_covariance`.
        gravity_ms2: local gravity magnitude (``geodesy.normal_gravity_ms2``).
        clock: carry the clock states (for pseudo-range updates through :meth:`_update`).
    """

    N = 18  # the default; an instance with clock=True has N = 20

    def __init__(self, cfg: InsConfig, state: InsState, P0: np.ndarray | None = None,
                 gravity_ms2: float = 9.81, clock: bool = False) -> None:
        if not isinstance(cfg, InsConfig):
            raise PipelineError(f"ErrorStateIns: need an InsConfig, not {type(cfg).__name__}")
        if not (math.isfinite(gravity_ms2) and gravity_ms2 > 0):
            raise PipelineError(f"ErrorStateIns: gravity must be > 0 m/s², got {gravity_ms2}")
        self.cfg, self.gravity_ms2 = cfg, float(gravity_ms2)
        self.clock = bool(clock)
        self.N = 20 if self.clock else 18
        vecs = [_arr(n, getattr(state, n), (3,)) for n in ("p_enu", "v_enu", "b_g", "b_a", "b_gps")]
        clk = _arr("clock", [state.b_clk, state.d_clk], (2,))
        R = lie.project_to_so3(_arr("R_enu_body", state.R_enu_body, (3, 3)))
        # the nominal state as one vector (kernels.NX) and its time
        self._t = int(state.t_ns)
        self._xn = _pack(InsState(self._t, vecs[0], vecs[1], R, *vecs[2:], *clk))
        n = self.N
        self._P = initial_covariance(cfg, self.clock) if P0 is None else \
            _sym(_arr("P0", P0, (n, n)))
        self._tau, self._sb2 = cfg.gps_bias_tau_s, np.square(cfg.gps_bias_sigma_m)
        # Q_c: the diagonal PSD of (δp, δv, δθ, δb_g, δb_a, δb_gps)
        self._q = process_noise_psd(cfg)
        self._q_clk = (float(cfg.clock_bias_psd_m2_s), float(cfg.clock_drift_psd_m2_s3))
        self._k = kernels.imu_constants(self.gravity_ms2, float(self._tau), *self._q_clk,
                                        self._sb2, self._q)
        self.gps_gate_nis = cfg.gps_gate_nis  # χ²(3) quantile at cfg.gps_gate_probability
        self._gps_gate_2d = cfg.gps_gate_nis_dof(2)  # a 2-D fix's
        # the held reading: (t_ns, ω, f, its values as a list to compare), and for the kernel
        # u = (ω, ω̇, f, ḟ) (4, 3)
        self._hold: tuple[int, np.ndarray, np.ndarray, list[float]] | None = None
        self._u = np.zeros((4, 3))

    @property
    def _x(self) -> InsState:
        """The nominal state, its arrays views of the kernels' vector (not a copy)."""
        return _unpack(self._t, self._xn)

    @property
    def state(self) -> InsState:
        """A copy of the nominal state."""
        return _unpack(self._t, self._xn.copy())

    @property
    def t_ns(self) -> int:
        """The filter's time (ns): ``state.t_ns`` without copying the state."""
        return self._t

    def is_finite(self) -> bool:
        """Whether the nominal position and attitude are finite (``False``: diverged)."""
        return bool(kernels.pose_finite(self._xn))

    @property
    def P(self) -> np.ndarray:
        """A copy of the error-state covariance (N, N)."""
        return self._P.copy()

    # --- propagation -----------------------------------------------------------------------
    def propagate_imu(self, t_ns: int, omega_body: np.ndarray, f_body: np.ndarray) -> None:
        """Strapdown from ``state.t_ns`` to ``t_ns`` with the raw IMU reading taken at
        ``state.t_ns`` (gyro rad/s, specific force m/s², body frame; +g0 on z at rest). To reach
        a stamp between samples call it again with the same reading: it stays held.

        Raises:
            DataError: ``t_ns`` before the filter time, or a non-finite input.
        """
        w, f = _arr("gyro rate", omega_body, (3,)), _arr("specific force", f_body, (3,))
        t0, t1 = self._t, int(t_ns)
        if t1 < t0:
            raise DataError(f"ins: IMU propagation to {t1} ns, before the filter time {t0} ns")
        hold, key = self._hold, w.tolist() + f.tolist()
        if hold is None or key != hold[3]:
            u = np.zeros((4, 3))
            u[0], u[2] = w, f
            if hold is not None and 0 < t0 - hold[0] <= MAX_SAMPLE_GAP_NS:
                gap = (t0 - hold[0]) / NS_PER_S
                u[1], u[3] = (w - hold[1]) / gap, (f - hold[2]) / gap
            self._hold, self._u = (t0, w, f, key), u
        t_s = self._hold[0]
        n = -(-(t1 - t0) // MAX_STEP_NS)
        a = t0
        for i in range(1, n + 1):
            b = t0 + (t1 - t0) * i // n
            dt = (b - a) / NS_PER_S
            tau = min(0.5 * (a + b) - t_s, MAX_SAMPLE_GAP_NS) / NS_PER_S
            # u(t) = u_k + u̇ (t − t_k) at mid-step (Adams–Bashforth 2; u̇ = 0: zero-order hold),
            # then P and the nominal state over dt (imu_step_reference)
            kernels.imu_step(self._xn, self._P, self._u, tau, dt, self._k)
            self._t = a = b

    def propagate_kinematic(self, t_ns: int, v_forward_mps: float, omega_z_radps: float,
                            sigma_v: float, sigma_w: float) -> None:
        """Dead reckoning without an IMU: a planar unicycle in the body frame.

        ``R⁺ = R Exp(ω dt e_z)`` (only the yaw about body z changes), ``p⁺ = p + R Exp(½ω dt e_z)
        (v dt sinc(ω dt/2), 0, 0)`` (the arc's chord: exact for constant inputs), the velocity
        state set to ``v⁺ = R⁺ (v, 0, 0)``; biases random-walk, the GPS bias decays, the clock
        drifts. ``sigma_v``, ``sigma_w``: stds of the speed (m/s) and yaw rate (rad/s) over this
        step (the odometry's per-sample stds): the step adds ``(σ_v dt)²`` along the heading,
        ``(σ_w dt)²`` to the yaw.
        """
        vals = [v_forward_mps, omega_z_radps, sigma_v, sigma_w]
        v, wz, sv, sw = _arr("kinematic input", vals, (4,))
        if sv < 0 or sw < 0:
            raise PipelineError(f"ins propagate_kinematic: sigmas must be >= 0, got {sv}, {sw}")
        t0, t1 = self._t, int(t_ns)
        if t1 < t0:
            raise DataError(f"ins: dead reckoning to {t1} ns, before the filter time {t0} ns")
        self._hold, dt = None, (t1 - t0) / NS_PER_S
        if dt == 0.0:
            return
        # kinematic_step_reference, compiled
        kernels.kinematic_step(self._xn, self._P, float(v), float(wz), float(sv**2),
                               float(sw**2), dt, self._k)
        self._t = t1

    # --- updates ---------------------------------------------------------------------------
    def _update(self, y: np.ndarray, H: np.ndarray, Rm: np.ndarray, gate: float) -> UpdateResult:
        """The EKF update with innovation ``y`` (k,), Jacobian ``H`` (k, N) and noise ``Rm``
        (k, k), rejected when its NIS exceeds ``gate`` (equations: :func:`update_reference`).
        Inputs are not checked for finiteness: the public updates do that."""
        y = np.ascontiguousarray(y, dtype=np.float64)
        H = np.ascontiguousarray(H, dtype=np.float64)
        Rm = np.ascontiguousarray(Rm, dtype=np.float64)
        k = y.shape[0]
        if y.ndim != 1 or H.shape != (k, self.N) or Rm.shape != (k, k):
            raise PipelineError(f"ins update: y {y.shape}, H {H.shape}, R {Rm.shape} do not fit "
                                f"{self.N} states")
        status, nis = kernels.update(self._xn, self._P, y, H, Rm, float(gate))
        if status < 0:
            raise PipelineError("ins update: the innovation covariance is singular")
        return UpdateResult(status == 1, float(nis), k)

    @staticmethod
    def _cov(name: str, R_meas: np.ndarray, k: int) -> np.ndarray:
        Rm = _sym(_arr(name, R_meas, (k, k)))
        rows = Rm.tolist()
        # a diagonal matrix's eigenvalues are its diagonal (the common case: no eigvalsh)
        diagonal = all(rows[i][j] == 0.0 for i in range(k) for j in range(k) if i != j)
        if not (all(rows[i][i] > 0.0 for i in range(k))
                and (diagonal or np.linalg.eigvalsh(Rm)[0] > 0.0)):
            raise DataError(f"ins {name}: not positive definite: {rows}")
        return Rm

    def update_gps(self, p_meas_enu: np.ndarray, R_meas: np.ndarray,
                   lever_arm_body: np.ndarray | None = None,
                   axes: tuple[int, ...] = (0, 1, 2)) -> UpdateResult:
        """Antenna fix ``z = p + R l + b_gps + w`` (ENU m; ``l``: antenna in the body frame,
        default 0). ``R_meas`` (3, 3) m² is the fix's covariance; with
        ``cfg.gps_covariance_includes_bias`` its white part (:func:`gps_white_covariance`) is used.
        ``axes``: the ENU rows measured ((0, 1): a 2-D fix, east and north only).
        Rejected, changing nothing, when the NIS exceeds the χ²(len(axes)) quantile at
        ``cfg.gps_gate_probability`` (:attr:`gps_gate_nis` for three axes).

        Raises:
            DataError: non-finite values, or a covariance that is not positive definite.
        """
        z = _arr("GPS position", p_meas_enu, (3,))
        Rm = self._cov("GPS covariance", R_meas, 3)
        if self.cfg.gps_covariance_includes_bias:
            Rm = gps_white_covariance(Rm, self.cfg.gps_bias_sigma_m)
        lever = _arr("lever arm", np.zeros(3) if lever_arm_body is None else lever_arm_body, (3,))
        h, H = gps_model(self._x, lever, self.N)
        ix = _axes("update_gps", axes)
        gate = self.gps_gate_nis if len(ix) == 3 else \
            self._gps_gate_2d if len(ix) == 2 else self.cfg.gps_gate_nis_dof(len(ix))
        # y = z − h(x̂), on the measured rows
        return self._update((z - h)[ix], H[ix], Rm[np.ix_(ix, ix)], gate)

    def update_body_velocity(self, v_meas_body: np.ndarray, R_meas: np.ndarray,
                             omega_body: np.ndarray, lever_arm_body: np.ndarray | None = None,
                             axes: tuple[int, ...] = (0, 1, 2),
                             omega_is_raw: bool = False) -> UpdateResult:
        """Body velocity of the point ``l`` (default 0): ``h = (Rᵀ v + ω × l)[axes]``, not gated.

        Wheel speed: ``axes=(0,)``, ``z = (v,)``; non-holonomic constraint: ``axes=(1, 2)``,
        ``z = (0, 0)``; both at once: ``axes=(0, 1, 2)``, ``z = (v, 0, 0)``. ``v_meas_body`` is
        ``(len(axes),)`` or (3,), ``R_meas`` ``(len(axes),)²`` or (3, 3), sub-selected alike.
        ``omega_body``: bias-corrected rate, or raw with ``omega_is_raw``
        (:func:`body_velocity_model`).
        """
        ix = _axes("update_body_velocity", axes)
        k = len(ix)
        z, Rm = np.asarray(v_meas_body, dtype=np.float64), np.asarray(R_meas, dtype=np.float64)
        z = z[ix] if k < 3 and z.shape == (3,) else z
        Rm = Rm[np.ix_(ix, ix)] if k < 3 and Rm.shape == (3, 3) else Rm
        z, Rm = _arr("body velocity", z, (k,)), self._cov("body velocity covariance", Rm, k)
        w = _arr("body rate", omega_body, (3,))
        lever = _arr("lever arm", np.zeros(3) if lever_arm_body is None else lever_arm_body, (3,))
        # body_velocity_model and _update in one kernel
        status, nis = kernels.body_velocity_update(self._xn, self._P, z, Rm,
                                                   np.array(ix, dtype=np.int64), w, lever,
                                                   bool(omega_is_raw))
        if status < 0:
            raise PipelineError("ins update: the innovation covariance is singular")
        return UpdateResult(True, float(nis), k)

    def update_yaw_rate(self, omega_wheel_z_radps: float, sigma_radps: float,
                        omega_imu_z_radps: float) -> UpdateResult:
        """The wheels' yaw rate as a measurement of the gyro z bias (planar, level; not gated):
        ``y = ω_wheel − (ω_imu,z − b̂_g,z)`` with the raw gyro z rate, ``H = −1`` on δb_g,z.

        ``sigma_radps`` must include the gyro's own sample noise. Use it at rest, or with a σ that
        covers the wheels' differential scale error: 0.05 % per wheel biases ω by ~0.003 rad/s at
        2.5 m/s on the simulator, more than the gyro bias it would calibrate.
        """
        vals = [omega_wheel_z_radps, sigma_radps, omega_imu_z_radps]
        z, sigma, w_imu = _arr("yaw rate", vals, (3,))
        if not sigma > 0:
            raise DataError(f"ins update_yaw_rate: sigma must be > 0, got {sigma}")
        H = np.zeros((1, self.N))
        H[0, IBG.start + 2] = -1.0
        b_gz = float(self._xn[kernels.XBG + 2])
        return self._update(np.array([z - (w_imu - b_gz)]), H, np.array([[sigma**2]]), math.inf)

    # --- reporting -------------------------------------------------------------------------
    def pose_cov_body(self) -> np.ndarray:
        """Pose covariance (6, 6) in the reported convention (``formats.covariance_io``,
        ``lie.pose_error_body``): ``T = T̂ · (Exp(ξ_R), ξ_p)``, ``ξ = (Log(R̂ᵀ R), R̂ᵀ (p − p̂))``,
        order roll pitch yaw (body rotation vector) then x y z (body frame); rad, m."""
        J = np.zeros((6, self.N))
        J[0:3, ITH] = _I3
        J[3:6, IP] = self._x.R_enu_body.T
        return _sym(J @ self._P @ J.T)


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``R_enu_body = Rz(yaw) Ry(pitch) Rx(roll)`` (ZYX Euler angles, rad)."""
    return (lie.so3_exp(np.array([0.0, 0.0, yaw])) @ lie.so3_exp(np.array([0.0, pitch, 0.0]))
            @ lie.so3_exp(np.array([roll, 0.0, 0.0])))


def align_stationary(f_samples: np.ndarray,
                     omega_samples: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Roll, pitch (rad) and a gyro-bias estimate (3,) from (N, 3) IMU samples taken at rest.

    At rest ``f = Rᵀ (0, 0, g) = g (−sin θ, cos θ sin φ, cos θ cos φ)`` for ``R = Rz Ry(θ) Rx(φ)``:
    ``φ = atan2(f̄_y, f̄_z)``, ``θ = atan2(−f̄_x, √(f̄_y² + f̄_z²))``; the gyro bias is the mean
    rate (Earth rate, ≤ 7.3e-5 rad/s, folded in). x/y accelerometer biases are indistinguishable
    from tilt here (a tilt error of ``b_a / g``).

    Raises:
        DataError: no samples, wrong shapes or non-finite values.
    """
    f, w = np.asarray(f_samples, dtype=np.float64), np.asarray(omega_samples, dtype=np.float64)
    if not all(a.ndim == 2 and a.shape[1:] == (3,) and a.shape[0] >= 1 for a in (f, w)):
        raise DataError(f"align_stationary: need (N, 3) samples, got {f.shape} and {w.shape}")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(w))):
        raise DataError("align_stationary: non-finite IMU samples")
    fm = f.mean(axis=0)
    return (math.atan2(fm[1], fm[2]), math.atan2(-fm[0], math.hypot(fm[1], fm[2])), w.mean(axis=0))


def heading_from_track(p_enu: np.ndarray, min_travel_m: float) -> float | None:
    """Yaw (rad, from east, counter-clockwise) of the horizontal displacement from the first point
    to the first one at least ``min_travel_m`` away (a straight line, not the path length, which
    position noise would inflate); ``None`` if no point gets that far."""
    p = np.asarray(p_enu, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2 or p.shape[0] == 0 or not np.all(np.isfinite(p[:, :2])):
        raise DataError(f"heading_from_track: need finite (N, 3) positions, got shape {p.shape}")
    d = p[:, :2] - p[0, :2]
    far = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) >= min_travel_m)
    return None if far.size == 0 else math.atan2(d[far[0], 1], d[far[0], 0])

