"""Closed-form cases: known offsets, rotations, time shifts, scale errors, NEES."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from formats.errors import DataError, UsageError
from formats.records import Trajectory
from pipelines.evaluation import EvalConfig, evaluate
from pipelines.evaluation.alignment import fit_alignment
from pipelines.evaluation.association import associate, estimate_time_offset, interpolate_poses
from pipelines.evaluation.metrics import completeness, kitti_drift, nees, rpe_pairs, se3_log
from tests.evaluation.conftest import make_traj, perturb, transform


def test_constant_offset_is_the_ape(gt_traj: Trajectory) -> None:
    est = replace(gt_traj, xyz=gt_traj.xyz + [0.3, -0.4, 0.0])
    m = evaluate(est, gt_traj, EvalConfig(align="none")).metrics()
    for s in ("rmse", "mean", "median", "min", "max"):
        assert m[f"ape_trans_{s}"] == pytest.approx(0.5, abs=1e-12)
    assert m["ape_trans_std"] == pytest.approx(0.0, abs=1e-12)
    assert m["rms_x_m"] == pytest.approx(0.3, abs=1e-12)
    assert m["final_y_m"] == pytest.approx(-0.4, abs=1e-12)
    assert m["rpe_trans_max"] == pytest.approx(0.0, abs=1e-12)
    # origin, se3: the offset is explained away
    for align in ("origin", "se3", "yaw", "se2"):
        assert evaluate(est, gt_traj, EvalConfig(align=align)).metrics()["ape_trans_max"] < 1e-9


def test_known_rotation_recovered(gt_traj: Trajectory) -> None:
    rot = Rotation.from_euler("zyx", [30.0, 5.0, -3.0], degrees=True)
    est = transform(gt_traj, rot.inv(), np.array([0.5, 1.0, -0.2]))
    res = evaluate(est, gt_traj, EvalConfig(align="se3"))
    np.testing.assert_allclose(res.alignment.R_gt_est, rot.as_matrix(), atol=1e-12)
    assert res.metrics()["ape_rot_max"] < 1e-6
    raw = evaluate(est, gt_traj, EvalConfig(align="none")).metrics()
    assert raw["ape_rot_min"] == pytest.approx(rot.magnitude() * 180 / np.pi, abs=1e-9)


def test_sim3_recovers_scale(gt_traj: Trajectory) -> None:
    est = transform(gt_traj, Rotation.from_euler("z", 0.4), np.array([2.0, 0.0, 1.0]), scale=0.8)
    res = evaluate(est, gt_traj, EvalConfig(align="sim3"))
    assert res.alignment.scale == pytest.approx(1 / 0.8, rel=1e-12)
    assert res.metrics()["ape_trans_max"] < 1e-9


@pytest.mark.parametrize("kind", ["yaw", "se2"])
def test_planar_alignment_recovers_known_transform(kind: str) -> None:
    gt = perturb(make_traj(), seed=4, sigma_m=0.0, sigma_rad=0.0)
    psi, t = 1.1, np.array([3.0, -2.0, 0.7 if kind == "yaw" else 0.0])
    rot = Rotation.from_euler("z", psi)
    est = transform(gt, rot.inv(), -rot.inv().apply(t))  # est = T^-1 gt
    al = fit_alignment(est, gt, kind)
    np.testing.assert_allclose(al.R_gt_est, rot.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(al.t_gt_est, t, atol=1e-12)
    # a tilt is not absorbed by a planar alignment (Rz(a) Rx(0.05) is at least 0.05 rad)
    tilted = transform(gt, Rotation.from_euler("x", 0.05), np.zeros(3))
    m = evaluate(tilted, gt, EvalConfig(align=kind)).metrics()
    assert m["ape_rot_min"] >= np.degrees(0.05) - 1e-9
    assert evaluate(tilted, gt, EvalConfig(align="se3")).metrics()["ape_rot_max"] < 1e-9


def test_se2_keeps_height_offset(gt_traj: Trajectory) -> None:
    est = replace(gt_traj, xyz=gt_traj.xyz + [1.0, 2.0, 0.25])
    assert evaluate(est, gt_traj, EvalConfig(align="se2")).metrics()["ape_trans_rmse"] == \
        pytest.approx(0.25, abs=1e-12)
    assert evaluate(est, gt_traj, EvalConfig(align="yaw")).metrics()["ape_trans_rmse"] < 1e-12


def test_align_first_n_uses_only_those_poses(gt_traj: Trajectory) -> None:
    xyz = gt_traj.xyz.copy()
    xyz[100:] += [0.0, 0.0, 1.0]  # a jump after pose 100
    est = replace(gt_traj, xyz=xyz)
    res = evaluate(est, gt_traj, EvalConfig(align="se3", align_first=50))
    assert res.alignment.label == "se3[first 50]"
    np.testing.assert_allclose(res.ape_trans_m[:100], 0.0, atol=1e-9)
    np.testing.assert_allclose(res.ape_trans_m[100:], 1.0, atol=1e-9)


@pytest.mark.parametrize("shift_s", [0.137, -0.42])
def test_time_shift_recovered(shift_s: float) -> None:
    gt = make_traj(n=2000, rate_hz=120.0)
    t_est = gt.t_ns[0] + 2_000_000_000 + np.arange(300) * 33_333_333
    xyz, quat = interpolate_poses(gt.t_ns, gt.xyz, gt.quat_xyzw, t_est)
    est = Trajectory(t_ns=t_est, xyz=xyz, quat_xyzw=quat)
    # another frame, and a clock running behind: gt time = est time + shift
    est = transform(est, Rotation.from_euler("z", 2.0), np.array([5.0, 1.0, 0.0]))
    est = replace(est, t_ns=est.t_ns - int(round(shift_s * 1e9)))
    off = estimate_time_offset(est, gt)
    assert off / 1e9 == pytest.approx(shift_s, abs=1e-3)
    res = evaluate(est, gt, EvalConfig(align="se3", estimate_offset=True, max_dt_s=0.01))
    assert res.metrics()["ape_trans_rmse"] < 1e-3


def test_time_offset_across_clocks() -> None:
    """Ground truth stamped from 0 (a mocap take) and an estimate in epoch time."""
    gt = make_traj(n=1200, rate_hz=120.0, t0_ns=0)
    est = make_traj(n=200, rate_hz=20.0, t0_ns=0)
    est = replace(est, t_ns=est.t_ns[:150] + 1_700_000_000_000_000_000 - 2_000_000_000,
                  xyz=est.xyz[:150], quat_xyzw=est.quat_xyzw[:150])
    off = estimate_time_offset(est, gt)
    assert (off + 1_700_000_000_000_000_000 - 2_000_000_000) / 1e9 == pytest.approx(0, abs=1e-3)


def test_interpolation_is_linear_and_slerp() -> None:
    t = np.array([0, 1_000_000_000], dtype=np.int64)
    xyz = np.array([[0.0, 0.0, 0.0], [2.0, 4.0, -2.0]])
    q = Rotation.from_euler("z", [[0.0], [1.0]]).as_quat()
    pos, quat = interpolate_poses(t, xyz, q, np.array([250_000_000]))
    np.testing.assert_allclose(pos, [[0.5, 1.0, -0.5]], atol=1e-15)
    assert Rotation.from_quat(quat).as_euler("zyx")[0, 0] == pytest.approx(0.25, abs=1e-12)


def test_association_does_not_bridge_gaps(gt_traj: Trajectory) -> None:
    keep = np.r_[0:100, 150:400]  # 1 s of lost tracking
    gt = Trajectory(t_ns=gt_traj.t_ns[keep], xyz=gt_traj.xyz[keep],
                    quat_xyzw=gt_traj.quat_xyzw[keep])
    a = associate(gt_traj, gt, max_dt_s=0.05)
    assert len(a.est) == 350
    assert completeness(a.t_ns, gt, gap_s=0.2) == pytest.approx(
        (gt.t_ns[99] - gt.t_ns[0] + gt.t_ns[-1] - gt.t_ns[100]) / (gt.t_ns[-1] - gt.t_ns[0]))


def test_no_overlap_is_a_data_error(gt_traj: Trajectory) -> None:
    est = replace(gt_traj, t_ns=gt_traj.t_ns + 100 * 10**9)
    with pytest.raises(DataError, match="0 poses associated"):
        evaluate(est, gt_traj, EvalConfig())


def test_completeness_half_span(gt_traj: Trajectory) -> None:
    half = Trajectory(t_ns=gt_traj.t_ns[:200], xyz=gt_traj.xyz[:200],
                      quat_xyzw=gt_traj.quat_xyzw[:200])
    m = evaluate(half, gt_traj, EvalConfig()).metrics()
    assert m["completeness"] == pytest.approx(199 / 399, abs=1e-12)


def test_kitti_drift_of_a_known_scale_error() -> None:
    n, step = 2200, np.sqrt(2.0) / 3.0  # irrational spacing: no ties at segment ends
    dist = step * np.arange(n)
    heading = np.array([1.0, 0.1, 0.0]) / np.sqrt(1.01)
    gt = Trajectory(t_ns=np.arange(n, dtype=np.int64) * 10**8, xyz=dist[:, None] * heading,
                    quat_xyzw=np.tile(Rotation.from_euler("z", np.arctan(0.1)).as_quat(), (n, 1)))
    est = replace(gt, xyz=gt.xyz * 1.03)
    d = kitti_drift(est, gt)
    # each segment ends at the first pose beyond its length: error 3 % of the true span
    expect = []
    for length in range(100, 900, 100):
        for a in range(0, n, 10):
            b = int(np.ceil((dist[a] + length) / step))
            if b < n:
                expect.append(0.03 * (dist[b] - dist[a]) / length)
    assert d["segments"] == len(expect)
    assert d["trans_pct"] == pytest.approx(100 * np.mean(expect), rel=1e-9)
    assert d["trans_pct"] == pytest.approx(3.0, rel=1e-2)
    assert d["rot_deg_per_m"] == pytest.approx(0.0, abs=1e-12)
    short = Trajectory(t_ns=gt.t_ns[:150], xyz=gt.xyz[:150], quat_xyzw=gt.quat_xyzw[:150])
    assert kitti_drift(short, short)["trans_pct"] is None


def test_rpe_pairs_in_seconds_and_metres(gt_traj: Trajectory) -> None:
    p = rpe_pairs(gt_traj, 1.0, "s")  # 50 Hz
    assert p[:3].tolist() == [[0, 50], [50, 100], [100, 150]]
    step = np.linalg.norm(np.diff(gt_traj.xyz, axis=0), axis=1)
    pm = rpe_pairs(gt_traj, 1.0, "m")
    for i, j in pm:
        assert step[i:j].sum() >= 1.0 > step[i:j - 1].sum()
    with pytest.raises(UsageError):
        rpe_pairs(gt_traj, 1.0, "furlongs")


def test_se3_log_inverts_exp() -> None:
    from pipelines.lie import se3_exp

    rng = np.random.default_rng(5)
    xi = rng.normal(0, 0.8, (20, 6))
    T = np.stack([se3_exp(x) for x in xi])
    got = se3_log(Rotation.from_matrix(T[:, :3, :3]), T[:, :3, 3])
    np.testing.assert_allclose(got, xi, atol=1e-10)


def _filter_run(seed: int, n: int = 3000) -> tuple[Trajectory, Trajectory]:
    """A 'filter' whose errors are drawn from its own covariances (body frame, decoupled)."""
    rng = np.random.default_rng(seed)
    gt = make_traj(n=n, rate_hz=100.0)
    A = rng.normal(0.0, 1.0, (n, 6, 6)) * np.array([0.01] * 3 + [0.03] * 3)[None, :, None]
    P = A @ np.swapaxes(A, 1, 2) + np.eye(6) * 1e-6
    xi = np.einsum("nij,nj->ni", np.linalg.cholesky(P), rng.normal(size=(n, 6)))
    # gt = est (+) xi  =>  est = gt with R_est = R_gt exp(-phi), p_est = p_gt - R_est rho
    r_est = Rotation.from_quat(gt.quat_xyzw) * Rotation.from_rotvec(xi[:, :3]).inv()
    p_est = gt.xyz - r_est.apply(xi[:, 3:])
    est = Trajectory(t_ns=gt.t_ns, xyz=p_est, quat_xyzw=r_est.as_quat(), cov=P)
    return est, gt


def test_nees_of_a_consistent_filter_lands_in_the_interval() -> None:
    est, gt = _filter_run(seed=6)
    r = nees(est, gt)
    lo, hi = r["interval"]
    n = len(est)
    assert (lo, hi) == pytest.approx((chi2.ppf(0.025, 6 * n) / n, chi2.ppf(0.975, 6 * n) / n))
    assert lo <= r["anees"] <= hi
    assert r["consistent"]
    # 3-sigma per component: 99.73 %, all six at once: 0.9973^6 ≈ 0.984
    assert r["inside_3sigma"] == pytest.approx(0.9973**6, abs=0.01)
    over = nees(replace(est, cov=est.cov * 4.0), gt)
    assert over["anees"] < over["interval"][0]
    assert not over["consistent"]


def test_nees_reorders_state_names() -> None:
    est, gt = _filter_run(seed=7, n=500)
    perm = [3, 4, 5, 0, 1, 2]  # ROS order x y z rx ry rz
    ros = replace(est, cov=est.cov[:, perm][:, :, perm], cov_order=("x", "y", "z", "rx", "ry", "rz"))
    np.testing.assert_allclose(nees(ros, gt)["nees"], nees(est, gt)["nees"], rtol=1e-9)


def test_nees_rank_deficient_covariance_uses_its_range() -> None:
    est, gt = _filter_run(seed=8, n=500)
    P = est.cov.copy()
    P[:, 4, :] = 0.0
    P[:, :, 4] = 0.0  # y unobservable
    r = nees(replace(est, cov=P), gt)
    assert r["mean_dof"] == 5.0
    assert np.isfinite(r["anees"])


def test_effective_sample_size_of_independent_and_ar1_series() -> None:
    from pipelines.evaluation.metrics import effective_sample_size

    rng = np.random.default_rng(9)
    n = 20000
    iid = rng.chisquare(6, n)
    assert 0.9 * n < effective_sample_size(iid) <= n
    # x_t AR(1) with coefficient phi, unit variance: corr(x_t², x_t+k²) = phi^2k, so
    # tau = (1 + phi²) / (1 - phi²) and N_eff = N / tau
    phi = 0.9
    x = np.empty(n)
    x[0] = rng.normal()
    e = rng.normal(scale=np.sqrt(1 - phi**2), size=n)
    for t in range(1, n):
        x[t] = phi * x[t - 1] + e[t]
    tau = (1 + phi**2) / (1 - phi**2)
    assert effective_sample_size(x**2) == pytest.approx(n / tau, rel=0.2)
    assert effective_sample_size(np.ones(10)) == 10.0  # no variation: nothing to correct


def test_correlated_nees_interval_is_wider_and_equal_for_independent_poses() -> None:
    est, gt = _filter_run(seed=6)
    r = nees(est, gt)
    lo, hi = r["interval"]
    lo_c, hi_c = r["interval_corr"]
    assert 0.9 * len(est) < r["n_eff"] <= len(est)  # independent errors: about N
    assert lo_c <= lo and hi <= hi_c  # never narrower
    assert (lo_c, hi_c) == pytest.approx((lo, hi), rel=0.01)
    assert r["consistent_corr"] == (lo_c <= r["anees"] <= hi_c)
