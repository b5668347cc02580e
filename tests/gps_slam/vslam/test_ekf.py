"""V-SLAM EKF: Jacobians vs central differences, the O(n) prediction vs the dense one, exactness on
a noise-free scene, convergence from a wrong depth prior, NEES consistency (known map and SLAM),
inverse depth -> XYZ against sampling, relative motion against Monte Carlo, GPS bias, gating,
submap support and bad input.

The Monte Carlo tests keep the state below ~60 (two landmarks per billboard, landmarks dropped
when out of view) so that the n x D x n products stay single-threaded in OpenBLAS.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from formats.errors import PipelineError
from pipelines import lie
from pipelines.gps_slam.vslam import ekf as E
from pipelines.gps_slam.vslam.camera import CameraModel
from pipelines.gps_slam.vslam.ekf import VslamEkf, wrap_angle
from pipelines.gps_slam.vslam.synthetic import OracleFrontend, SceneConfig, make_scene
from pipelines.simulation.camera import R_BASE_OPTICAL

BIAS_SIGMA, BIAS_TAU = (1.5, 1.5, 3.0), 100.0
NO_MODEL_NOISE = (0.0, 0.0, 0.0, 0.0)


def _tilted_camera() -> CameraModel:
    """A camera mounted pitched down, yawed and off-centre, so no Jacobian term hides."""
    R = lie.so3_exp(np.array([0.0, 0.0, 0.1])) @ lie.so3_exp(np.array([0.0, 0.15, 0.0])) \
        @ R_BASE_OPTICAL
    K = np.array([[300.0, 0.0, 170.0], [0.0, 310.0, 115.0], [0.0, 0.0, 1.0]])
    return CameraModel(K, np.zeros(5), 320, 240, "plumb_bob", R, np.array([0.4, -0.1, 1.2]))


def _fd(fun, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Central differences of a vector function, columns = inputs."""
    x = np.asarray(x, float)
    cols = []
    for j in range(len(x)):
        d = np.zeros_like(x)
        d[j] = eps
        cols.append((np.asarray(fun(x + d)) - np.asarray(fun(x - d))) / (2 * eps))
    return np.stack(cols, axis=-1)


def _pose_err(ekf: VslamEkf, truth: np.ndarray) -> np.ndarray:
    e = ekf.pose - truth
    e[3] = wrap_angle(e[3])
    return e


# --- 1. Jacobians ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_motion_model_jacobians_match_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r = np.array([*rng.normal(0, 20, 3), rng.uniform(-math.pi, math.pi)])
    v, w, dt = rng.uniform(0.5, 3.0), rng.normal(0, 0.5), rng.uniform(0.05, 0.5)
    r1, F, G = E.motion_model(r, v, w, dt)
    # eq. 4 with the midpoint heading
    pb = r[3] + 0.5 * w * dt
    np.testing.assert_allclose(r1, r + [v * math.cos(pb) * dt, v * math.sin(pb) * dt, 0, w * dt])
    np.testing.assert_allclose(F, _fd(lambda x: E.motion_model(x, v, w, dt)[0], r), atol=1e-8)
    G_num = _fd(lambda u: E.motion_model(r, u[0], u[1], dt)[0], np.array([v, w]))
    np.testing.assert_allclose(G, G_num, atol=1e-8)


