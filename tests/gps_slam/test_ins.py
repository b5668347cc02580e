"""Error-state INS (EKF-I): Jacobians vs finite differences, noise-free strapdown vs the simulator's
truth, stationary bias observability, NEES consistency on the noisy outdoor-gps log, lever arm,
gating and bad input."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from scipy.stats import chi2

from formats.errors import ConfigError, DataError, PipelineError
from pipelines import lie
from pipelines.gps_slam import ins as I
from pipelines.gps_slam.config import INS_RULES, InsConfig, chi2_cdf, chi2_ppf
from pipelines.simulation import outdoor

NS = 1_000_000_000
G0 = 9.81


def _random_state(rng: np.random.Generator) -> I.InsState:
    return I.InsState(int(rng.integers(0, 10**12)), rng.normal(0, 50, 3), rng.normal(0, 3, 3),
                      lie.so3_exp(rng.normal(0, 1.5, 3)), rng.normal(0, 0.01, 3),
                      rng.normal(0, 0.1, 3), rng.normal(0, 2, 3))


def _num_jacobian(fun: Callable[[I.InsState], Any], x: I.InsState, eps: float = 1e-6) -> np.ndarray:
    """∂ fun(x ⊞ δx) / ∂δx at 0 by central differences; fun returns a vector or an InsState."""
    cols = []
    for j in range(18):
        d = np.zeros(18)
        d[j] = eps
        a, b = fun(I.boxplus(x, d)), fun(I.boxplus(x, -d))
        if isinstance(a, I.InsState):
            ref = fun(x)
            a, b = I.boxminus(a, ref), I.boxminus(b, ref)
        cols.append((a - b) / (2 * eps))
    return np.column_stack(cols)


# --- 1. Jacobians -------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_measurement_jacobians_match_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = _random_state(rng)
    lever = rng.normal(0, 1.0, 3)
    omega = rng.normal(0, 0.5, 3)
    h, H = I.gps_model(x, lever)
    np.testing.assert_allclose(h, x.p_enu + x.R_enu_body @ lever + x.b_gps, atol=1e-12)
    np.testing.assert_allclose(H, _num_jacobian(lambda s: I.gps_model(s, lever)[0], x), atol=1e-6)
    for raw in (False, True):
        h, H = I.body_velocity_model(x, omega, lever, omega_is_raw=raw)
        w = omega - x.b_g if raw else omega
        np.testing.assert_allclose(h, x.R_enu_body.T @ x.v_enu + np.cross(w, lever), atol=1e-12)
        H_num = _num_jacobian(lambda s, raw=raw: I.body_velocity_model(s, omega, lever, raw)[0], x)
        np.testing.assert_allclose(H, H_num, atol=1e-6)
        assert np.any(H[:, I.IBG] != 0) == raw


@pytest.mark.parametrize("seed", range(3))
def test_error_dynamics_match_finite_differences_of_the_strapdown(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    x = _random_state(rng)
    x.p_enu = rng.normal(0, 1, 3)  # A does not depend on p; small values keep round-off < 1e-7
    w_m, f_m = rng.normal(0, 0.5, 3), rng.normal(0, 2, 3) + [0, 0, G0]
    tau = 100.0

    def phi(dt: float) -> np.ndarray:
        return _num_jacobian(lambda s: I.strapdown_step(s, w_m, f_m, dt, G0, tau), x, eps=1e-4)

    def ddt(h: float) -> np.ndarray:  # d/dt of the transition at dt = 0, error c h²
        return (phi(h) - phi(-h)) / (2 * h)

    h = 2e-3
    A_num = (4 * ddt(h / 2) - ddt(h)) / 3  # Richardson: the h² term cancels
    A = I.error_dynamics(x.R_enu_body, w_m - x.b_g, f_m - x.b_a, tau)
    np.testing.assert_allclose(A, A_num, atol=1e-6)


def test_filter_covariance_step_is_the_nominal_steps_jacobian() -> None:
    """One 10 ms IMU step: ``P(I) − P(0) = Φ Φᵀ`` with Φ the finite-difference Jacobian of the
    nominal propagation (the discretisation, not only A), and ``P(0) = Q_d ≈ Q_c dt``."""
    rng = np.random.default_rng(7)
    x = _random_state(rng)
    w_m, f_m, dt = rng.normal(0, 0.5, 3), rng.normal(0, 2, 3) + [0, 0, G0], 0.01
    cfg = InsConfig()
    tau = cfg.gps_bias_tau_s
    Phi = _num_jacobian(lambda s: I.strapdown_step(s, w_m, f_m, dt, G0, tau), x, 1e-5)
    P = {}
    for name, P0 in (("I", np.eye(18)), ("0", np.zeros((18, 18)))):
        f = I.ErrorStateIns(cfg, x, P0=P0, gravity_ms2=G0)
        f.propagate_imu(x.t_ns + int(dt * NS), w_m, f_m)
        P[name] = f.P
    # equal to O(dt³) (measured 8.5e-7; A frozen at the start attitude: 4e-4)
    np.testing.assert_allclose(P["I"] - P["0"], Phi @ Phi.T, atol=2e-6)
    q = np.concatenate([[0] * 3, [cfg.accel_noise_density_mps2_sqrthz**2] * 3,
                        [cfg.gyro_noise_density_radps_sqrthz**2] * 3,
                        [cfg.gyro_bias_walk_radps_sqrts**2] * 3,
                        [cfg.accel_bias_walk_mps2_sqrts**2] * 3])
    np.testing.assert_allclose(np.diag(P["0"])[3:15], q[3:15] * dt, rtol=1e-3)
    e = math.exp(-2 * dt / cfg.gps_bias_tau_s)  # the Gauss–Markov block is exact
    np.testing.assert_allclose(np.diag(P["0"])[15:], np.square(cfg.gps_bias_sigma_m) * (1 - e),
                               rtol=1e-12)


def test_kinematic_propagation_is_the_exact_arc_and_its_jacobian() -> None:
    rng = np.random.default_rng(3)
    x = _random_state(rng)
    x.R_enu_body = lie.so3_exp([0, 0, 0.7])
    v, w = 1.5, 0.4
    f = I.ErrorStateIns(InsConfig(), x, P0=np.eye(18))
    for k in range(1, 101):  # 2 s at 50 Hz
        f.propagate_kinematic(x.t_ns + k * 20_000_000, v, w, 0.0, 0.0)
    s = f.state
    # circle: p = p0 + (v/ω) [sin(ψ0 + ωt) − sin ψ0, −cos(ψ0 + ωt) + cos ψ0]
    psi0, t = 0.7, 2.0
    exact = x.p_enu[:2] + v / w * np.array([math.sin(psi0 + w * t) - math.sin(psi0),
                                            -math.cos(psi0 + w * t) + math.cos(psi0)])
    np.testing.assert_allclose(s.p_enu[:2], exact, atol=1e-12)
    np.testing.assert_allclose(s.v_enu, [v * math.cos(psi0 + w * t), v * math.sin(psi0 + w * t), 0],
                               atol=1e-12)
    # one step's covariance is F Fᵀ with F the Jacobian of the step (σ = 0, bias walks tiny)
    g = I.ErrorStateIns(InsConfig(gyro_bias_walk_radps_sqrts=0, accel_bias_walk_mps2_sqrts=0), x,
                        P0=np.eye(18))
    t1 = x.t_ns + 20_000_000

    def step(st: I.InsState) -> I.InsState:
        k = I.ErrorStateIns(InsConfig(), st)
        k.propagate_kinematic(t1, v, w, 0.0, 0.0)
        return k.state

    F = _num_jacobian(step, x, 1e-6)
    g.propagate_kinematic(t1, v, w, 0.0, 0.0)
    F[I.IBP, I.IBP] = np.eye(3) * math.exp(-0.02 / 100.0)
    np.testing.assert_allclose(g.P[:15, :15], (F @ F.T)[:15, :15], atol=1e-8)


def test_pose_cov_body_is_the_reported_body_convention() -> None:
    rng = np.random.default_rng(5)
    x = _random_state(rng)
    L = rng.normal(size=(18, 18))
    f = I.ErrorStateIns(InsConfig(), x, P0=L @ L.T)

    def xi(s: I.InsState) -> np.ndarray:  # the repo's ξ = (Log(R̂ᵀ R), R̂ᵀ (p − p̂))
        return lie.pose_error_body(x.R_enu_body, x.p_enu, s.R_enu_body, s.p_enu)

    J = _num_jacobian(xi, x)
    np.testing.assert_allclose(f.pose_cov_body(), J @ (L @ L.T) @ J.T, rtol=1e-7, atol=1e-7)


# --- 2. strapdown on the noise-free simulator -----------------------------------------------------
def _collect(log: Any, topics: set[str]) -> list[tuple[str, int, Any]]:
    return [(topic, t, rec) for topic, t, rec in log.messages if topic in topics]


@pytest.mark.slow
def test_noise_free_strapdown_reproduces_the_two_laps() -> None:
    log = outdoor.make(2, None, noise=False, camera_rate_hz=0.1)  # 242 s, 600 m
    model = log.truth["model"]
    msgs = _collect(log, {"/imu/data", "/mocap/pose"})
    imu = [(t, r.angular_velocity, r.linear_acceleration) for k, t, r in msgs if k == "/imu/data"]
    truth = {t: r for k, t, r in msgs if k == "/mocap/pose"}
    f = I.ErrorStateIns(InsConfig(), I.InsState(imu[0][0], np.zeros(3), np.zeros(3), np.eye(3)),
                        gravity_ms2=model.g_ms2)
    err, yaw_err = [], []
    for prev, (t, _, _) in zip(imu[:-1], imu[1:]):
        f.propagate_imu(t, prev[1], prev[2])  # the previous sample, held
        if t in truth:
            s = f.state
            err.append(np.linalg.norm(s.p_enu - truth[t].position))
            yaw_err.append(lie.so3_log(lie.quat_to_matrix(truth[t].quat_xyzw).T @ s.R_enu_body)[2])
    assert len(err) == 12099
    # measured: 3.9 mm after 242 s (a plain zero-order hold: 16 mm; Euler: metres)
    assert max(err) < 0.01
    assert np.max(np.abs(yaw_err)) < 1e-5


# --- 3. stationary: which biases are observable ---------------------------------------------------
B_G, B_A = np.array([0.002, -0.0015, 0.001]), np.array([0.03, -0.04, 0.05])


def _stationary(noise: bool, yaw_rate: bool = True) -> tuple[I.ErrorStateIns, np.ndarray]:
    """60 s at rest, level: f = (0, 0, g) + b_a, ω = b_g (+ white noise at the configured density);
    wheels at 50 Hz (zero body velocity, zero yaw rate), GPS at 5 Hz at a fixed point (σ 1 m)."""
    rng = np.random.default_rng(11)
    cfg = InsConfig(gps_covariance_includes_bias=False)
    sig_g = cfg.gyro_noise_density_radps_sqrthz * 10.0 * noise  # per sample at 100 Hz
    sig_a = cfg.accel_noise_density_mps2_sqrthz * 10.0 * noise
    f = I.ErrorStateIns(cfg, I.InsState(0, np.zeros(3), np.zeros(3), np.eye(3)), gravity_ms2=G0)
    P0 = f.P
    sig_yaw = math.hypot(0.005, sig_g)  # still wheels + the gyro's own sample noise
    prev = None
    for k in range(1, 6001):
        w = B_G + rng.normal(0, 1, 3) * sig_g
        fs = np.array([0, 0, G0]) + B_A + rng.normal(0, 1, 3) * sig_a
        f.propagate_imu(k * 10_000_000, *(prev or (w, fs)))  # the previous sample, held
        prev = (w, fs)
        if k % 2 == 0:
            f.update_body_velocity(np.zeros(3), np.eye(3) * 0.01**2, w - f.state.b_g)
            if yaw_rate:
                f.update_yaw_rate(0.0, sig_yaw, w[2])
        if k % 20 == 0:
            f.update_gps(rng.normal(0, 1.0, 3) * noise, np.eye(3))
    return f, P0


def test_stationary_recovers_gyro_biases_and_vertical_accel_bias() -> None:
    f, P0 = _stationary(noise=True)
    s, sd = f.state, np.sqrt(np.diag(f.P))
    # measured: |v| 5.1 mm/s (σ 2.9 mm/s per axis)
    assert np.all(np.abs(s.v_enu) < 3 * sd[I.IV]) and np.all(sd[I.IV] < 0.005)
    # measured: errors (−0.1, 1.0, −1.4)e-4 rad/s, σ (1.0, 1.0, 1.5)e-4 (x, y from the tilt drift
    # the zero-velocity updates see, z from the wheels' zero yaw rate)
    assert np.all(np.abs(s.b_g - B_G) < 3 * sd[I.IBG]) and np.all(sd[I.IBG] < 2e-4)
    # measured: 2.6e-4 m/s² (σ 1.6e-3)
    assert abs(s.b_a[2] - B_A[2]) < 3 * sd[I.IBA][2] and sd[I.IBA][2] < 0.003
    # x/y accel bias vs tilt: only δv̇ = g δθ_y − δb_a,x (and its y twin) is seen, so the posterior
    # variance is the prior's conditioned on that sum: σ_a² (g σ_θ)² / (σ_a² + (g σ_θ)²)
    s_a, s_t = math.sqrt(P0[12, 12]), G0 * math.sqrt(P0[6, 6])
    closed = s_a * s_t / math.hypot(s_a, s_t)  # 0.0445 of 0.05 m/s²
    np.testing.assert_allclose(sd[12:14], closed, rtol=0.02)
    assert np.all(np.abs(s.b_a[:2] - B_A[:2]) > 0.5 * np.abs(B_A[:2]))  # not recovered
    # yaw is unobservable at rest: its σ does not collapse (0.1 → 0.066 rad: the EKF linearises
    # at the noisy f̂, whose horizontal part couples yaw into velocity; noise-free it stays, below)
    assert sd[8] > 0.5 * math.sqrt(P0[8, 8])


def test_stationary_yaw_and_gyro_z_bias_need_more_than_zero_velocity() -> None:
    f, P0 = _stationary(noise=False)
    sd = np.sqrt(np.diag(f.P))
    # yaw: (almost) nothing learned, measured 0.0992 of 0.1 rad (what is left: f̂ = f − b̂_a keeps a
    # horizontal part while b̂_a is wrong, the same linearisation effect as with noise)
    assert sd[8] >= 0.95 * math.sqrt(P0[8, 8])
    f, P0 = _stationary(noise=False, yaw_rate=False)
    sd = np.sqrt(np.diag(f.P))
    assert sd[I.IBG][2] > 0.99 * math.sqrt(P0[11, 11])  # b_g,z: unobservable without the wheels' ω
    assert np.all(sd[I.IBG][:2] < 0.1 * math.sqrt(P0[9, 9]))


# --- 4. consistency on the noisy simulator, and the lever arm -------------------------------------
def _run_outdoor(seed: int, duration_s: float, outage_start_s: float) -> dict[str, np.ndarray]:
    """IMU propagation + GPS + wheel speed + NHC, as a runner feeds them; NEES once a second.

    The wheels' yaw rate is not used: the simulated wheels' differential scale error (0.05 % per
    wheel) biases it by ~0.003 rad/s at 2.5 m/s, more than the gyro bias it would calibrate.
    """
    log = outdoor.make(seed, duration_s, camera_rate_hz=0.1, gps_outage_start_s=outage_start_s)
    model, scfg = log.truth["model"], log.truth["config"]
    prio = {"/imu/data": 0, "/gps/fix": 1, "/wheel_encoders": 1, "/mocap/pose": 2}
    msgs = sorted(_collect(log, set(prio)), key=lambda m: (m[1], prio[m[0]]))
    cfg = InsConfig()
    P0 = I.initial_covariance(cfg)
    rng = np.random.default_rng(seed)
    d0 = np.zeros(18)
    d0[:9] = rng.normal(size=9) * np.sqrt(np.diag(P0)[:9])  # initial error drawn from P0
    start = I.boxplus(I.InsState(msgs[0][1], np.zeros(3), np.zeros(3), np.eye(3)), d0)
    f = I.ErrorStateIns(cfg, start, P0, gravity_ms2=model.g_ms2)
    R_wheel = np.diag([cfg.wheel_sigma_mps**2, cfg.nhc_sigma_mps**2, cfg.nhc_sigma_mps**2])
    last_imu = last_enc = None
    out: dict[str, list] = {"t": [], "err": [], "nees_p": [], "nees_v": [], "nees_th": [],
                            "accepted": []}
    for topic, t, rec in msgs:
        if topic == "/imu/data":
            f.propagate_imu(t, *(last_imu or (rec.angular_velocity, rec.linear_acceleration)))
            last_imu = (rec.angular_velocity, rec.linear_acceleration)
        elif topic == "/gps/fix":
            enu = model.ltp.geodetic_to_enu(rec.latitude_deg, rec.longitude_deg, rec.altitude_m)
            out["accepted"].append(f.update_gps(np.asarray(enu), rec.position_cov).accepted)
        elif topic == "/wheel_encoders":
            if last_enc is not None:
                dc = rec.position - last_enc[1]
                v, _ = I.wheel_twist(dc[0], dc[1], (t - last_enc[0]) / NS,
                                     scfg.encoder_counts_per_m, scfg.track_width_m)
                # forward speed and the non-holonomic constraint (zero lateral, vertical) at once
                f.update_body_velocity([v, 0.0, 0.0], R_wheel, last_imu[0] - f.state.b_g)
            last_enc = (t, rec.position.copy())
        elif (t - msgs[0][1]) % NS == 0:  # evaluate once a second
            s, P = f.state, f.P
            st = model.state(np.array([t]))
            e = s.p_enu - rec.position
            yaw = st["yaw"][0]
            ev = s.v_enu - st["v"][0] * np.array([math.cos(yaw), math.sin(yaw), 0.0])
            eth = lie.so3_log(s.R_enu_body.T @ lie.quat_to_matrix(rec.quat_xyzw))
            out["t"].append((t - msgs[0][1]) / NS)
            out["err"].append(e)
            for key, err, sl in (("nees_p", e, I.IP), ("nees_v", ev, I.IV),
                                 ("nees_th", eth, I.ITH)):
                out[key].append(err @ np.linalg.solve(P[sl, sl], err))
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.mark.slow
def test_nees_is_consistent_through_an_outage() -> None:
    """Four 120 s runs, GPS outage 60–90 s. One run's position error is mostly the split of the
    first fixes between position and GPS bias (drawn once, kept for ~τ = 100 s), so a single run
    has few effective degrees of freedom: the ANEES is pooled over the runs."""
    runs = [_run_outdoor(seed, 120.0, 60.0) for seed in (1, 2, 3, 4)]
    anees = {k: np.array([r[k].mean() / 3.0 for r in runs])
             for k in ("nees_p", "nees_v", "nees_th")}
    # measured per run: position 0.32, 0.40, 5.30, 1.93 (pooled 1.99); velocity 0.96, 0.92, 0.94,
    # 0.69 (0.88); attitude 1.06, 0.92, 2.05, 0.67 (1.17)
    assert 0.3 < anees["nees_p"].mean() < 3.0, anees
    assert 0.5 < anees["nees_v"].mean() < 2.0, anees
    assert 0.3 < anees["nees_th"].mean() < 3.0, anees
    for r in runs:
        horiz = np.linalg.norm(r["err"][:, :2], axis=1)
        in_outage = (r["t"] >= 60) & (r["t"] < 90)
        assert np.sqrt(np.mean(horiz**2)) < 8.0 and horiz[in_outage].max() < 10.0
        assert np.mean(r["accepted"]) > 0.99  # the 99.9 % gate lets honest fixes through


def _lever_run(model_lever: bool) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free IMU, GPS antenna at l = (0.6, −0.8, 0) m (1 m), fixes with 5 cm white noise."""
    log = outdoor.make(6, 60.0, noise=False, camera_rate_hz=0.1)
    model = log.truth["model"]
    msgs = _collect(log, {"/imu/data", "/mocap/pose"})
    lever = np.array([0.6, -0.8, 0.0])
    cfg = InsConfig(gps_bias_sigma_m=(0.01, 0.01, 0.01), gps_covariance_includes_bias=False)
    rng = np.random.default_rng(6)
    f = I.ErrorStateIns(cfg, I.InsState(msgs[0][1], np.zeros(3), np.zeros(3), np.eye(3)),
                        gravity_ms2=model.g_ms2)
    last = None
    err, along = [], []
    for topic, t, rec in msgs:
        if topic == "/imu/data":
            f.propagate_imu(t, *(last or (rec.angular_velocity, rec.linear_acceleration)))
            last = (rec.angular_velocity, rec.linear_acceleration)
        elif (t - msgs[0][1]) % 200_000_000 == 0 and t > msgs[0][1]:  # 5 Hz, after the IMU at t
            R = lie.quat_to_matrix(rec.quat_xyzw)
            z = rec.position + R @ lever + rng.normal(0, 0.05, 3)
            f.update_gps(z, np.eye(3) * 0.05**2, lever if model_lever else None)
            e = f.state.p_enu - rec.position
            err.append(np.linalg.norm(e))
            along.append(e @ (R @ lever))  # the error along the antenna's offset, |l| = 1
    return np.asarray(err), np.asarray(along)


