"""The two views behind a new landmark's epipolar depth (eq. 19): their relative pose comes from
the chain of predicted motions, each view at its own roll and pitch, not from the difference of
two filtered poses (which holds every correction the updates made in between)."""

from __future__ import annotations

import numpy as np

from pipelines.gps_slam.vslam.config import VslamConfig
from pipelines.gps_slam.vslam.ekf import camera_pose
from pipelines.gps_slam.vslam.slam import Motion, VisualSlam
from pipelines.gps_slam.vslam.synthetic import SceneConfig, make_scene


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _slam() -> VisualSlam:
    sc = make_scene(SceneConfig(laps=0.1))
    vs = VisualSlam(VslamConfig(), sc.camera, np.array([1.5, 1.5, 3.0]), 100.0)
    vs.start(0, np.array([1.0, 2.0, 0.0, 0.3]), np.eye(4) * 1e-4, np.zeros(3),
             np.eye(3) * 2.0)
    return vs


def test_the_views_chain_the_predicted_motions_only() -> None:
    vs = _slam()
    a = (_rot(1, 0.02) @ _rot(0, -0.01), np.array([0.05, -0.01, -0.5]))
    b = (_rot(1, -0.03), np.array([0.02, 0.0, -0.6]))
    vs._chain_camera(0, None)
    vs._chain_camera(1, a)
    vs.ekf._x[:2] += 0.4  # an update between the views moves the filter, not the camera chain
    vs._chain_camera(2, b)
    (R1, p1), (R3, p3) = vs._cams[0], vs._cams[2]
    R31, t31 = R3.T @ R1, R3.T @ (p1 - p3)
    np.testing.assert_allclose(R31, b[0] @ a[0], atol=1e-12)  # X_3 = R_b (R_a X_1 + t_a) + t_b
    np.testing.assert_allclose(t31, b[0] @ a[1] + b[1], atol=1e-12)
    vs._chain_camera(3, None)  # a gap: a new chain, the old views are gone
    assert list(vs._cams) == [3]


def test_the_motion_prior_takes_each_view_at_its_own_attitude() -> None:
    vs = _slam()
    pose1 = vs.pose.copy()
    vs.predict(100_000_000, Motion(0.25, 1e-4, 0.01, 1e-6, roll=0.0, pitch=0.0))
    vs._prev_pose, vs._prev_attitude = pose1, (0.02, -0.015)  # the first view swayed
    R21, t21 = vs._motion_prior()
    _, Rc1, pc1 = camera_pose(pose1, vs.camera, 0.02, -0.015)
    _, Rc2, pc2 = camera_pose(vs.pose, vs.camera, 0.0, 0.0)
    np.testing.assert_allclose(R21, Rc2.T @ Rc1, atol=1e-12)
    np.testing.assert_allclose(t21, Rc2.T @ (pc1 - pc2), atol=1e-12)
    # the sway is in the relative rotation: about 1.4° here, the parallax of a board 40 m away
    angle = np.degrees(np.arccos((np.trace(R21) - 1) / 2))
    assert angle > 1.0
