"""Point-to-plane ICP against known transforms and against Open3D's implementation."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import open3d as o3d
import pytest

from pipelines import lie
from pipelines.icp.config import IcpConfig
from pipelines.icp.map import IcpMap
from pipelines.icp.registration import match_scan, register

SEED = 7


def _room_map(scenes: SimpleNamespace, rng: np.random.Generator) -> IcpMap:
    pts, nrm = scenes.sample(scenes.room_with_boxes(), 2500.0, rng)
    return IcpMap(pts, nrm)


def _pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) between two poses."""
    D = lie.pose_inv(T_a) @ T_b
    return float(np.linalg.norm(D[:3, 3])), float(np.rad2deg(np.linalg.norm(lie.so3_log(D[:3, :3]))))


T_WORLD_SENSOR = lie.pose(lie.so3_exp(np.array([0.1, -0.2, 0.7])), np.array([2.1, 1.9, 1.2]))
OFFSET = lie.pose(lie.so3_exp(np.array([0.02, -0.015, 0.03])), np.array([0.04, -0.03, 0.02]))


def test_recovers_known_transform_on_noise_free_data(scenes: SimpleNamespace) -> None:
    rng = np.random.default_rng(SEED)
    target = _room_map(scenes, rng)
    pts, nrm = scenes.sample(scenes.room_with_boxes(), 150.0, rng, margin_m=0.05)
    q, nq = scenes.to_frame(T_WORLD_SENSOR, pts, nrm)
    res = register(q, nq, target, T_WORLD_SENSOR @ OFFSET, IcpConfig.paper())
    dt, dr = _pose_error(res.T_target_source, T_WORLD_SENSOR)
    assert dt < 1e-6 and dr < 1e-5
    assert res.residual_rms_m < 1e-6
    # floor points touching a box face may meet the face first: the 45° rule drops those few
    assert res.n_kept + res.n_rejected_normal == q.shape[0] and res.n_kept > 0.99 * q.shape[0]
    assert res.iterations == 25 and not res.converged
    assert res.eigenvalues.shape == (6,) and res.eigenvalues[0] > 0


def test_convergence_stop_gives_the_same_answer_in_fewer_iterations(scenes: SimpleNamespace) -> None:
    rng = np.random.default_rng(SEED)
    target = _room_map(scenes, rng)
    pts, nrm = scenes.sample(scenes.room_with_boxes(), 150.0, rng, margin_m=0.05)
    pts = pts + rng.normal(scale=0.005, size=pts.shape)
    q, nq = scenes.to_frame(T_WORLD_SENSOR, pts, nrm)
    fixed = register(q, nq, target, T_WORLD_SENSOR @ OFFSET, IcpConfig.paper())
    early = register(q, nq, target, T_WORLD_SENSOR @ OFFSET, IcpConfig())
    assert early.converged and early.iterations < 25
    dt, dr = _pose_error(fixed.T_target_source, early.T_target_source)
    assert dt < 1e-5 and dr < 1e-4


def test_matches_open3d_point_to_plane(scenes: SimpleNamespace) -> None:
    rng = np.random.default_rng(SEED)
    tgt_pts, tgt_nrm = scenes.sample(scenes.room_with_boxes(), 2500.0, rng)
    tgt_pts = tgt_pts + rng.normal(scale=0.003, size=tgt_pts.shape)
    src, src_n = scenes.sample(scenes.room_with_boxes(), 200.0, rng, margin_m=0.05)
    src = src + rng.normal(scale=0.005, size=src.shape)
    q, nq = scenes.to_frame(T_WORLD_SENSOR, src, src_n)
    T0 = T_WORLD_SENSOR @ OFFSET
    cfg = IcpConfig().replace(max_iterations=60, stop_rotation_rad=1e-9, stop_translation_m=1e-9)
    ours = register(q, nq, IcpMap(tgt_pts, tgt_nrm), T0, cfg)

    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt_pts))
    target.normals = o3d.utility.Vector3dVector(tgt_nrm)
    ref = o3d.pipelines.registration.registration_icp(
        source, target, cfg.reject_distance_m, T0,
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(
            relative_fitness=1e-12, relative_rmse=1e-12, max_iteration=60),
    )
    dt, dr = _pose_error(ours.T_target_source, np.asarray(ref.transformation))
    assert dt < 1e-3 and dr < 0.05
    # and both are close to the truth, so the comparison is not between two wrong answers
    assert _pose_error(ours.T_target_source, T_WORLD_SENSOR)[0] < 5e-3


