"""SO(3) and SE(3) helpers used by every estimator.

Conventions:
- ``S(x)`` (:func:`hat`) is the 3x3 skew matrix with ``S(x) y = x × y``; :func:`vee` inverts it.
- Tangent vectors of SE(3) are ordered ``(rotation, translation)``, i.e. ``xi = (phi, rho)``,
  matching the filters' state order ``(ζ_R, ζ_p)``.
- Quaternions are ``quat_xyzw`` (ROS order).
- A pose is either a 4x4 matrix ``T_a_b`` (maps points from frame b to frame a) or a pair
  ``(R, p)``.

All functions take and return float64 numpy arrays and work on single elements; the few batched
helpers say so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# Below this angle (rad) the closed forms lose digits to cancellation; the truncated series used
# instead are exact to double precision there (next term O(θ³) < 1e-18).
_SMALL_ANGLE_RAD = 1e-6


def hat(x: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix S(x), ``(3,) -> (3, 3)``, so that ``S(x) @ y == np.cross(x, y)``."""
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`: ``(3, 3) -> (3,)``; uses the antisymmetric part of ``S``."""
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix ``exp(S(phi))`` (Rodrigues), ``(3,) rad -> (3, 3)``:
    ``I + a S + b S²`` with ``a = sin θ / θ``, ``b = (1 − cos θ) / θ²``, written out per entry
    (``S² = φφᵀ − θ² I``): the filters call it at the odometry rate, where NumPy's per-call
    overhead on 3×3 products was most of the cost."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < _SMALL_ANGLE_RAD:
        a, b = 1.0, 0.5  # Taylor: I + S + S²/2 (error O(θ³) ≈ 1e-18)
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / (theta * theta)
    return _rodrigues(x, y, z, a, b)


def _rodrigues(x: float, y: float, z: float, a: float, b: float) -> np.ndarray:
    """``I + a S(φ) + b S(φ)²`` for ``φ = (x, y, z)``."""
    xy, xz, yz = x * y, x * z, y * z
    xx, yy, zz = x * x, y * y, z * z
    return np.array([[1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y],
                     [b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x],
                     [b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy)]])


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``phi`` (rad, ``|phi| <= π``) with ``so3_exp(phi) == R``; ``(3, 3) -> (3,)``.

    Handles the small-angle case (series) and angles near π (axis from the symmetric part).
    """
    R = np.asarray(R, dtype=np.float64)
    cos_theta = min(max(0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0), -1.0), 1.0)
    # w = 2 sin θ · axis; S⁻¹(π(R)) = w / 2 (paper's projection)
    w0, w1, w2 = float(R[2, 1] - R[1, 2]), float(R[0, 2] - R[2, 0]), float(R[1, 0] - R[0, 1])
    sin_theta = 0.5 * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    theta = math.atan2(sin_theta, cos_theta)
    if theta < _SMALL_ANGLE_RAD:
        f = 0.5 * (1.0 + theta * theta / 6.0)
        return np.array([f * w0, f * w1, f * w2])
    if math.pi - theta > 1e-3:
        f = theta / (2.0 * sin_theta)
        return np.array([f * w0, f * w1, f * w2])
    # Near π: sym(R) = cos θ I + (1 - cos θ) a aᵀ; take the axis from its largest diagonal entry.
    B = (0.5 * (R + R.T) - cos_theta * np.eye(3)) / (1.0 - cos_theta)
    k = int(np.argmax(np.diag(B)))
    axis = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
    axis /= np.linalg.norm(axis)
    if axis[0] * w0 + axis[1] * w1 + axis[2] * w2 < 0.0:  # the sign of the tiny antisymmetric part
        axis = -axis
    return theta * axis


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian J_r(phi) of SO(3): ``exp(phi + d) ≈ exp(phi) exp(J_r(phi) d)``;
    ``I − c S + d S²`` with ``c = (1 − cos θ) / θ²``, ``d = (θ − sin θ) / θ³``."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < _SMALL_ANGLE_RAD:
        c, d = 0.5, 1.0 / 6.0
    else:
        c = (1.0 - math.cos(theta)) / (theta * theta)
        d = (theta - math.sin(theta)) / (theta * theta * theta)
    return _rodrigues(x, y, z, -c, d)


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian ``J_l(φ) = Σ S(φ)^k/(k+1)! = J_r(−φ)`` (the V matrix of the SE(3) exponential)."""
    return so3_right_jacobian(-np.asarray(phi, dtype=np.float64))


def pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix from a rotation ``(3, 3)`` and a translation ``(3,)``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def pose_inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform (exact, without a general matrix inverse)."""
    R, p = T[:3, :3], T[:3, 3]
    return pose(R.T, -R.T @ p)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """``exp`` of a twist ``xi = (phi, rho)`` ``(6,)`` -> 4x4 matrix ``[[exp(phi), V rho], [0, 1]]``
    (``V = J_l(phi)``)."""
    x, y, z = float(xi[0]), float(xi[1]), float(xi[2])
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < _SMALL_ANGLE_RAD:
        a, b, d = 1.0, 0.5, 1.0 / 6.0
    else:
        sin_t, cos_t = math.sin(theta), math.cos(theta)
        a, b = sin_t / theta, (1.0 - cos_t) / (theta * theta)
        d = (theta - sin_t) / (theta * theta * theta)
    xy, xz, yz = x * y, x * z, y * z
    xx, yy, zz = x * x, y * y, z * z
    r0, r1, r2 = float(xi[3]), float(xi[4]), float(xi[5])
    # V = J_l(phi) = I + b S + d S² (the ``_rodrigues`` form with (b, d)), times rho
    t0 = (1.0 - d * (yy + zz)) * r0 + (d * xy - b * z) * r1 + (d * xz + b * y) * r2
    t1 = (d * xy + b * z) * r0 + (1.0 - d * (xx + zz)) * r1 + (d * yz - b * x) * r2
    t2 = (d * xz - b * y) * r0 + (d * yz + b * x) * r1 + (1.0 - d * (xx + yy)) * r2
    return np.array([[1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y, t0],
                     [b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x, t1],
                     [b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy), t2],
                     [0.0, 0.0, 0.0, 1.0]])


def se3_log(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`se3_exp`: 4x4 -> ``(phi, rho)`` ``(6,)``."""
    phi = so3_log(T[:3, :3])
    rho = np.linalg.solve(so3_left_jacobian(phi), T[:3, 3])
    return np.concatenate([phi, rho])


def se3_adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint ``Ad_T`` (6x6, order rotation then translation): ``T exp(xi) T⁻¹ = exp(Ad_T xi)``.

    ``Ad_T = [[R, 0], [S(p) R, R]]``. Used to move twists and covariances between frames.
    """
    R, p = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = hat(p) @ R
    return Ad


def se3_ad(xi: np.ndarray) -> np.ndarray:
    """Small adjoint ``ad_xi`` (6x6) of a twist ``(omega, v)``: ``[[S(omega), 0], [S(v), S(omega)]]``."""
    ad = np.zeros((6, 6))
    ad[:3, :3] = hat(xi[:3])
    ad[3:, 3:] = hat(xi[:3])
    ad[3:, :3] = hat(xi[3:])
    return ad


def pose_error_body(R_hat: np.ndarray, p_hat: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Right (body-frame) error ``xi`` with ``(R, p) = (R_hat exp(S(xi_R)), p_hat + R_hat xi_p)``.

    This is the one convention every filter reports its covariance in (see ``docs/icp.md``):
    ``xi = (log(R_hatᵀ R), R_hatᵀ (p - p_hat))`` ``(6,)``, rad then m. A NEES is
    ``xiᵀ P⁻¹ xi`` with ``P`` the reported body-frame covariance.
    """
    return np.concatenate([so3_log(R_hat.T @ R), R_hat.T @ (p - p_hat)])


def angle_from_z_deg(v: np.ndarray) -> float:
    """The angle (degrees, 0–180) between a vector ``(3,)`` and the z axis: how far a frame's
    z axis (a column of its rotation) or a gravity reading is from "up"."""
    v = np.asarray(v, dtype=np.float64)
    return math.degrees(math.acos(min(1.0, max(-1.0, float(v[2]) / float(np.linalg.norm(v))))))


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` from a quaternion ``(4,)`` xyzw (normalised first)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"quaternion must be finite and non-zero, got {q.tolist()}")
    x, y, z, w = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternion xyzw ``(4,)`` with ``w >= 0`` from a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = float(np.trace(R))
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.zeros(4)
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0.0 else q


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix to ``M`` ``(3, 3)`` in Frobenius norm (SVD).

    A matrix within 1e-6 of orthogonal (a product of rotations, re-projected after every filter
    step) takes one Newton–Schulz step of the polar factor instead, ``M (3 I − MᵀM) / 2``, whose
    error is O(ε²) < 1e-12 of the SVD's answer, at a tenth of its cost.
    """
    M = np.asarray(M, dtype=np.float64)
    E = M.T @ M
    E[0, 0] -= 1.0
    E[1, 1] -= 1.0
    E[2, 2] -= 1.0
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    if (max(map(abs, E.flat)) < 1e-6
            and a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) > 0.0):
        return M - 0.5 * (M @ E)
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` (ZYX Tait–Bryan, rad) of a rotation, the inverse of
    :func:`pose_from_xyz_rpy`'s (pitch in [−π/2, π/2])."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    return (math.atan2(float(R[2, 1]), float(R[2, 2])), pitch,
            math.atan2(float(R[1, 0]), float(R[0, 0])))


def pose_from_xyz_rpy(v: Sequence[float]) -> np.ndarray:
    """``(4, 4)`` pose from ``(x, y, z, roll, pitch, yaw)`` (ZYX Tait–Bryan angles, rad)."""
    x, y, z, roll, pitch, yaw = (float(a) for a in v)
    R = so3_exp(np.array([0.0, 0.0, yaw])) @ so3_exp(np.array([0.0, pitch, 0.0])) \
        @ so3_exp(np.array([roll, 0.0, 0.0]))
    return pose(R, np.array([x, y, z]))