@pytest.mark.slow
def test_lever_arm_matters() -> None:
    err, _ = _lever_run(True)
    err_off, along_off = _lever_run(False)
    # measured after the first 5 s (the robot turns by 170°): modelled median 4.5 cm, max 12 cm;
    # ignored: median 0.997 m along R l, never below 0.90 m
    assert np.median(err[25:]) < 0.08 and err[25:].max() < 0.2
    assert np.median(along_off[25:]) > 0.95 and along_off[25:].min() > 0.85


# --- 5. gating and bad input ----------------------------------------------------------------------
def _converged_filter() -> I.ErrorStateIns:
    f = I.ErrorStateIns(InsConfig(), I.InsState(0, np.zeros(3), np.zeros(3), np.eye(3)),
                        gravity_ms2=G0)
    for k in range(1, 101):
        f.propagate_imu(k * 10_000_000, np.zeros(3), [0, 0, G0])
        if k % 20 == 0:
            assert f.update_gps(np.zeros(3), np.diag([1.0 + 2.25, 1.0 + 2.25, 2.25 + 9.0])).accepted
    return f


def test_gps_outlier_is_gated_and_changes_nothing() -> None:
    f = _converged_filter()
    before, P_before = f.state, f.P
    res = f.update_gps(np.array([50.0, 0.0, 0.0]), np.diag([3.25, 3.25, 11.25]))
    assert not res.accepted and res.dof == 3 and res.nis > f.gps_gate_nis
    after = f.state
    for name in ("p_enu", "v_enu", "R_enu_body", "b_g", "b_a", "b_gps"):
        np.testing.assert_array_equal(getattr(after, name), getattr(before, name))
    np.testing.assert_array_equal(f.P, P_before)
    assert f.gps_gate_nis == pytest.approx(chi2.ppf(0.999, 3), rel=1e-10)  # 16.27
    ok = f.update_gps(np.array([0.5, -0.3, 0.2]), np.diag([3.25, 3.25, 11.25]))
    assert ok.accepted and ok.nis < f.gps_gate_nis
    no_gate = I.ErrorStateIns(InsConfig(gps_gate_probability=None), before)
    assert no_gate.update_gps(np.array([50.0, 0.0, 0.0]), np.eye(3)).accepted