def test_rejection_rules_count_far_and_misoriented_pairs(scenes: SimpleNamespace) -> None:
    rng = np.random.default_rng(SEED)
    target = _room_map(scenes, rng)
    pts, nrm = scenes.sample(scenes.room_with_boxes(), 100.0, rng, margin_m=0.05)
    q0, nq0 = scenes.to_frame(T_WORLD_SENSOR, pts, nrm)
    base = register(q0, nq0, target, T_WORLD_SENSOR, IcpConfig.paper())
    far = np.array([[2.0, 2.0, 1.5]]) + rng.uniform(-0.2, 0.2, size=(40, 3))  # > 0.25 m from all
    floor = np.column_stack([rng.uniform(1.5, 2.5, 30), rng.uniform(1.5, 2.5, 30), np.full(30, 0.01)])
    tilted = np.tile([[np.sin(np.deg2rad(60)), 0.0, np.cos(np.deg2rad(60))]], (30, 1))  # 60° off
    pts_all = np.vstack([pts, far, floor])
    nrm_all = np.vstack([nrm, np.tile([[0, 0, 1.0]], (40, 1)), tilted])
    q, nq = scenes.to_frame(T_WORLD_SENSOR, pts_all, nrm_all)
    res = register(q, nq, target, T_WORLD_SENSOR, IcpConfig.paper())
    assert res.n_rejected_distance - base.n_rejected_distance == 40
    assert res.n_rejected_normal - base.n_rejected_normal == 30
    assert res.n_kept == base.n_kept


def test_match_scan_maps_sensor_pose_to_body_pose_through_extrinsic(scenes: SimpleNamespace) -> None:
    rng = np.random.default_rng(SEED)
    target = _room_map(scenes, rng)
    T_body_sensor = lie.pose(lie.so3_exp(np.array([-np.pi / 2, 0, -np.pi / 2])), np.array([0.1, 0.0, 0.3]))
    T_world_body = T_WORLD_SENSOR @ lie.pose_inv(T_body_sensor)
    pts, nrm = scenes.sample(scenes.room_with_boxes(), 150.0, rng, margin_m=0.05)
    q, nq = scenes.to_frame(T_WORLD_SENSOR, pts, nrm)
    meas = match_scan(q, nq, target, T_world_body @ OFFSET, T_body_sensor, IcpConfig.paper())
    assert meas.usable
    np.testing.assert_allclose(meas.R_y, T_world_body[:3, :3], atol=1e-6)
    np.testing.assert_allclose(meas.p_y, T_world_body[:3, 3], atol=1e-6)
    Ad = lie.se3_adjoint(T_body_sensor)
    np.testing.assert_allclose(meas.noise.cov, Ad @ meas.noise_sensor.cov @ Ad.T, atol=1e-15)
    np.testing.assert_allclose(meas.noise.info @ meas.noise.cov, np.eye(6), atol=1e-6)


@pytest.mark.parametrize("n_source", [0, 3])
def test_too_few_points_is_reported_not_crashed(scenes: SimpleNamespace, n_source: int) -> None:
    rng = np.random.default_rng(SEED)
    target = _room_map(scenes, rng)
    q = rng.uniform(size=(n_source, 3))
    res = register(q, np.tile([[0, 0, 1.0]], (n_source, 1)), target, T_WORLD_SENSOR, IcpConfig())
    assert res.n_kept < 6 and np.isnan(res.residual_rms_m)
    np.testing.assert_array_equal(res.T_target_source, T_WORLD_SENSOR)


@pytest.mark.parametrize("k", [2, 3])
def test_reused_correspondences_equal_a_fresh_query_every_step(k: int) -> None:
    from scipy.spatial import cKDTree

    from pipelines.icp.registration import _NearestMapPoints

    rng = np.random.default_rng(5)
    pts = rng.uniform(-1.0, 1.0, size=(4000, 3)) * np.array([1.0, 1.0, 0.05])  # a thick slab
    m = IcpMap(pts, np.tile([0.0, 0.0, 1.0], (4000, 1)))
    bound = 0.08
    fresh = cKDTree(pts)
    x = rng.uniform(-1.1, 1.1, size=(3000, 3)) * np.array([1.0, 1.0, 0.1])  # some beyond the bound
    nearest = _NearestMapPoints(m, bound, 1, k=k)
    for step in [0.0, 1e-4, 1e-3, 3e-3, 1e-2, 0.05, 1e-4, 0.2, 0.0]:  # small and large moves
        x = x + rng.normal(scale=step, size=x.shape)
        idx, found = nearest.query(x)
        d, want = fresh.query(x, k=1, distance_upper_bound=bound)
        np.testing.assert_array_equal(found, np.isfinite(d))
        np.testing.assert_array_equal(idx[found], want[np.isfinite(d)])
        if 0.0 < step < 1e-3:  # small moves: most points kept their candidates (no new query)
            assert np.any(nearest.at != x, axis=1).mean() > 0.3
    assert 0.0 < np.isfinite(d).mean() < 1.0  # both kinds of point were exercised