def _random_pose_and_attitude(rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
    r = np.array([*rng.normal(0, 5, 2), rng.normal(0, 0.3), rng.uniform(-math.pi, math.pi)])
    return r, float(rng.normal(0, 0.05)), float(rng.normal(0, 0.05))


@pytest.mark.parametrize("seed", range(4))
def test_xyz_observation_jacobians_match_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cam = _tilted_camera()
    r, roll, pitch = _random_pose_and_attitude(rng)
    _, Rc, pc = E.camera_pose(r, cam, roll, pitch)
    m = pc + Rc @ np.array([rng.normal(0, 2), rng.normal(0, 1), rng.uniform(4, 30)])
    uv, H_r, H_m, depth = E.observe_xyz(r, m, cam, roll, pitch)
    # eq. 12-13: the pinhole of the camera model at m^C = R_camᵀ (m − p_cam)
    np.testing.assert_allclose(uv[0], cam.project(Rc.T @ (m - pc))[0], atol=1e-9)
    assert depth[0] > 0
    f_r = lambda x: E.observe_xyz(x, m, cam, roll, pitch)[0][0]  # noqa: E731
    f_m = lambda x: E.observe_xyz(r, x, cam, roll, pitch)[0][0]  # noqa: E731
    np.testing.assert_allclose(H_r[0], _fd(f_r, r), atol=1e-5)
    np.testing.assert_allclose(H_m[0], _fd(f_m, m), atol=1e-5)


@pytest.mark.parametrize("seed", range(4))
def test_inverse_depth_observation_jacobians_match_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cam = _tilted_camera()
    r0, roll0, pitch0 = _random_pose_and_attitude(rng)
    rho = rng.uniform(0.03, 0.3)
    y, _, _ = E.inverse_depth_from_pixel(r0, rng.uniform([40, 40], [280, 200]), rho, cam,
                                         roll0, pitch0)
    point, _ = E.inverse_depth_to_xyz(y)
    # observe it from a pose moved by a metre or so
    r = r0 + np.array([*rng.normal(0, 0.7, 3), rng.normal(0, 0.05)])
    roll, pitch = roll0 + 0.01, pitch0 - 0.01
    uv, H_r, H_y, depth = E.observe_inverse_depth(r, y, cam, roll, pitch)
    uv_xyz, _, _, depth_xyz = E.observe_xyz(r, point, cam, roll, pitch)
    np.testing.assert_allclose(uv, uv_xyz, atol=1e-8)  # same point, either coding
    np.testing.assert_allclose(depth, depth_xyz, rtol=1e-9)
    f_r = lambda x: E.observe_inverse_depth(x, y, cam, roll, pitch)[0][0]  # noqa: E731
    f_y = lambda x: E.observe_inverse_depth(r, x, cam, roll, pitch)[0][0]  # noqa: E731
    np.testing.assert_allclose(H_r[0], _fd(f_r, r), atol=1e-5)
    np.testing.assert_allclose(H_y[0], _fd(f_y, y), atol=1e-4)


@pytest.mark.parametrize("seed", range(4))
def test_inverse_depth_initialisation_reprojects_and_its_jacobians_match(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cam = _tilted_camera()
    r, roll, pitch = _random_pose_and_attitude(rng)
    uv = rng.uniform([20, 20], [300, 220])
    y, G_r, G_uv = E.inverse_depth_from_pixel(r, uv, 0.1, cam, roll, pitch)
    _, _, pc = E.camera_pose(r, cam, roll, pitch)
    np.testing.assert_allclose(y[:3], pc, atol=1e-12)  # anchor = camera centre
    for rho in (1e-6, 0.05, 2.0):  # the pixel back from the same pose, whatever the depth
        yy = y.copy()
        yy[5] = rho
        np.testing.assert_allclose(E.observe_inverse_depth(r, yy, cam, roll, pitch)[0][0], uv,
                                   atol=1e-7)
        pt, J = E.inverse_depth_to_xyz(yy)
        np.testing.assert_allclose(np.linalg.norm(pt - pc), 1.0 / rho, rtol=1e-9)
        np.testing.assert_allclose(J, _fd(lambda x: E.inverse_depth_to_xyz(x)[0], yy, 1e-9 * max(
            1.0, rho)), rtol=1e-5, atol=1e-6 / rho)
    f_r = lambda x: E.inverse_depth_from_pixel(x, uv, 0.1, cam, roll, pitch)[0]  # noqa: E731
    f_uv = lambda x: E.inverse_depth_from_pixel(r, x, 0.1, cam, roll, pitch)[0]  # noqa: E731
    np.testing.assert_allclose(G_r, _fd(f_r, r), atol=1e-7)
    np.testing.assert_allclose(G_uv, _fd(f_uv, uv, 1e-4), atol=1e-8)


def test_rotation_convention_is_zyx_yaw_pitch_roll() -> None:
    for yaw, pitch, roll in ((0.3, -0.2, 0.1), (2.5, 0.4, -0.7)):
        T = lie.pose_from_xyz_rpy([0, 0, 0, roll, pitch, yaw])
        np.testing.assert_allclose(E.rotation_body(yaw, roll, pitch), T[:3, :3], atol=1e-12)
    # positive yaw turns the nose from east towards north
    np.testing.assert_allclose(E.rotation_body(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


# --- 2. the filter's bookkeeping ------------------------------------------------------------------
def _filter_with_landmarks(seed: int = 0) -> tuple[VslamEkf, list[int]]:
    rng = np.random.default_rng(seed)
    cam = _tilted_camera()
    f = VslamEkf(cam, [1.0, 2.0, 0.1, 0.3], np.diag([0.01, 0.02, 0.001, 0.001]), BIAS_SIGMA,
                 (50.0, 60.0, 70.0), model_noise_psd=(0.01, 0.02, 0.001, 0.0005))
    ids = []
    for _ in range(3):
        ids.append(f.add_inverse_depth(rng.uniform([40, 40], [280, 200]), 0.1, 0.05, 1.0))
        f.predict(1.5, 0.2, 0.1, 0.01, 0.001, roll=0.02, pitch=-0.01)
        ids.append(f.add_xyz(rng.normal([10, 5, 1], 1.0), np.eye(3) * 0.1))
    return f, ids


def test_prediction_changes_only_robot_and_bias_and_equals_the_dense_form() -> None:
    f, _ = _filter_with_landmarks()
    x, P = f.x, f.P
    v, w, dt, var_v, var_w = 2.0, -0.3, 0.2, 0.04, 0.003
    f.predict(v, w, dt, var_v, var_w)
    r1, Fr, G = E.motion_model(x[:4], v, w, dt)
    n = len(x)
    F = np.eye(n)
    F[:4, :4] = Fr
    phi = np.exp(-dt / np.array([50.0, 60.0, 70.0]))
    F[4:7, 4:7] = np.diag(phi)
    Q = np.zeros((n, n))
    Q[:4, :4] = G @ np.diag([var_v, var_w]) @ G.T + np.diag([0.01, 0.02, 0.001, 0.0005]) * dt
    Q[4:7, 4:7] = np.diag(np.square(BIAS_SIGMA) * (1 - phi**2))  # Q_b = σ²(1 − e^{−2dt/τ})
    np.testing.assert_allclose(f.P, F @ P @ F.T + Q, atol=1e-13)
    np.testing.assert_allclose(f.pose, [*r1[:3], wrap_angle(r1[3])], atol=1e-13)
    np.testing.assert_allclose(f.gps_bias, phi * x[4:7], atol=1e-15)
    np.testing.assert_array_equal(f.x[7:], x[7:])  # clone and landmarks are static


def test_ids_kinds_and_blocks_are_consistent_and_never_reused() -> None:
    f, ids = _filter_with_landmarks()
    assert f.ids == tuple(ids) and len(set(ids)) == 6
    assert [f.kind(i) for i in ids] == ["inverse_depth", "xyz"] * 3
    assert f.size == 11 + 3 * 6 + 3 * 3
    assert sum(f.block(i).stop - f.block(i).start for i in ids) == f.size - 11
    rem = f.remove_landmarks(ids[:2])
    new = f.add_xyz([1, 2, 3], np.eye(3))
    assert new == max(ids) + 1 and new not in ids[:2]
    with pytest.raises(PipelineError, match="no landmark with id"):
        f.kind(ids[0])
    with pytest.raises(PipelineError, match="issued earlier"):
        f.insert_landmarks(np.zeros((1, 3)), np.eye(3), ids=[999])
    back = f.insert_landmarks(rem.xyz, rem.cov, ids=rem.ids)  # the same landmarks come back
    np.testing.assert_array_equal(back, ids[:2])
    with pytest.raises(PipelineError, match="issued earlier"):
        f.insert_landmarks(rem.xyz, rem.cov, ids=rem.ids)  # already in the state


def test_remove_marginalises_and_returns_xyz_and_insert_has_no_cross_covariance() -> None:
    f, ids = _filter_with_landmarks(1)
    keep = [i for i in ids if i not in (ids[0], ids[3])]
    mean, cov = f.xyz_joint([ids[0], ids[3]], with_pose=False)
    idx_keep = np.r_[0:11, np.concatenate([np.arange(f.block(i).start, f.block(i).stop)
                                           for i in keep])]
    P_keep = f.P[np.ix_(idx_keep, idx_keep)]
    rem = f.remove_landmarks([ids[0], ids[3]])
    np.testing.assert_array_equal(rem.ids, [ids[0], ids[3]])
    np.testing.assert_allclose(rem.xyz.ravel(), mean)
    np.testing.assert_allclose(rem.cov, cov)
    np.testing.assert_allclose(f.P, P_keep)  # marginalising leaves the rest unchanged
    n = f.size
    new = f.insert_landmarks(rem.xyz, rem.cov)
    assert f.size == n + 6 and all(f.kind(i) == "xyz" for i in new)
    np.testing.assert_array_equal(f.P[n:, :n], 0.0)
    np.testing.assert_allclose(f.P[n:, n:], rem.cov)


def test_non_finite_covariance_and_bad_input_raise_pipeline_error() -> None:
    f, ids = _filter_with_landmarks()
    with pytest.raises(PipelineError, match="non-finite"):
        f.predict(1.0, 0.0, 0.1, math.inf, 0.0)
    f, ids = _filter_with_landmarks()
    with pytest.raises(PipelineError, match="dt must|need dt"):
        f.predict(1.0, 0.0, -0.1, 0.0, 0.0)
    with pytest.raises(PipelineError, match="finite"):
        f.predict(float("nan"), 0.0, 0.1, 0.0, 0.0)
    with pytest.raises(PipelineError, match="observed twice"):
        f.update_features([ids[1], ids[1]], np.zeros((2, 2)))
    with pytest.raises(PipelineError, match="ids but"):
        f.update_features([ids[1]], np.zeros((2, 2)))
    msg = str(pytest.raises(PipelineError, f.add_xyz, [0, 0, np.nan], np.eye(3)).value)
    assert "\n" not in msg


# --- 3. noise-free scene --------------------------------------------------------------------------
def _run(scene, ekf: VslamEkf, fe: OracleFrontend, steps: int, v_noise=None, w_noise=None,
         var_v: float = 1e-4, var_w: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Drive ``ekf`` along the scene with the oracle frontend: pose errors ``(steps, 4)`` and the
    robot NEES ``(steps,)`` after each frame."""
    fe.step(ekf, 0)
    errs, nees = [], []
    for k in range(steps):
        v = scene.v[k] + (0.0 if v_noise is None else v_noise[k])
        w = scene.omega[k] + (0.0 if w_noise is None else w_noise[k])
        ekf.predict(v, w, scene.dt, var_v, var_w, scene.roll[k + 1], scene.pitch[k + 1])
        fe.step(ekf, k + 1)
        e = _pose_err(ekf, scene.poses[k + 1])
        errs.append(e)
        nees.append(e @ np.linalg.solve(ekf.P_pose, e) if var_v > 0 else 0.0)
    return np.array(errs), np.array(nees)


def test_synthetic_scene_is_a_closed_loop_sampled_on_its_centre_line() -> None:
    from pipelines.gps_slam.vslam.synthetic import _point_at

    sc = make_scene(SceneConfig(sway_rad=0.05))
    s = np.concatenate([[0.0], np.cumsum(sc.v_arc * sc.dt)])
    for k in range(0, sc.n_steps, 7):
        p, psi = _point_at(sc.config, s[k])
        np.testing.assert_allclose(sc.poses[k, :2], p, atol=1e-9)
        assert abs(wrap_angle(sc.poses[k, 3] - psi)) < 1e-12
    np.testing.assert_allclose(sc.poses[-1], [0, 0, 0, 2 * math.pi], atol=1e-9)
    counts = np.array([sc.visible(k).sum() for k in range(sc.n_steps)])
    assert counts.min() >= 6  # always something to see
    idx, uv = sc.observe(40)
    R, pc = sc.camera_pose(40)
    np.testing.assert_allclose(uv, sc.camera.project((sc.landmarks[idx] - pc) @ R), atol=1e-12)
    assert make_scene(SceneConfig(sway_rad=0.05)).landmarks.tobytes() == sc.landmarks.tobytes()


def test_exact_data_and_exact_depths_reproduce_the_truth() -> None:
    """Exact inputs, exact pixels and exact inverse depths: every innovation is zero, so the
    filter sits on the truth — the generator and the observation model agree (with sway)."""
    sc = make_scene(SceneConfig(sway_rad=0.05, laps=0.5, board_grid=(2, 1)))
    ekf = VslamEkf(sc.camera, sc.poses[0], np.eye(4) * 1e-12, BIAS_SIGMA, BIAS_TAU,
                   model_noise_psd=NO_MODEL_NOISE)
    fe = OracleFrontend(sc, rho_sigma_rel=0.0, drop_after=10)
    errs, _ = _run(sc, ekf, fe, sc.n_steps - 1)
    assert np.max(np.abs(errs)) < 1e-9
    ids = ekf.ids
    np.testing.assert_allclose(ekf.landmarks_xyz(ids), fe.truth(ids), atol=1e-8)


def test_noise_free_scene_converges_from_a_wrong_depth_prior() -> None:
    """Civera's undelayed start (ρ = 0.1 ± 0.5 1/m for every feature, true depths 4-40 m), exact
    pixels and inputs, 60 % of the loop (two turns) with every landmark kept."""
    sc = make_scene(SceneConfig(board_grid=(2, 1), laps=0.6))
    ekf = VslamEkf(sc.camera, sc.poses[0], np.eye(4) * 1e-12, BIAS_SIGMA, BIAS_TAU,
                   model_noise_psd=NO_MODEL_NOISE)
    fe = OracleFrontend(sc, rho_prior=0.1, sigma_rho=0.5)
    errs, _ = _run(sc, ekf, fe, sc.n_steps - 1)
    assert np.max(np.linalg.norm(errs[:, :3], axis=1)) < 2e-3  # never more than 2 mm off
    assert np.linalg.norm(errs[-1, :3]) < 5e-4 and abs(errs[-1, 3]) < 5e-5
    ids = list(ekf.ids)
    err = np.linalg.norm(ekf.landmarks_xyz(ids) - fe.truth(ids), axis=1)
    xyz = np.array([ekf.kind(i) == "xyz" for i in ids])
    assert xyz.mean() > 0.9  # converged enough to be converted (linearity index < 0.1)
    assert np.median(err) < 1e-3 and np.max(err[xyz]) < 0.01
    for i in np.array(ids)[~xyz]:  # the rest: barely seen, still uncertain, but consistent
        e = ekf.landmark_xyz(i) - fe.truth([i])[0]
        assert e @ np.linalg.solve(ekf.landmark_cov(i), e) < chi2.ppf(0.999, 3)


# --- 4. consistency (Monte Carlo) -----------------------------------------------------------------
SV, SW, SPX = 0.05, 0.01, 0.5  # per-step input stds (m/s, rad/s) and pixel std
P0 = np.diag([0.02**2, 0.02**2, 0.02**2, 0.002**2])


def _mc_scene():
    return make_scene(SceneConfig(board_grid=(2, 1), dt_s=0.2, sway_rad=0.02))


def _anees_bounds(n_runs: int, dof: int = 4) -> tuple[float, float]:
    return tuple(chi2.ppf([0.025, 0.975], dof * n_runs) / n_runs)


def test_known_map_localisation_nees_is_consistent() -> None:
    """Known landmarks (XYZ, exact): the robot NEES averaged over 30 runs and 50 steps lies in the
    χ²(4·30)/30 95 % interval (conservative for the time average of correlated NEES)."""
    sc = _mc_scene()
    n_runs, steps = 30, 50
    nees = np.zeros((n_runs, steps))
    L0 = np.linalg.cholesky(P0)
    for run in range(n_runs):
        rng = np.random.default_rng([7, run])
        f = VslamEkf(sc.camera, sc.poses[0] + L0 @ rng.standard_normal(4), P0, BIAS_SIGMA,
                     BIAS_TAU, model_noise_psd=NO_MODEL_NOISE, sigma_px=SPX)
        ids: dict[int, int] = {}
        for k in range(steps):
            f.predict(sc.v[k] + SV * rng.standard_normal(),
                      sc.omega[k] + SW * rng.standard_normal(), sc.dt, SV**2, SW**2,
                      sc.roll[k + 1], sc.pitch[k + 1])
            idx, uv = sc.observe(k + 1, SPX, rng)
            gone = [j for j in ids if j not in set(idx.tolist())]
            if gone:
                f.remove_landmarks([ids.pop(j) for j in gone])
            for j in idx.tolist():
                if j not in ids:
                    ids[j] = f.add_xyz(sc.landmarks[j], np.eye(3) * 1e-12)
            f.update_features([ids[j] for j in idx.tolist()], uv, SPX, gate_prob=1.0)
            e = _pose_err(f, sc.poses[k + 1])
            nees[run, k] = e @ np.linalg.solve(f.P_pose, e)
    lo, hi = _anees_bounds(n_runs)
    assert lo <= nees.mean() <= hi, (lo, nees.mean(), hi)


def test_slam_nees_is_consistent_over_ten_seconds() -> None:
    """Full SLAM (inverse-depth start from a noisy epipolar-like depth, XYZ conversion, dropping
    landmarks out of view), a near-null initial covariance as the paper's, 40 runs x 50 steps
    (10 s, 20 m): robot ANEES in the χ²(4·40)/40 95 % interval, landmark NEES per dof near 1.

    EKF-SLAM loses consistency slowly (linearising at changing estimates adds information along
    the unobservable global pose; Huang, Mourikis, Roumeliotis 2008): with these seeds the
    run-averaged NEES climbs from 3.5 over the first 2 s to 4.0 over the last 2 s, and past 5
    on runs a few times longer, so the horizon is kept short."""
    sc = _mc_scene()
    n_runs, steps = 40, 50
    P0n = P0 * 1e-4
    nees = np.zeros((n_runs, steps))
    lm_nees = lm_dof = 0.0
    for run in range(n_runs):
        rng = np.random.default_rng([11, run])
        f = VslamEkf(sc.camera, sc.poses[0] + np.linalg.cholesky(P0n) @ rng.standard_normal(4),
                     P0n, BIAS_SIGMA, BIAS_TAU, model_noise_psd=NO_MODEL_NOISE, sigma_px=SPX)
        fe = OracleFrontend(sc, rng, sigma_px=SPX, rho_sigma_rel=0.3, drop_after=5)
        _, nees[run] = _run(sc, f, fe, steps, SV * rng.standard_normal(steps),
                            SW * rng.standard_normal(steps), SV**2, SW**2)
        ids = [i for i in f.ids if f.kind(i) == "xyz"]
        if ids:
            m, C = f.xyz_joint(ids, with_pose=False)
            d = m - fe.truth(ids).ravel()
            lm_nees += d @ np.linalg.solve(C, d)
            lm_dof += len(d)
    lo, hi = _anees_bounds(n_runs)
    assert lo <= nees.mean() <= hi, (lo, nees.mean(), hi)
    assert lm_dof > 100
    assert 0.8 < lm_nees / lm_dof < 1.4, lm_nees / lm_dof


# --- 5. inverse depth -> XYZ ----------------------------------------------------------------------
def _one_inverse_depth_landmark(sigma_rho: float) -> tuple[VslamEkf, int]:
    cam = _tilted_camera()
    f = VslamEkf(cam, [0.0, 0.0, 0.0, 0.2], np.diag([0.04, 0.09, 0.01, 1e-4]), BIAS_SIGMA,
                 BIAS_TAU)
    i = f.add_inverse_depth([230.0, 90.0], 0.1, sigma_rho, 1.0)  # 10 m away
    f.predict(2.0, 0.6, 1.0, 0.01, 1e-4)  # 2 m on, turned by 0.6 rad: a new viewing angle
    return f, i


def test_conversion_to_xyz_preserves_mean_and_covariance_against_sampling() -> None:
    """Sample the joint Gaussian of (robot, landmark) in inverse depth, map each sample to XYZ:
    the converted state's mean and covariance (landmark block and its cross-covariance with the
    robot) match the samples' to sampling and second-order accuracy (σ_ρ/ρ = 1 %; the heading's
    σ_ψ = 0.014 rad bends the mean by d σ_ψ²/2 ≈ 1 mm, 0.5 % of a σ)."""
    f, i = _one_inverse_depth_landmark(sigma_rho=0.001)
    assert f.linearity(i) < 0.1
    b = f.block(i)
    ix = np.r_[0:4, b.start:b.stop]
    mu, C = f.x[ix], f.P[np.ix_(ix, ix)]
    rng = np.random.default_rng(5)
    S = rng.multivariate_normal(mu, C, size=200_000)
    ct, st, cp, sp = np.cos(S[:, 7]), np.sin(S[:, 7]), np.cos(S[:, 8]), np.sin(S[:, 8])
    pts = S[:, 4:7] + np.column_stack([cp * ct, cp * st, sp]) / S[:, 9:10]  # a + m(θ, φ)/ρ
    joint = np.column_stack([S[:, :4], pts])
    assert f.convert_linear(0.1) == [i] and f.kind(i) == "xyz"
    b = f.block(i)
    ix = np.r_[0:4, b.start:b.stop]
    C_conv = f.P[np.ix_(ix, ix)]
    sd = np.sqrt(np.diag(C_conv))
    assert np.all(np.abs(f.x[ix] - joint.mean(axis=0)) < 0.02 * sd)
    np.testing.assert_allclose(f.x[b], E.inverse_depth_to_xyz(mu[4:])[0], atol=1e-12)
    C_mc = np.cov(joint.T)
    assert np.abs((C_conv - C_mc) / np.outer(sd, sd)).max() < 0.02  # correlation-scaled


def test_convert_linear_uses_the_linearity_index() -> None:
    f, i = _one_inverse_depth_landmark(sigma_rho=0.05)  # σ_d ≈ 5 m at 10 m: far from linear
    L = f.linearity(i)
    assert L > 0.5
    assert f.convert_linear(0.1) == [] and f.kind(i) == "inverse_depth"
    assert f.convert_linear(L * 1.01) == [i] and f.kind(i) == "xyz"
    # L_d = 4 σ_d |cos α| / d_1 by hand (Civera 2008)
    f, i = _one_inverse_depth_landmark(sigma_rho=0.05)
    y, var_rho = f.params(i), f.P[f.block(i).stop - 1, f.block(i).stop - 1]
    _, _, pc = E.camera_pose(f.pose, f.camera)
    pt, _ = E.inverse_depth_to_xyz(y)
    h = pt - pc
    m = np.array([math.cos(y[4]) * math.cos(y[3]), math.cos(y[4]) * math.sin(y[3]),
                  math.sin(y[4])])
    by_hand = 4 * math.sqrt(var_rho) / y[5] ** 2 * abs(m @ h / np.linalg.norm(h)) \
        / np.linalg.norm(h)
    assert L == pytest.approx(by_hand, rel=1e-12)


# --- 6. relative motion ---------------------------------------------------------------------------
def test_relative_motion_covariance_matches_monte_carlo() -> None:
    """Clone, drive 20 noisy steps (a turn, then nearly straight: the chord is off the mean
    heading) with a GPS fix half-way, read (distance, Δψ): over 1200 runs the errors against the
    true relative motion have the filter's 2 x 2 covariance — which rests on the clone's
    cross-covariance: with a 0.5 m / 0.05 rad initial uncertainty, ignoring it would make the
    distance variance over 100 times too large."""
    cam = _tilted_camera()
    P0r = np.diag([0.25, 0.25, 0.01, 0.0025])
    L0 = np.linalg.cholesky(P0r)
    x0 = np.array([10.0, -5.0, 0.0, 0.7])
    dt, steps, sv, sw, tau = 0.1, 20, 0.1, 0.03, 20.0
    v = np.full(steps, 2.0)
    w = np.where(np.arange(steps) < 10, 0.8, -0.1)
    bias_sigma = np.array([0.3, 0.3, 0.5])
    R_gps = np.diag([0.5, 0.5, 1.0])
    L_gps = np.linalg.cholesky(R_gps)
    phi = math.exp(-dt / tau)
    n_runs = 1200
    err, covs = np.zeros((n_runs, 2)), np.zeros((n_runs, 2, 2))
    lateral = np.zeros(n_runs)
    rng = np.random.default_rng(21)
    for run in range(n_runs):
        f = VslamEkf(cam, x0, P0r, bias_sigma, tau)
        truth = x0 + L0 @ rng.standard_normal(4)
        b = bias_sigma * rng.standard_normal(3)
        f.predict(2.0, 0.0, dt, sv**2, sw**2)  # some history before the clone
        truth = E.motion_model(truth, 2.0 + sv * rng.standard_normal(),
                               sw * rng.standard_normal(), dt)[0]
        b = phi * b + bias_sigma * math.sqrt(1 - phi**2) * rng.standard_normal(3)
        f.clone_pose()
        t0 = truth.copy()
        for k in range(steps):
            truth = E.motion_model(truth, v[k] + sv * rng.standard_normal(),
                                   w[k] + sw * rng.standard_normal(), dt)[0]
            f.predict(v[k], w[k], dt, sv**2, sw**2)
            b = phi * b + bias_sigma * math.sqrt(1 - phi**2) * rng.standard_normal(3)
            if k == steps // 2:
                f.update_gps(truth[:3] + b + L_gps @ rng.standard_normal(3), R_gps,
                             gate_prob=1.0)
        rm = f.relative_motion()
        dpsi = wrap_angle(truth[3] - t0[3])
        pb = t0[3] + 0.5 * dpsi
        d_true = (truth[0] - t0[0]) * math.cos(pb) + (truth[1] - t0[1]) * math.sin(pb)
        err[run] = [rm.distance_m - d_true, wrap_angle(rm.dpsi_rad - dpsi)]
        covs[run] = rm.cov
        c = f.clone
        lateral[run] = -(f.pose[0] - c[0]) * math.sin(pb) + (f.pose[1] - c[1]) * math.cos(pb)
    assert np.abs(lateral).mean() > 0.1  # the ∂d/∂ψ terms matter
    C = covs.mean(axis=0)
    C_mc = np.cov(err.T)
    sd = np.sqrt(np.diag(C))
    assert np.abs((C_mc - C) / np.outer(sd, sd)).max() < 0.15
    assert np.abs(err.mean(axis=0) / sd).max() < 0.15
    q = np.einsum("ki,kij,kj->k", err, np.linalg.inv(covs), err)
    lo, hi = chi2.ppf([0.025, 0.975], 2 * n_runs) / n_runs
    assert lo <= q.mean() <= hi
    assert 2 * P0r[0, 0] / C[0, 0] > 100  # P_rr + P_cc alone: var(d) ≥ 2 · 0.25 m²
    f = VslamEkf(cam, x0, P0r, bias_sigma, tau)
    f.clone_pose()
    rm0 = f.relative_motion()
    assert rm0.distance_m == 0 and rm0.dpsi_rad == 0
    np.testing.assert_allclose(rm0.cov, 0.0, atol=1e-15)


# --- 7. GPS bias ----------------------------------------------------------------------------------
def test_gps_bias_converges_on_a_stationary_robot_and_nis_averages_three() -> None:
    """A stationary robot sees 12 known points; GPS fixes at 5 Hz for 300 s carry a Gauss–Markov
    bias (the filter's σ, τ) and white noise, through a lever arm with roll and pitch. The bias
    estimate tracks the truth and the mean NIS lies in the χ²(3N)/N 95 % interval."""
    sc = make_scene(SceneConfig(board_grid=(3, 2)))
    k0 = 0
    truth = sc.poses[k0]
    roll, pitch = 0.03, -0.02
    idx = np.flatnonzero(sc.visible(k0))[:12]
    sb, tau, dt = np.array(BIAS_SIGMA), BIAS_TAU, 0.2
    R_gps = np.diag([1.0, 1.0, 1.5]) ** 2
    lever = np.array([0.1, 0.2, 1.5])
    rng = np.random.default_rng(3)
    P0r = np.diag([0.3, 0.3, 0.3, 0.03]) ** 2
    f = VslamEkf(sc.camera, truth + np.linalg.cholesky(P0r) @ rng.standard_normal(4), P0r,
                 sb, tau, model_noise_psd=(0.0, 0.0, 1e-6, 0.0), sigma_px=0.5)
    ids = [f.add_xyz(sc.landmarks[j], np.eye(3) * 1e-8) for j in idx]
    b = np.array([2.0, -1.5, 3.0])  # a plausible draw: (1.3, 1.0, 1.0) σ
    Rb = E.rotation_body(truth[3], roll, pitch)
    _, Rc, pc = E.camera_pose(truth, sc.camera, roll, pitch)
    nis, bias_err, bias_sd = [], [], []
    for _ in range(1500):
        f.predict(0.0, 0.0, dt, 1e-6, 1e-8, roll, pitch)
        phi = math.exp(-dt / tau)
        b = phi * b + sb * math.sqrt(1 - phi**2) * rng.standard_normal(3)
        uv = sc.camera.project((sc.landmarks[idx] - pc) @ Rc) + 0.5 * rng.standard_normal((12, 2))
        f.update_features(ids, uv, 0.5, iterations=3)  # the first one starts 0.3 m off
        z = truth[:3] + Rb @ lever + b + np.sqrt(np.diag(R_gps)) * rng.standard_normal(3)
        q, ok = f.update_gps(z, R_gps, lever, gate_prob=1.0)
        assert ok
        nis.append(q)
        bias_err.append(f.gps_bias - b)
        bias_sd.append(np.sqrt(np.diag(f.P_gps_bias)))
    lo, hi = chi2.ppf([0.025, 0.975], 3 * len(nis)) / len(nis)
    assert lo <= np.mean(nis) <= hi, (lo, np.mean(nis), hi)
    bias_err, bias_sd = np.array(bias_err), np.array(bias_sd)
    assert np.all(bias_sd[-1] < 0.3 * sb)  # the bias is observed (the pose is known from vision)
    assert np.all(np.abs(bias_err[-1]) < 3 * bias_sd[-1])
    late = slice(500, None)
    assert np.sqrt(np.mean(bias_err[late] ** 2, axis=0)).max() < 0.6
    z2 = np.mean(np.square(bias_err[late] / bias_sd[late]))
    assert 0.5 < z2 < 1.6  # normalised bias error about 1 (time-correlated, so a wide band)
    assert np.linalg.norm(f.pose[:2] - truth[:2]) < 0.05


# --- 8. updates: gating, symmetric positive definite P, the iterated update -----------------------
def test_gating_rejects_an_outlier_and_keeps_p_symmetric_positive_definite() -> None:
    sc = make_scene(SceneConfig())
    f = VslamEkf(sc.camera, sc.poses[0], np.diag([1e-4, 1e-4, 1e-4, 1e-6]), BIAS_SIGMA, BIAS_TAU)
    fe = OracleFrontend(sc, np.random.default_rng(0), sigma_px=0.5)
    fe.step(f, 0)
    for k in range(5):
        f.predict(sc.v[k], sc.omega[k], sc.dt, 1e-3, 1e-5)
        fe.step(f, k + 1)
    idx, uv = sc.observe(6)
    f.predict(sc.v[5], sc.omega[5], sc.dt, 1e-3, 1e-5)
    ids = [fe.ids[j][0] for j in idx.tolist()]
    uv_p, S, vis = f.predict_observations(ids, sigma_px=0.5)
    assert vis.all() and np.all(np.linalg.eigvalsh(S) > 0.25 - 1e-12)
    bad = uv.copy()
    bad[2] += [40.0, -30.0]
    nis, acc = f.update_features(ids, bad, 0.5)
    assert not acc[2] and acc[np.arange(len(ids)) != 2].all()
    d = bad[2] - uv_p[2]
    assert nis[2] == pytest.approx(d @ np.linalg.solve(S[2], d), rel=1e-9)
    P = f.P
    np.testing.assert_array_equal(P, P.T)
    # positive semidefinite to round-off: the clone and every inverse-depth anchor start as
    # copies of the pose / camera centre, exact null directions by construction ...
    assert np.linalg.eigvalsh(P).min() > -1e-12 * np.abs(P).max()
    # ... and positive definite once those copies are left out
    f.convert_linear(np.inf)
    P = f.P
    assert np.linalg.eigvalsh(P[np.ix_(np.r_[0:7, 11:f.size], np.r_[0:7, 11:f.size])]).min() > 0
    # a point behind the camera is neither visible nor accepted
    j = f.add_xyz(f.pose[:3] - [5.0, 0.0, 0.0], np.eye(3) * 0.01)
    _, _, vis = f.predict_observations([j])
    nis, acc = f.update_features([j], [[160.0, 120.0]])
    assert not vis[0] and not acc[0] and nis[0] == math.inf


def test_iterated_update_fixes_a_large_information_jump() -> None:
    """A landmark seen once (depth 10 ± 5 m, truth 20 m), then exactly from 6 m aside: one EKF
    update overshoots with a covariance far too small; three iterations land near the truth."""
    cam = _tilted_camera()
    r0 = np.array([0.0, 0.0, 0.0, 0.0])
    _, Rc, pc = E.camera_pose(r0, cam)
    point = pc + Rc @ np.array([2.0, 0.5, 20.0])
    uv0 = E.observe_xyz(r0, point, cam)[0][0]
    out = {}
    for it in (1, 3):
        f = VslamEkf(cam, r0, np.eye(4) * 1e-10, BIAS_SIGMA, BIAS_TAU)
        i = f.add_inverse_depth(uv0, 0.1, 0.05, 0.5)
        f.predict(0.0, 0.0, 1.0, 0.0, 0.0)
        r1 = r0 + [0.0, 6.0, 0.0, 0.0]
        f._x[:4] = r1  # the pose is known: move it by hand
        f.update_features([i], E.observe_xyz(r1, point, cam)[0], 0.5, iterations=it)
        e = f.landmark_xyz(i) - point
        out[it] = (np.linalg.norm(e), e @ np.linalg.solve(f.landmark_cov(i), e))
    assert out[3][0] < 0.2 * out[1][0]
    assert out[3][1] < chi2.ppf(0.99, 3) < out[1][1]


def test_a_2d_fix_updates_east_and_north_as_a_fix_with_an_unbounded_up_variance() -> None:
    """A 2-D fix (``axes=(0, 1)``) is the limit of a 3-D fix whose up variance grows without
    bound: the same state and covariance; its gate is χ²(2)."""
    lever = np.array([0.1, 0.2, 1.5])
    R = np.array([[1.0, 0.3, 0.0], [0.3, 2.0, 0.0], [0.0, 0.0, 1.0]])
    z = np.array([1.4, 1.7, 99.0])  # the up value must not matter
    two, _ = _filter_with_landmarks()
    far, _ = _filter_with_landmarks()
    q2, ok2 = two.update_gps(z, R, lever, gate_prob=1.0, axes=(0, 1))
    R_far = R.copy()
    R_far[2, 2] = 1e14
    q3, ok3 = far.update_gps(np.array([1.4, 1.7, 0.0]), R_far, lever, gate_prob=1.0)
    assert ok2 and ok3 and q2 == pytest.approx(q3, abs=1e-9)
    np.testing.assert_allclose(two.x, far.x, atol=1e-7)
    np.testing.assert_allclose(two.P, far.P, atol=1e-7)
    gated, _ = _filter_with_landmarks()
    nis, ok = gated.update_gps(z, R, lever, gate_prob=0.5, axes=(0, 1))
    assert ok == (nis <= chi2.ppf(0.5, 2))