@pytest.mark.parametrize("call", [
    lambda f: f.update_gps(np.array([np.nan, 0.0, 0.0]), np.eye(3)),
    lambda f: f.update_gps(np.zeros(3), np.diag([1.0, np.inf, 1.0])),
    lambda f: f.update_gps(np.zeros(3), -np.eye(3)),
    lambda f: f.update_body_velocity([np.nan], [[1.0]], np.zeros(3), axes=(0,)),
    # the runner's fused wheel-speed + non-holonomic update (3 rows, one kernel call)
    lambda f: f.update_body_velocity([1.0, 0.0, np.nan], np.eye(3), np.zeros(3)),
    lambda f: f.update_body_velocity([1.0, 0.0, 0.0], np.eye(3), [0.0, np.inf, 0.0]),
    lambda f: f.update_body_velocity([1.0, 0.0, 0.0], np.eye(3), np.zeros(3), [np.nan, 0, 0]),
    lambda f: f.update_body_velocity([1.0, 0.0, 0.0], np.diag([1.0, 0.0, 1.0]), np.zeros(3)),
    lambda f: f.update_body_velocity([1.0, 0.0, 0.0], [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0],
                                                       [0.0, 0.0, 1.0]], np.zeros(3)),
    lambda f: f.update_yaw_rate(np.nan, 0.1, 0.0),
    lambda f: f.propagate_imu(2 * NS, [0, np.nan, 0], [0, 0, G0]),
    lambda f: f.propagate_imu(0, np.zeros(3), [0, 0, G0]),  # before the filter time
    lambda f: f.propagate_kinematic(2 * NS, np.inf, 0.0, 0.1, 0.1),
])
def test_bad_measurements_raise_data_error(call) -> None:  # type: ignore[no-untyped-def]
    f = _converged_filter()
    before = f.state
    with pytest.raises(DataError):
        call(f)
    np.testing.assert_array_equal(f.state.p_enu, before.p_enu)


