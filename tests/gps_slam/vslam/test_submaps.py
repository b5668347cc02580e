"""Local submaps: the base-frame chain (eq. 22-24) against direct integration, the key-instant
rule, the nearest base (eq. 25), freezing and fusing maps, and a loop closure (eq. 26) on the
synthetic loop that leaves one consistent map."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from formats.errors import PipelineError
from pipelines.gps_slam.vslam import submaps as SM
from pipelines.gps_slam.vslam.ekf import VslamEkf, motion_model, wrap_angle
from pipelines.gps_slam.vslam.submaps import SubmapManager
from pipelines.gps_slam.vslam.synthetic import OracleFrontend, SceneConfig, make_scene

BIAS_SIGMA, BIAS_TAU = (1.5, 1.5, 3.0), 100.0


def _integrate(r0: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    out = [np.asarray(r0, float)]
    for vk, wk in zip(v, w):
        out.append(motion_model(out[-1], vk, wk, dt)[0])
    return np.array(out)


# --- 1. the chain ---------------------------------------------------------------------------------
def test_chain_composes_to_the_pose_of_direct_integration() -> None:
    """Integrate 600 steps of (v, ω, dz) from a pose in G; cut at key instants; integrate each
    piece again from the identity (the relative motion T^i_{i−1} of eq. 24 measured in B_{i−1});
    T^k_0 = T^1_0 … T^k_{k−1} (eq. 23) then equals the direct pose of B_k in B_0, and
    T_G_B0 T^k_0 its pose in G."""
    rng = np.random.default_rng(4)
    n, dt = 600, 0.1
    v = 2.0 + 0.5 * np.sin(np.arange(n) * 0.02)
    w = 0.3 * np.sin(np.arange(n) * 0.011) + 0.05 * rng.standard_normal(n)
    dz = 0.01 * rng.standard_normal(n)  # the chain carries z too
    r0 = np.array([100.0, -40.0, 3.0, 2.8])

    def integrate(r, lo, hi):
        out = [np.asarray(r, float)]
        for k in range(lo, hi):
            nxt = motion_model(out[-1], v[k], w[k], dt)[0]
            nxt[2] += dz[k]
            out.append(nxt)
        return np.array(out)

    direct = integrate(r0, 0, n)
    keys = [0, 37, 120, 121, 300, 455, 600]
    rel = [SM.base_matrix(integrate(np.zeros(4), a, b)[-1]) for a, b in zip(keys, keys[1:])]
    chain = SM.compose_chain(rel)
    T0 = SM.base_matrix(direct[0])
    for k, Tk in zip(keys, chain):
        expect = np.linalg.inv(T0) @ SM.base_matrix(direct[k])
        np.testing.assert_allclose(Tk, expect, atol=1e-9)
        got = SM.base_from_matrix(T0 @ Tk)
        np.testing.assert_allclose(got[:3], direct[k, :3], atol=1e-9)
        assert abs(wrap_angle(got[3] - direct[k, 3])) < 1e-12
    # the same through the bases' own relative transforms (how the manager builds it)
    bases = direct[keys]
    b0 = SM.bases_in_b0(bases)
    np.testing.assert_allclose(b0[0], 0.0, atol=1e-15)
    for k, Tk in zip(range(len(keys)), chain):
        np.testing.assert_allclose(SM.base_matrix(b0[k]), Tk, atol=1e-9)
    back = SM.bases_in_g(b0, bases[0])
    np.testing.assert_allclose(back[:, :3], bases[:, :3], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(back[:, 3] - bases[:, 3]), 0.0, atol=1e-12)


def test_relative_transform_is_eq_24() -> None:
    a, b = np.array([3.0, 4.0, 1.0, 0.5]), np.array([5.0, 2.0, 1.5, -2.9])
    T = SM.relative_transform(a, b)
    c, s = math.cos(a[3]), math.sin(a[3])
    t = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) @ (b[:3] - a[:3])
    dpsi = wrap_angle(b[3] - a[3])
    expect = np.array([[math.cos(dpsi), -math.sin(dpsi), 0, t[0]],
                       [math.sin(dpsi), math.cos(dpsi), 0, t[1]], [0, 0, 1, t[2]], [0, 0, 0, 1]])
    np.testing.assert_allclose(T, expect, atol=1e-15)
    np.testing.assert_allclose(SM.base_matrix(a) @ T, SM.base_matrix(b), atol=1e-12)


def test_to_base_frame_rotates_points_and_covariance() -> None:
    base = np.array([1.0, 2.0, 0.5, math.pi / 2])
    pts = np.array([[1.0, 3.0, 0.5], [0.0, 2.0, 1.5]])
    cov = np.diag([1.0, 4.0, 9.0, 0.1, 0.2, 0.3])
    p_b, c_b = SM.to_base_frame(pts, cov, base)
    np.testing.assert_allclose(p_b, [[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(np.diag(c_b), [4.0, 1.0, 9.0, 0.2, 0.1, 0.3], atol=1e-12)


# --- 2. key instants and the nearest base ---------------------------------------------------------
@pytest.mark.parametrize(("n_k", "cut", "reason"), [
    (0, False, None), (20, True, None), (21, True, "scene_cut"), (21, False, None),
    (59, False, None), (60, False, "th_plus"), (60, True, "th_plus"), (75, False, "th_plus"),
])
def test_key_instant_rule(n_k: int, cut: bool, reason: str | None) -> None:
    assert SM.TH_PLUS == 60 and SM.TH_MINUS == 20
    assert SM.key_instant(n_k, cut) == reason


def test_nearest_base_is_eq_25() -> None:
    bases = np.array([[0, 0, 0, 0], [10, 0, 0, 1], [10, 10, 5, 2], [0, 10, 0, 3]], float)
    assert SM.nearest_base([9, 1, 0], bases) == 1
    assert SM.nearest_base([2, 9, 0], bases) == 3
    assert SM.nearest_base([9, 9, 0], bases) == 2
    with pytest.raises(PipelineError):
        SM.nearest_base([0, 0, 0], np.zeros((0, 4)))


# --- 3. the manager -------------------------------------------------------------------------------
def _short_drive(th_plus: int = 12):
    sc = make_scene(SceneConfig(board_grid=(2, 1), dt_s=0.2))
    f = VslamEkf(sc.camera, sc.poses[0], np.eye(4) * 1e-8, BIAS_SIGMA, BIAS_TAU,
                 model_noise_psd=(0.0, 0.0, 0.0, 0.0))
    fe = OracleFrontend(sc, np.random.default_rng(1), sigma_px=0.5)
    mgr = SubmapManager(th_plus=th_plus, th_minus=4)
    return sc, f, fe, mgr


def test_start_new_freezes_the_current_maps_landmarks_into_it() -> None:
    sc, f, fe, mgr = _short_drive()
    first = mgr.start_new(f, 0, "start")
    assert first.id == 0 and first.parent is None and first.reason == "start"
    with pytest.raises(PipelineError, match="first map"):
        mgr.start_new(f, 0, "start")
    with pytest.raises(PipelineError, match="reason"):
        mgr.start_new(f, 0, "bored")
    fe.step(f, 0)
    k = 0
    while mgr.key_instant(f) is None:
        f.predict(sc.v[k], sc.omega[k], sc.dt, 1e-3, 1e-5)
        k += 1
        fe.step(f, k)
    assert mgr.key_instant(f) == "th_plus" and mgr.feature_count(f) >= 12
    ids = list(f.ids)
    mean, cov = f.xyz_joint(ids, with_pose=False)
    b0 = np.arange(f.size)[f.base_slice(0)]
    joint_mean, joint_cov = f.xyz_joint(ids, lead=b0)  # [B_0, m_1 … m_K] in G
    pose, P_pose = f.pose, f.P_pose
    t_ns = int(k * sc.dt * 1e9)
    second = mgr.start_new(f, t_ns, "th_plus")
    assert f.ids == () and f.size == 11 + 4 * 2 and f.base_ids == (0, 1)  # the bases stay
    assert first.end_ns == t_ns and first.feature_count == len(ids)
    np.testing.assert_array_equal(first.landmark_ids, ids)
    np.testing.assert_allclose(first.landmarks.ravel(), mean)
    # stored in B_0's frame: the mean is to_base_frame's, the covariance that of m^B = B ⊖ m
    # over samples of the joint Gaussian of [B_0, m] (a Monte Carlo of the nonlinear map)
    local, _ = SM.to_base_frame(mean.reshape(-1, 3), cov, f.base(0))
    np.testing.assert_allclose(first.landmarks_local, local, atol=1e-9)
    rng = np.random.default_rng(3)
    draws = rng.multivariate_normal(joint_mean, joint_cov, size=4000, method="eigh")
    mc = np.array([SM.to_base_frame(d[4:].reshape(-1, 3), np.zeros((3 * len(ids),) * 2),
                                    d[:4])[0].ravel() for d in draws])
    C_mc, C = np.cov(mc.T), first.landmark_cov_local
    sd = np.sqrt(np.diag(C))
    np.testing.assert_allclose(np.sqrt(np.diag(C_mc)) / sd, 1.0, atol=0.08)
    assert np.max(np.abs(C_mc - C) / np.outer(sd, sd)) < 0.08  # correlations within MC error
    # the base's own error is not in the local map: it is smaller than the G marginal
    assert np.trace(C) < np.trace(cov)
    assert second.id == 1 and second.parent == 0 and second.start_ns == t_ns
    np.testing.assert_array_equal(second.base, pose)
    np.testing.assert_array_equal(second.base_cov, P_pose)
    np.testing.assert_array_equal(f.base(1), pose)
    assert mgr.owner(ids[0]) == 0 and mgr.feature_count(f) == 0
    # the chain of the manager: B_1 in B_0
    np.testing.assert_allclose(mgr.bases_in_b0()[1], SM.base_from_matrix(mgr.chain()[1]))


def test_fuse_reinserts_under_the_same_ids_and_release_freezes_them_back() -> None:
    sc, f, fe, mgr = _short_drive()
    mgr.start_new(f, 0, "start")
    fe.step(f, 0)
    for k in range(8):
        f.predict(sc.v[k], sc.omega[k], sc.dt, 1e-3, 1e-5)
        fe.step(f, k + 1)
    mgr.start_new(f, 8, "scene_cut")
    for k in range(8, 12):
        f.predict(sc.v[k], sc.omega[k], sc.dt, 1e-3, 1e-5)
        fe.step(f, k + 1)
    own = list(f.ids)
    old = mgr.submaps[0]
    with pytest.raises(PipelineError, match="cannot fuse"):
        mgr.fuse(f, 1, 12)
    n = f.size
    mgr.sync(f)
    rec = mgr.fuse(f, 0, 12)
    assert rec.current == 1 and rec.matched == 0 and rec.landmarks_matched == 0
    np.testing.assert_allclose(rec.correction, 0.0)
    assert mgr.loaded == {0} and f.ids == tuple(own) + tuple(old.landmark_ids)
    np.testing.assert_allclose(f.landmarks_xyz(old.landmark_ids), old.landmarks)
    # re-inserted through B_0 (eq. 26): taken back to B_0's frame, the joint covariance gives
    # the stored local map again, and the landmarks share the base's correlation with the robot
    b0 = np.arange(n)[f.base_slice(0)]
    K = len(old.landmark_ids)
    jm, jc = f.xyz_joint(old.landmark_ids, lead=b0)
    psi, p0 = jm[3], jm[:3]
    c, s_ = math.cos(psi), math.sin(psi)
    Rt = np.array([[c, s_, 0.0], [-s_, c, 0.0], [0.0, 0.0, 1.0]])
    E = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    J = np.zeros((3 * K, 4 + 3 * K))
    for k in range(K):
        m = jm[4 + 3 * k:7 + 3 * k]
        J[3 * k:3 * k + 3, :3], J[3 * k:3 * k + 3, 3] = -Rt, -Rt @ E @ (m - p0)
        J[3 * k:3 * k + 3, 4 + 3 * k:7 + 3 * k] = Rt
    np.testing.assert_allclose(J @ jc @ J.T, old.landmark_cov_local, atol=1e-12)
    P = f.P
    cross = P[n:, :4]
    J_B = np.c_[np.eye(3), E @ (jm[4:7] - p0)]  # ∂m/∂B_0 of the first landmark
    np.testing.assert_allclose(cross[:3], J_B @ P[b0, :4], atol=1e-12)
    assert mgr.feature_count(f) == len(own)  # the fused landmarks are not the current map's
    with pytest.raises(PipelineError, match="already fused"):
        mgr.fuse(f, 0, 12)
    # an update through the fused map, then release: map 0 gets its landmarks back, updated
    old_ids = list(old.landmark_ids)
    f.predict(sc.v[12], sc.omega[12], sc.dt, 1e-3, 1e-5)
    fe.step(f, 13)
    mean, cov = f.xyz_joint(old_ids, with_pose=False)
    mgr.release(f, 0)
    assert mgr.loaded == frozenset() and set(own) <= set(f.ids)
    assert not set(old_ids) & set(f.ids) and f.ids == tuple(mgr.current_ids(f))
    np.testing.assert_array_equal(old.landmark_ids, old_ids)
    np.testing.assert_allclose(old.landmarks.ravel(), mean)
    local, _ = SM.to_base_frame(mean.reshape(-1, 3), cov, f.base(0))
    np.testing.assert_allclose(old.landmarks_local, local, atol=1e-9)
    assert mgr.nearest(f.pose) in (0, 1) and mgr.nearest(f.pose, exclude={0, 1}) is None


# --- 4. loop closure ------------------------------------------------------------------------------
def _loop_run(seed: int, close: bool, start_sigma: tuple[float, ...] | None = None,
              max_bases: int = 10**9) -> dict:
    """1.2 laps of the loop with noisy inputs and pixels, local maps of Th⁺ = 20 features;
    with ``close``, the first map whose base is within 5 m and which was frozen more than 20 s
    ago is fused (eq. 25-26). ``start_sigma``: the start pose's std ``(x, y, z, ψ)``, the start
    drawn from it (else exact)."""
    sc = make_scene(SceneConfig(board_grid=(2, 1), dt_s=0.2, laps=1.2))
    sv, sw, spx = 0.1, 0.02, 0.5
    r_in, r_fe = np.random.default_rng([seed, 0]), np.random.default_rng([seed, 1])
    P0, r0 = np.eye(4) * 1e-8, sc.poses[0]
    if start_sigma is not None:
        P0 = np.diag(np.square(start_sigma))
        r0 = r0 + np.asarray(start_sigma) * np.random.default_rng([seed, 2]).standard_normal(4)
    f = VslamEkf(sc.camera, r0, P0, BIAS_SIGMA, BIAS_TAU,
                 model_noise_psd=(0.0, 0.0, 0.0, 0.0), sigma_px=spx)
    fe = OracleFrontend(sc, r_fe, sigma_px=spx, rho_sigma_rel=0.3, iterations=3)
    mgr = SubmapManager(th_plus=20, th_minus=6, max_bases=max_bases)
    mgr.start_new(f, 0, "start")
    fe.step(f, 0)
    errs, k_close, rec, most_bases = [], None, None, 1
    to_ns = lambda k: int(round(k * sc.dt * 1e9))  # noqa: E731
    for k in range(sc.n_steps - 1):
        f.predict(sc.v[k] + sv * r_in.standard_normal(), sc.omega[k] + sw * r_in.standard_normal(),
                  sc.dt, sv**2, sw**2)
        j = mgr.nearest(f.pose, exclude={mgr.current.id} | mgr.retired)
        old = j is not None and mgr.submaps[j].end_ns is not None \
            and to_ns(k + 1) - mgr.submaps[j].end_ns > 20e9
        if close and rec is None and old and \
                np.linalg.norm(mgr.submaps[j].base[:2] - f.pose[:2]) < 5.0:
            k_close, before = k + 1, f.pose

            def update(ids, k=k):
                return len(set(fe.step(f, k + 1)["updated"].tolist()) & set(ids.tolist()))

            rec = mgr.fuse(f, j, to_ns(k + 1), update=update)
            np.testing.assert_allclose(rec.correction[:2], (f.pose - before)[:2], atol=1e-12)
        else:
            fe.step(f, k + 1)
        reason = mgr.key_instant(f)
        if reason:
            mgr.start_new(f, to_ns(k + 1), reason)
            most_bases = max(most_bases, len(f.base_ids))
        e = f.pose - sc.poses[k + 1]
        e[3] = wrap_angle(e[3])
        errs.append(e)
    fused = [i for i in f.ids if mgr.owner(i) in mgr.loaded]
    mean, cov = f.xyz_joint(fused)
    err = mean - np.concatenate([sc.poses[-1], fe.truth(fused).ravel()])
    err[3] = wrap_angle(err[3])
    return {"errs": np.array(errs), "k_close": k_close, "rec": rec, "mgr": mgr,
            "nees": float(err @ np.linalg.solve(cov, err)), "dof": len(err),
            "P_pose": f.P_pose, "most_bases": most_bases, "ekf": f, "pose_nees": float(err[:4] @ np.linalg.solve(cov[:4, :4],
                                                                              err[:4]))}


def test_loop_closure_fuses_the_old_map_and_leaves_one_consistent_map() -> None:
    """Three seeds: after the robot comes back to the first local map and fuses it, its
    position error drops below what it was before the closure and below the error of the same
    run without closure; the NEES of [robot, the old map's landmarks] against the truth, pooled
    over the seeds, lies in its χ² 95 % interval."""
    nees = dof = 0.0
    for seed in range(3):
        run = _loop_run(seed, close=True)
        base = _loop_run(seed, close=False)
        rec, k = run["rec"], run["k_close"]
        assert rec is not None and rec.matched == 0 and rec.current >= 2
        assert rec.landmarks_matched >= 1
        assert run["mgr"].closures == [rec]
        assert len(run["mgr"].submaps) >= 3
        err_before = np.linalg.norm(run["errs"][k - 2, :2])
        err_end = np.linalg.norm(run["errs"][-1, :2])
        err_end_open = np.linalg.norm(base["errs"][-1, :2])
        assert err_end < err_before and err_end < err_end_open, (err_before, err_end,
                                                                  err_end_open)
        assert run["dof"] > 4 + 3 * 10
        nees += run["nees"]
        dof += run["dof"]
    lo, hi = chi2.ppf([0.025, 0.975], dof) / dof
    assert lo <= nees / dof <= hi, (lo, nees / dof, hi)


def test_loop_closure_does_not_learn_the_start_error_the_old_map_shares(monkeypatch) -> None:
    """Start 0.5 m off (drawn from the start covariance). The first map inherits that offset,
    and so does the robot, so closing the loop on it cannot make the robot's position more
    certain than the start was: the bases in the state carry that correlation into the update
    (eq. 26). Pooled over six seeds, the final pose's NEES lies in its χ² 95 % interval. As a
    control, the same closure through landmarks re-inserted without their base's
    cross-covariance "learns" the offset (σ 0.38 m; pooled NEES 9.5 on these seeds)."""
    start = (0.5, 0.5, 0.1, 1e-4)
    nees, n = 0.0, 6
    for seed in range(n):
        run = _loop_run(seed, close=True, start_sigma=start)
        assert run["rec"] is not None and run["rec"].landmarks_matched >= 1
        assert np.all(np.sqrt(np.diag(run["P_pose"]))[:2] >= 0.95 * 0.5)
        nees += run["pose_nees"]
    lo, hi = chi2.ppf([0.025, 0.975], 4 * n) / n
    assert lo <= nees / n <= hi, (lo, nees / n, hi)

    def without_cross(self, points_local, cov_local, base_id, ids=None):
        pts, C = self.stored_in_g(points_local, cov_local, base_id)
        return self.insert_landmarks(pts, C, ids=ids)

    monkeypatch.setattr(VslamEkf, "insert_landmarks_local", without_cross)
    run = _loop_run(0, close=True, start_sigma=start)
    assert np.all(np.sqrt(np.diag(run["P_pose"]))[:2] < 0.8 * 0.5)


def test_a_cap_on_the_bases_retires_the_most_redundant_maps_and_still_closes_the_loop() -> None:
    """``max_bases`` = 3: the EKF never holds more bases; the retired maps keep their landmarks
    for the outputs but cannot be fused; the loop still closes (on a map that kept its base) and
    corrects the robot."""
    run = _loop_run(0, close=True, max_bases=3)
    mgr, rec = run["mgr"], run["rec"]
    assert run["most_bases"] == 3 and len(mgr.retired) >= 1 and len(run["ekf"].base_ids) <= 3
    assert rec is not None and rec.matched not in mgr.retired and rec.landmarks_matched >= 1
    k = run["k_close"]
    assert np.linalg.norm(run["errs"][-1, :2]) < np.linalg.norm(run["errs"][k - 2, :2])
    old = mgr.submaps[min(mgr.retired)]
    assert len(old.landmark_ids) and old.landmarks.shape == (len(old.landmark_ids), 3)
    with pytest.raises(PipelineError, match="retired"):
        mgr.fuse(run["ekf"], min(mgr.retired), 0)
