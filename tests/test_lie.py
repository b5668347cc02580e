"""SO(3)/SE(3) helpers against scipy's Rotation and closed-form identities."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from pipelines import lie

RNG_SEED = 20150301


def _rotvecs(rng: np.random.Generator) -> list[np.ndarray]:
    """Generic, tiny (small-angle branch) and near-π rotation vectors."""
    out = [rng.normal(size=3) for _ in range(20)]
    out += [rng.normal(size=3) * 1e-9 for _ in range(5)]
    for _ in range(5):
        axis = rng.normal(size=3)
        out.append(axis / np.linalg.norm(axis) * (np.pi - 1e-7))
    out.append(np.zeros(3))
    return out


def test_hat_vee_cross_product() -> None:
    rng = np.random.default_rng(RNG_SEED)
    x, y = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(lie.hat(x) @ y, np.cross(x, y), atol=1e-15)
    np.testing.assert_allclose(lie.vee(lie.hat(x)), x, atol=1e-15)


def test_so3_exp_matches_scipy_and_expm() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for phi in _rotvecs(rng):
        R = lie.so3_exp(phi)
        np.testing.assert_allclose(R, Rotation.from_rotvec(phi).as_matrix(), atol=1e-12)
        np.testing.assert_allclose(R, expm(lie.hat(phi)), atol=1e-12)


def test_so3_log_inverts_exp_including_small_and_near_pi() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for phi in _rotvecs(rng):
        R = lie.so3_exp(phi)
        got = lie.so3_log(R)
        ref = Rotation.from_matrix(R).as_rotvec()
        # near π the vector and its antipode are the same rotation: compare rotations there
        np.testing.assert_allclose(lie.so3_exp(got), R, atol=1e-12)
        if np.linalg.norm(phi) < np.pi - 1e-3:  # generic rotation vectors are all |phi| < π here
            np.testing.assert_allclose(got, ref, atol=1e-12)
            np.testing.assert_allclose(got, phi, atol=1e-9)


def test_small_angle_relative_accuracy() -> None:
    phi = np.array([3e-9, -1e-9, 2e-9])
    np.testing.assert_allclose(lie.so3_log(lie.so3_exp(phi)), phi, rtol=1e-9, atol=0)


def test_quaternion_round_trip_matches_scipy_xyzw() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for phi in _rotvecs(rng):
        rot = Rotation.from_rotvec(phi)
        q_ref = rot.as_quat()  # scipy is xyzw
        q_ref = -q_ref if q_ref[3] < 0 else q_ref
        np.testing.assert_allclose(lie.quat_to_matrix(q_ref), rot.as_matrix(), atol=1e-12)
        q = lie.matrix_to_quat(rot.as_matrix())
        assert np.isclose(abs(np.dot(q, q_ref)), 1.0, atol=1e-12)


def test_quat_rejects_zero() -> None:
    with pytest.raises(ValueError, match="non-zero"):
        lie.quat_to_matrix(np.zeros(4))


def test_se3_exp_log_and_adjoint() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(20):
        xi = rng.normal(size=6)
        T = lie.se3_exp(xi)
        twist = np.zeros((4, 4))
        twist[:3, :3] = lie.hat(xi[:3])
        twist[:3, 3] = xi[3:]
        np.testing.assert_allclose(T, expm(twist), atol=1e-12)
        if np.linalg.norm(xi[:3]) < np.pi:
            np.testing.assert_allclose(lie.se3_log(T), xi, atol=1e-10)
        # T exp(eta) T⁻¹ == exp(Ad_T eta)
        eta = rng.normal(size=6) * 0.3
        lhs = T @ lie.se3_exp(eta) @ lie.pose_inv(T)
        np.testing.assert_allclose(lhs, lie.se3_exp(lie.se3_adjoint(T) @ eta), atol=1e-12)
        # Ad_{exp(xi)} == expm(ad_xi)
        np.testing.assert_allclose(lie.se3_adjoint(T), expm(lie.se3_ad(xi)), atol=1e-10)


def test_right_jacobian_first_order() -> None:
    rng = np.random.default_rng(RNG_SEED)
    phi, d = rng.normal(size=3), rng.normal(size=3) * 1e-6
    lhs = lie.so3_exp(phi + d)
    rhs = lie.so3_exp(phi) @ lie.so3_exp(lie.so3_right_jacobian(phi) @ d)
    assert np.max(np.abs(lhs - rhs)) < 1e-11


def test_pose_error_body_inverts_perturbation() -> None:
    rng = np.random.default_rng(RNG_SEED)
    R_hat, p_hat = lie.so3_exp(rng.normal(size=3)), rng.normal(size=3)
    xi = rng.normal(size=6) * 0.1
    R = R_hat @ lie.so3_exp(xi[:3])
    p = p_hat + R_hat @ xi[3:]
    np.testing.assert_allclose(lie.pose_error_body(R_hat, p_hat, R, p), xi, atol=1e-12)


def test_angle_from_z_against_the_dot_product() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for v in rng.normal(size=(20, 3)):
        ref = np.degrees(np.arccos(v[2] / np.linalg.norm(v)))
        assert lie.angle_from_z_deg(v) == pytest.approx(ref, abs=1e-9)
    assert lie.angle_from_z_deg(np.array([0.0, 0.0, 9.81])) == 0.0
    assert lie.angle_from_z_deg(np.array([0.0, 0.0, -1.0])) == 180.0