# --- helpers with closed forms --------------------------------------------------------------------
@pytest.mark.parametrize("dof", [1, 2, 3, 4, 5, 6, 7])
def test_chi2_matches_scipy(dof: int) -> None:
    for x in (0.01, 0.5, 3.0, 11.0, 40.0):
        assert chi2_cdf(x, dof) == pytest.approx(chi2.cdf(x, dof), abs=1e-13)
    for p in (0.5, 0.95, 0.999):
        assert chi2_ppf(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-10)


def test_wheel_twist_is_eq_10() -> None:
    # 3260 counts/m, 20 ms: left 0.05 m, right 0.06 m → v = 2.75 m/s, ω = 0.5 / 0.6 rad/s
    v, w = I.wheel_twist(163.0, 195.6, 0.02, 3260.0, 0.6)
    assert v == pytest.approx(2.75) and w == pytest.approx(0.5 / 0.6)
    with pytest.raises(DataError):
        I.wheel_twist(1.0, 1.0, 0.0, 3260.0, 0.6)


def test_alignment_and_heading_closed_forms() -> None:
    roll, pitch = 0.03, -0.02
    R = I.rotation_from_rpy(roll, pitch, 1.0)
    f = np.tile(R.T @ [0, 0, G0], (100, 1))
    w = np.tile([1e-3, -2e-3, 5e-4], (100, 1))
    r, p, bg = I.align_stationary(f, w)
    assert r == pytest.approx(roll, abs=1e-12) and p == pytest.approx(pitch, abs=1e-12)
    np.testing.assert_allclose(bg, w[0])
    with pytest.raises(DataError):
        I.align_stationary(np.zeros((0, 3)), np.zeros((0, 3)))
    track = np.column_stack([np.linspace(0, 30, 31) * math.cos(0.4),
                             np.linspace(0, 30, 31) * math.sin(0.4), np.zeros(31)])
    assert I.heading_from_track(track, 20.0) == pytest.approx(0.4)
    assert I.heading_from_track(track, 40.0) is None


def test_gps_white_covariance_removes_the_bias_variance() -> None:
    W = I.gps_white_covariance(np.diag([3.25, 3.25, 11.25]), (1.5, 1.5, 3.0))
    np.testing.assert_allclose(W, np.diag([1.0, 1.0, 2.25]), atol=1e-12)
    W = I.gps_white_covariance(np.eye(3) * 1e-4, (1.5, 1.5, 3.0))  # RTK-like: kept at 10 %
    np.testing.assert_allclose(W, np.eye(3) * 1e-5, atol=1e-15)


def test_config_rules_cover_every_field_and_refuse_bad_values() -> None:
    names = {f.name for f in dataclasses.fields(InsConfig)}
    assert names == set(INS_RULES)
    assert InsConfig.paper() == InsConfig()
    with pytest.raises(ConfigError, match="ins.gps_bias_tau_s"):
        InsConfig(gps_bias_tau_s=0.0)
    with pytest.raises(ConfigError, match="ins.gps_gate_probability"):
        InsConfig(gps_gate_probability=1.0)
    with pytest.raises(ConfigError, match="ins.gps_bias_sigma_m"):
        InsConfig(gps_bias_sigma_m=(1.0, 0.0, 1.0))
    with pytest.raises(ConfigError, match="ins.nonholonomic"):
        InsConfig(nonholonomic=1)  # type: ignore[arg-type]
    # the documented conversion: 0.005 rad/s per sample at 100 Hz
    assert InsConfig().gyro_noise_density_radps_sqrthz == pytest.approx(0.005 / math.sqrt(100))


def test_a_2d_fix_is_the_limit_of_an_unbounded_up_variance_and_gated_by_chi2_2() -> None:
    """``update_gps(axes=(0, 1))`` gives what a 3-D fix with an up variance of 1e14 m² gives, and
    leaves the up estimate to the rest of the filter; its gate is χ²(2) at the same level."""
    R = np.diag([3.25, 3.25, 11.25])
    two, three = _converged_filter(), _converged_filter()
    R_far = R.copy()
    R_far[2, 2] = 1e14
    a = two.update_gps(np.array([0.5, -0.3, 80.0]), R, axes=(0, 1))
    b = three.update_gps(np.array([0.5, -0.3, 0.0]), R_far)
    assert a.accepted and b.accepted and a.dof == 2 and a.nis == pytest.approx(b.nis, abs=1e-9)
    np.testing.assert_allclose(two.state.p_enu, three.state.p_enu, atol=1e-8)
    np.testing.assert_allclose(two.P, three.P, atol=1e-8)
    # an east offset whose NIS (15) lies between the χ²(2) and χ²(3) gates (13.8, 16.3)
    unit = _converged_filter().update_gps(np.array([1.0, 0.0, 0.0]), R, axes=(0, 1)).nis
    out = _converged_filter().update_gps(np.array([math.sqrt(15.0 / unit), 0.0, 0.0]), R,
                                         axes=(0, 1))
    assert not out.accepted and out.nis == pytest.approx(15.0)
    with pytest.raises(PipelineError):
        _converged_filter().update_gps(np.zeros(3), R, axes=(0, 0))
