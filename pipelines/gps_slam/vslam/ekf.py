"""The V-SLAM EKF of Berrabah, Sahli, Baudoin 2011 (§4.1-4.2, eq. 4, 11-18): robot, GPS bias, map.

Frames and conventions
----------------------
G is the local ENU frame of the run (x east, y north, z up; the paper's "local global" frame).

State ``x`` and its full covariance ``P`` (eq. 14), in this order::

    r   = [x, y, z, ψ]        base_link origin in G (m) and yaw ψ (rad, counter-clockwise from
                              east, wrapped to (−π, π])                          indices 0:4
    b_g = [b_e, b_n, b_u]     GPS position bias (m), first-order Gauss–Markov     indices 4:7
    c   = [x_c, y_c, z_c, ψ_c]  stochastic clone of r (:meth:`VslamEkf.clone_pose`) 7:11
    bases, landmarks          one contiguous block each, in insertion order, from 11 on:
                              a local map's base ``B_k = [x, y, z, ψ]`` (4) and the landmarks

Roll and pitch are not states: the integration filter EKF-I gives them with each prediction
(default 0; the last values given are used by the observations that follow unless they pass
their own). The attitude is the ZYX (yaw-pitch-roll) Tait–Bryan rotation
``R_G_body = Rz(ψ) Ry(pitch) Rx(roll)`` (as :func:`pipelines.lie.pose_from_xyz_rpy`); since
``Rz(ψ + δ) = Rz(δ) Rz(ψ)``, ``∂R_G_body/∂ψ = E R_G_body`` with ``E = [e_z]×``. The camera
(the optical frame of :class:`~pipelines.gps_slam.vslam.camera.CameraModel`, x right, y down,
z forward) is at ``R_G_cam = R_G_body R_body_cam``, ``p_cam = p + R_G_body t_body_cam``.

Landmarks (ids are integers, issued once and never given to another landmark):

- ``"xyz"``: the point ``m`` in G (3), as the paper's m_i (§4.1).
- ``"inverse_depth"`` (Civera, Davison, Montiel 2008, "Inverse depth parametrization for
  monocular SLAM", IEEE T-RO 24(5)): ``y = [x0, y0, z0, θ, φ, ρ]`` (6): anchor ``a`` = the
  camera centre at the first observation, azimuth θ (counter-clockwise from east), elevation φ
  (up from the horizontal) and inverse distance ρ along the ray (1/m)::

      m(θ, φ) = [cos φ cos θ, cos φ sin θ, sin φ]ᵀ  (in G, unit)     point = a + m(θ, φ) / ρ

  (Civera's m is the same ray in a camera-like world frame, z forward, y down.)

Prediction (eq. 4, 15-16), planar, over ``dt`` with speed ``v`` and yaw rate ``ω`` from EKF-I::

    ψ̄ = ψ + ω dt / 2                 (midpoint heading)
    x⁺ = x + v cos ψ̄ dt,  y⁺ = y + v sin ψ̄ dt,  z⁺ = z + w_z,  ψ⁺ = ψ + ω dt
    b_g⁺ = e^{−dt/τ} b_g + w_b,  Q_b = σ_b² (1 − e^{−2 dt/τ})       (per axis, exact)

The midpoint heading makes the step exact for a constant-curvature arc when ``v`` is the chord
speed ``v_arc · sinc(ω dt / 2)`` (chord direction ψ + ω dt/2); taking the arc speed instead
shortens the step by the relative ``(ω dt)² / 24`` (7e-5 at 0.4 rad/s and 0.1 s).
``Q_r = G diag(var_v, var_ω) Gᵀ + diag(q) dt`` with ``G = ∂r⁺/∂(v, ω)`` and the model noise
density ``q`` (m²/s, rad²/s; z's random walk lives there). ``var_v``, ``var_ω`` are treated as
white from step to step, which EKF-I's velocity errors are not quite. Only the robot and bias
rows and columns change: ``P_rr ← F P_rr Fᵀ + Q``, ``P_rm ← F P_rm`` (O(n)).

Observation (eq. 11-13, generalised to roll, pitch and the camera extrinsic): for XYZ
``m^C = R_G_camᵀ (m − p_cam)``, for inverse depth the scale-free
``d = R_G_camᵀ (ρ (a − p_cam) + m)`` (Civera's ``h^C``: the same pixel, and defined as ρ → 0),
then eq. 12 ``u = f_x X/Z + c_x``, ``v = f_y Y/Z + c_y``. Analytic Jacobians (w.r.t. ``r`` and
the landmark) with ``∂m^C/∂ψ = −R_G_camᵀ E (m − p)`` (the lever arm cancels) and
``∂d/∂ψ = −R_G_camᵀ E (ρ (a − p) + m)``.

Updates (eq. 17-18): each observation gated alone by its NIS against χ²(2), then one stacked
update of the accepted ones in Joseph form (optionally iterated), ``P`` symmetrised. GPS fixes:
``z = p + R_G_body l + b_g + w`` (lever arm ``l`` in the body), gated by χ²(3).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import gammaincinv

from formats.errors import PipelineError
from pipelines.gps_slam.vslam.camera import CameraModel

IR = slice(0, 4)  # robot [x, y, z, ψ]
IB = slice(4, 7)  # GPS bias
IC = slice(7, 11)  # clone of the robot pose
N_FIXED = 11
XYZ, INVERSE_DEPTH, BASE = "xyz", "inverse_depth", "base"
_SIZE = {XYZ: 3, INVERSE_DEPTH: 6, BASE: 4}
_E = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # [e_z]×
_DIAG4 = (np.arange(4), np.arange(4))
_DIAG3B = (np.arange(4, 7), np.arange(4, 7))


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle(s) wrapped to (−π, π]."""
    out = math.pi - np.mod(math.pi - np.asarray(a, dtype=float), 2.0 * math.pi)
    return float(out) if out.ndim == 0 else out


def chi2_quantile(prob: float, dof: int) -> float:
    """χ²(dof) quantile; ``prob >= 1`` gives ``inf`` (no gate)."""
    if prob >= 1.0:
        return math.inf
    return float(2.0 * gammaincinv(0.5 * dof, prob))


def rotation_body(psi: float, roll: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    """``R_G_body = Rz(ψ) Ry(pitch) Rx(roll)`` (ZYX, rad)."""
    cy, sy = math.cos(psi), math.sin(psi)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def camera_pose(r: np.ndarray, camera: CameraModel, roll: float = 0.0,
                pitch: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(R_G_body, R_G_cam, p_cam)`` of the robot pose ``r = [x, y, z, ψ]``."""
    Rb = rotation_body(float(r[3]), roll, pitch)
    return Rb, Rb @ camera.R_body_cam, np.asarray(r[:3], float) + Rb @ camera.t_body_cam


def motion_model(r: np.ndarray, v: float, omega: float,
                 dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 4 / 16 with the midpoint heading: ``(r⁺, F = ∂r⁺/∂r (4, 4), G = ∂r⁺/∂(v, ω) (4, 2))``.

    ψ is not wrapped here (the filter wraps it).
    """
    psi_bar = float(r[3]) + 0.5 * omega * dt
    c, s = math.cos(psi_bar), math.sin(psi_bar)
    r_new = np.asarray(r, float) + np.array([v * c * dt, v * s * dt, 0.0, omega * dt])
    F = np.eye(4)
    F[0, 3], F[1, 3] = -v * s * dt, v * c * dt
    G = np.array([[c * dt, -0.5 * v * s * dt * dt],
                  [s * dt, 0.5 * v * c * dt * dt],
                  [0.0, 0.0],
                  [0.0, dt]])
    return r_new, F, G


def _pixel_jacobian(q: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """``∂(u, v)/∂q`` of eq. 12 at camera-frame (or scale-free) points ``q`` (K, 3) -> (K, 2, 3)."""
    iz = 1.0 / q[:, 2]
    J = np.zeros((len(q), 2, 3))
    J[:, 0, 0] = fx * iz
    J[:, 0, 2] = -fx * q[:, 0] * iz * iz
    J[:, 1, 1] = fy * iz
    J[:, 1, 2] = -fy * q[:, 1] * iz * iz
    return J


def _pixels(q: np.ndarray, camera: CameraModel) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.column_stack([camera.fx * q[:, 0] / q[:, 2] + camera.cx,
                                camera.fy * q[:, 1] / q[:, 2] + camera.cy])


def ray_direction(theta: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``m(θ, φ)`` and its partials ``∂m/∂θ``, ``∂m/∂φ``, each (K, 3)."""
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    m = np.column_stack([cp * ct, cp * st, sp])
    dm_dt = np.column_stack([-cp * st, cp * ct, np.zeros_like(ct)])
    dm_dp = np.column_stack([-sp * ct, -sp * st, cp])
    return m, dm_dt, dm_dp


def observe_xyz(r: np.ndarray, points: np.ndarray, camera: CameraModel, roll: float = 0.0,
                pitch: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 12-13 for XYZ points ``(K, 3)``:
    ``(uv (K, 2), H_r (K, 2, 4), H_m (K, 2, 3), depth (K,))``.

    ``depth`` is the optical-frame Z (m); pixels are NaN where it is 0.
    """
    M = np.asarray(points, float).reshape(-1, 3)
    _, Rc, pc = camera_pose(r, camera, roll, pitch)
    q = (M - pc) @ Rc  # rows R_G_camᵀ (m − p_cam)
    J = _pixel_jacobian(q, camera.fx, camera.fy)
    H_m = J @ Rc.T
    dq_dpsi = -((M - np.asarray(r[:3], float)) @ _E.T) @ Rc  # −R_camᵀ E (m − p)
    H_r = np.concatenate([-H_m, (J @ dq_dpsi[:, :, None])], axis=2)
    return _pixels(q, camera), H_r, H_m, q[:, 2].copy()


def observe_inverse_depth(r: np.ndarray, params: np.ndarray, camera: CameraModel,
                          roll: float = 0.0, pitch: float = 0.0
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 12-13 for inverse-depth landmarks ``(K, 6)``:
    ``(uv (K, 2), H_r (K, 2, 4), H_y (K, 2, 6), depth (K,))``.

    ``depth`` is the optical-frame Z of the point (``d_z / ρ``; ``inf`` for ρ <= 0 with
    ``d_z > 0``, the point at or beyond infinity along its ray).
    """
    Y = np.asarray(params, float).reshape(-1, 6)
    _, Rc, pc = camera_pose(r, camera, roll, pitch)
    rho = Y[:, 5]
    m, dm_dt, dm_dp = ray_direction(Y[:, 3], Y[:, 4])
    w = rho[:, None] * (Y[:, :3] - pc) + m  # in G
    d = w @ Rc
    J = _pixel_jacobian(d, camera.fx, camera.fy)
    JR = J @ Rc.T  # ∂uv/∂w
    H_y = np.empty((len(Y), 2, 6))
    H_y[:, :, :3] = rho[:, None, None] * JR
    H_y[:, :, 3] = np.einsum("kij,kj->ki", JR, dm_dt)
    H_y[:, :, 4] = np.einsum("kij,kj->ki", JR, dm_dp)
    H_y[:, :, 5] = np.einsum("kij,kj->ki", JR, Y[:, :3] - pc)
    dw_dpsi = -((rho[:, None] * (Y[:, :3] - np.asarray(r[:3], float)) + m) @ _E.T)
    H_r = np.concatenate([-rho[:, None, None] * JR,
                          np.einsum("kij,kj->ki", JR, dw_dpsi)[:, :, None]], axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(rho > 0, d[:, 2] / np.where(rho > 0, rho, 1.0),
                         np.where(d[:, 2] > 0, np.inf, -np.inf))
    return _pixels(d, camera), H_r, H_y, depth


def inverse_depth_from_pixel(r: np.ndarray, uv: np.ndarray, rho: float, camera: CameraModel,
                             roll: float = 0.0, pitch: float = 0.0
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A new inverse-depth landmark from one ideal pixel (Civera 2008, feature initialisation):
    ``(y (6,), G_r = ∂y/∂r (6, 4), G_uv = ∂y/∂(u, v) (6, 2))``; ``∂y/∂ρ`` is ``e_6``.

    Anchor ``a = p_cam``; ray ``h = R_G_cam [(u − c_x)/f_x, (v − c_y)/f_y, 1]ᵀ`` in G;
    ``θ = atan2(h_y, h_x)``, ``φ = atan2(h_z, √(h_x² + h_y²))``.
    """
    u, v = (float(a) for a in np.asarray(uv, float).ravel())
    Rb, Rc, pc = camera_pose(r, camera, roll, pitch)
    h = Rc @ np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    hxy2 = h[0] ** 2 + h[1] ** 2
    hxy = math.sqrt(hxy2)
    n2 = hxy2 + h[2] ** 2
    dth_dh = np.array([-h[1], h[0], 0.0]) / hxy2
    dph_dh = np.array([-h[2] * h[0] / hxy, -h[2] * h[1] / hxy, hxy]) / n2
    y = np.array([pc[0], pc[1], pc[2], math.atan2(h[1], h[0]), math.atan2(h[2], hxy), rho])
    G_r = np.zeros((6, 4))
    G_r[:3, :3] = np.eye(3)
    G_r[:3, 3] = _E @ Rb @ camera.t_body_cam
    Eh = _E @ h  # ∂h/∂ψ
    G_r[3, 3], G_r[4, 3] = dth_dh @ Eh, dph_dh @ Eh
    dh_duv = Rc[:, :2] / np.array([camera.fx, camera.fy])
    G_uv = np.zeros((6, 2))
    G_uv[3], G_uv[4] = dth_dh @ dh_duv, dph_dh @ dh_duv
    return y, G_r, G_uv


def inverse_depth_to_xyz(params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``point = a + m(θ, φ)/ρ`` and its Jacobian ``(3, 6)`` (Civera 2008's inverse-depth point)."""
    y = np.asarray(params, float).ravel()
    m, dm_dt, dm_dp = ray_direction(y[3:4], y[4:5])
    rho = y[5]
    J = np.zeros((3, 6))
    J[:, :3] = np.eye(3)
    J[:, 3], J[:, 4], J[:, 5] = dm_dt[0] / rho, dm_dp[0] / rho, -m[0] / rho**2
    return y[:3] + m[0] / rho, J


def linearity_index(params: np.ndarray, var_rho: np.ndarray | float,
                    p_cam: np.ndarray) -> np.ndarray | float:
    """Linearity index of the XYZ coding ``L_d = 4 σ_d |cos α| / d_1`` (Civera 2008, switching
    from inverse depth to XYZ).

    ``σ_d = σ_ρ / ρ²`` (depth std), ``d_1 = ‖point − p_cam‖`` the distance from the current
    camera centre, α the angle between the anchor ray m and the current ray. Below ~0.1 the
    point is well represented by XYZ with a Gaussian error. ``params`` ``(6,)`` or ``(K, 6)``;
    ``inf`` where ρ <= 0.
    """
    Y = np.asarray(params, float)
    single = Y.ndim == 1
    Y = Y.reshape(-1, 6)
    var = np.broadcast_to(np.asarray(var_rho, float), (len(Y),))
    rho = Y[:, 5]
    pos = rho > 0
    m, _, _ = ray_direction(Y[:, 3], Y[:, 4])
    with np.errstate(divide="ignore", invalid="ignore"):
        hc = Y[:, :3] + m / rho[:, None] - np.asarray(p_cam, float)
        d1 = np.linalg.norm(hc, axis=1)
        sigma_d = np.sqrt(np.maximum(var, 0.0)) / rho**2
        L = np.where(pos, 4.0 * sigma_d * np.abs(np.einsum("ij,ij->i", m, hc)) / d1**2, np.inf)
    return float(L[0]) if single else L


@dataclass(frozen=True)
class RelativeMotion:
    """Motion since the clone: ``distance_m`` along the mean heading, ``dpsi_rad``, and
    ``cov`` (2, 2) of ``(distance_m, dpsi_rad)`` from the joint covariance."""

    distance_m: float
    dpsi_rad: float
    cov: np.ndarray


@dataclass(frozen=True)
class RemovedLandmarks:
    """Landmarks taken out of the state: ``ids`` (K,), ``xyz`` (K, 3) in G and their joint
    XYZ covariance ``cov`` (3K, 3K) (inverse-depth ones converted to first order)."""

    ids: np.ndarray
    xyz: np.ndarray
    cov: np.ndarray


@dataclass
class _Block:
    offset: int
    kind: str

    @property
    def size(self) -> int:
        return _SIZE[self.kind]


def _f(name: str, value: object) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise PipelineError(f"vslam ekf {name}: expected a finite number, got {value!r}")
    return x


def _arr(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    a = np.array(value, dtype=np.float64)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise PipelineError(f"vslam ekf {name}: expected finite array of shape {shape}, "
                            f"got shape {a.shape}")
    return a


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


class VslamEkf:
    """EKF-SLAM state of §4.1 with the GPS bias, a pose clone and mixed landmark codings.

    ``P`` is kept symmetric and positive semidefinite (Joseph form): it has exact null
    directions by construction — the clone starts as a copy of the pose and an inverse-depth
    anchor as a copy of the camera centre — and is positive definite on the other states.

    Args:
        camera: the camera; everything works in its ideal (undistorted) pixels.
        pose0: ``[x, y, z, ψ]`` initial robot pose in G (m, rad).
        P_pose0: ``(4, 4)`` its covariance (the paper starts at a null covariance; a tiny one
            keeps NEES defined).
        gps_bias_sigma_m: ``(3,)`` stationary std of the GPS bias per ENU axis (m).
        gps_bias_tau_s: correlation time(s) τ of the bias (s), scalar or ``(3,)``.
        gps_bias0: initial bias estimate (default 0); ``P_gps_bias0`` its covariance
            (default ``diag(σ_b²)``).
        model_noise_psd: ``(4,)`` model noise density added to ``r`` per second:
            ``(q_x, q_y, q_z, q_ψ)`` in m²/s and rad²/s (z's random walk is ``q_z``).
        sigma_px: default pixel std of a feature observation.
        min_depth_m: a landmark is visible only beyond this optical depth.
        margin_px: ... and inside the image by this margin.
    """

    def __init__(self, camera: CameraModel, pose0: Sequence[float], P_pose0: np.ndarray,
                 gps_bias_sigma_m: Sequence[float], gps_bias_tau_s: float | Sequence[float], *,
                 gps_bias0: Sequence[float] | None = None, P_gps_bias0: np.ndarray | None = None,
                 model_noise_psd: Sequence[float] = (0.0, 0.0, 1e-4, 0.0),
                 sigma_px: float = 1.0, min_depth_m: float = 0.2, margin_px: float = 0.0) -> None:
        self.camera = camera
        self.sigma_b = _arr("gps_bias_sigma_m", gps_bias_sigma_m, (3,))
        self.tau_b = np.broadcast_to(_arr("gps_bias_tau_s", gps_bias_tau_s,
                                          np.shape(gps_bias_tau_s)), (3,)).copy()
        if np.any(self.sigma_b < 0) or np.any(self.tau_b <= 0):
            raise PipelineError("vslam ekf: GPS bias sigma must be >= 0 and tau > 0")
        self.q = _arr("model_noise_psd", model_noise_psd, (4,))
        if np.any(self.q < 0):
            raise PipelineError(f"vslam ekf: model noise density must be >= 0, got {self.q}")
        self.sigma_px = _f("sigma_px", sigma_px)
        self.min_depth_m = _f("min_depth_m", min_depth_m)
        self.margin_px = _f("margin_px", margin_px)
        self.roll = 0.0
        self.pitch = 0.0
        r0 = _arr("pose0", pose0, (4,))
        r0[3] = wrap_angle(r0[3])
        Pr = _sym(_arr("P_pose0", P_pose0, (4, 4)))
        b0 = np.zeros(3) if gps_bias0 is None else _arr("gps_bias0", gps_bias0, (3,))
        Pb = np.diag(self.sigma_b**2) if P_gps_bias0 is None else \
            _sym(_arr("P_gps_bias0", P_gps_bias0, (3, 3)))
        self._x = np.concatenate([r0, b0, r0])
        P = np.zeros((N_FIXED, N_FIXED))
        P[IR, IR] = P[IC, IC] = P[IR, IC] = P[IC, IR] = Pr  # the clone is the pose at t0
        P[IB, IB] = Pb
        self._P = P
        # landmarks under their integer ids, bases under (BASE, k); dict order is state order
        self._blocks: dict[int | tuple[str, int], _Block] = {}
        self._next_id = 0
        self._issued: set[int] = set()

    # --- accessors --------------------------------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        """``[x, y, z, ψ]`` (m, rad)."""
        return self._x[IR].copy()

    @property
    def P_pose(self) -> np.ndarray:
        return self._P[IR, IR].copy()

    @property
    def gps_bias(self) -> np.ndarray:
        return self._x[IB].copy()

    @property
    def P_gps_bias(self) -> np.ndarray:
        return self._P[IB, IB].copy()

    @property
    def clone(self) -> np.ndarray:
        return self._x[IC].copy()

    @property
    def x(self) -> np.ndarray:
        return self._x.copy()

    @property
    def P(self) -> np.ndarray:
        return self._P.copy()

    def cov_block(self, idx: np.ndarray) -> np.ndarray:
        """``P[idx, idx]`` (a copy) for state indices ``idx``."""
        idx = np.asarray(idx, dtype=np.intp)
        return self._P[np.ix_(idx, idx)].copy()

    @property
    def size(self) -> int:
        """State dimension (11 + 4 per base + 3 per XYZ + 6 per inverse-depth landmark)."""
        return len(self._x)

    @property
    def ids(self) -> tuple[int, ...]:
        """Landmark ids in state order."""
        return tuple(k for k in self._blocks if isinstance(k, int))

    @property
    def base_ids(self) -> tuple[int, ...]:
        """Ids of the bases in the state (:meth:`add_base`), in state order."""
        return tuple(k[1] for k in self._blocks if isinstance(k, tuple))

    def base_slice(self, base_id: int) -> slice:
        """State indices of base ``base_id``."""
        try:
            b = self._blocks[(BASE, int(base_id))]
        except KeyError:
            raise PipelineError(f"vslam ekf: no base {base_id} in the state") from None
        return slice(b.offset, b.offset + 4)

    def base(self, base_id: int) -> np.ndarray:
        """``B_k = [x, y, z, ψ]`` in G (its current estimate)."""
        return self._x[self.base_slice(base_id)].copy()

    def base_cov(self, base_id: int) -> np.ndarray:
        s = self.base_slice(base_id)
        return self._P[s, s].copy()

    def __contains__(self, lm_id: object) -> bool:
        return isinstance(lm_id, (int, np.integer)) and int(lm_id) in self._blocks

    def kind(self, lm_id: int) -> str:
        """``"xyz"`` or ``"inverse_depth"``."""
        return self._block(lm_id).kind

    def block(self, lm_id: int) -> slice:
        """State indices of a landmark."""
        b = self._block(lm_id)
        return slice(b.offset, b.offset + b.size)

    def params(self, lm_id: int) -> np.ndarray:
        """The landmark's own parameters (3 or 6)."""
        return self._x[self.block(lm_id)].copy()

    def landmark_xyz(self, lm_id: int) -> np.ndarray:
        return self.xyz_joint([lm_id], with_pose=False)[0]

    def landmark_cov(self, lm_id: int) -> np.ndarray:
        return self.xyz_joint([lm_id], with_pose=False)[1]

    def landmarks_xyz(self, ids: Iterable[int] | None = None) -> np.ndarray:
        """``(K, 3)`` means in G of ``ids`` (default all), inverse depth converted."""
        ids = self.ids if ids is None else list(ids)
        out = np.empty((len(ids), 3))
        for k, i in enumerate(ids):
            b = self._block(i)
            y = self._x[b.offset:b.offset + b.size]
            out[k] = y if b.kind == XYZ else inverse_depth_to_xyz(y)[0]
        return out

    def xyz_joint(self, ids: Iterable[int], with_pose: bool = True,
                  lead: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of ``[r (4)?, m_1 (3), ..., m_K (3)]``, all landmarks in XYZ
        (inverse depth converted to first order, with every cross-covariance); ``lead``: state
        indices to put first instead of ``r`` (a base's)."""
        ids = list(ids)
        rows: list[tuple[np.ndarray, np.ndarray]] = []  # (state indices, J block)
        means: list[np.ndarray] = []
        if lead is not None or with_pose:
            li = np.arange(4) if lead is None else np.asarray(lead, dtype=np.intp)
            rows.append((li, np.eye(len(li))))
            means.append(self._x[li])
        for i in ids:
            b = self._block(i)
            idx = np.arange(b.offset, b.offset + b.size)
            if b.kind == XYZ:
                rows.append((idx, np.eye(3)))
                means.append(self._x[idx])
            else:
                pt, J = inverse_depth_to_xyz(self._x[idx])
                rows.append((idx, J))
                means.append(pt)
        cols = np.concatenate([r[0] for r in rows]) if rows else np.zeros(0, int)
        J = np.zeros((sum(r[1].shape[0] for r in rows), len(cols)))
        ro = co = 0
        for idx, Jb in rows:
            J[ro:ro + Jb.shape[0], co:co + len(idx)] = Jb
            ro, co = ro + Jb.shape[0], co + len(idx)
        Ps = self._P[np.ix_(cols, cols)]
        mean = np.concatenate(means) if means else np.zeros(0)
        return mean, _sym(J @ Ps @ J.T)

    def _block(self, lm_id: int) -> _Block:
        try:
            return self._blocks[int(lm_id)]
        except KeyError:
            raise PipelineError(f"vslam ekf: no landmark with id {lm_id} in the state") from None

    def _new_id(self) -> int:
        i = self._next_id
        self._next_id += 1
        self._issued.add(i)
        return i

    def _attitude(self, roll: float | None, pitch: float | None) -> tuple[float, float]:
        return (self.roll if roll is None else _f("roll", roll),
                self.pitch if pitch is None else _f("pitch", pitch))

    def _check_cov(self, where: str) -> None:
        if not (np.all(np.isfinite(self._P)) and np.all(np.isfinite(self._x))):
            raise PipelineError(f"vslam ekf {where}: the state or covariance turned non-finite")

    def _reindex(self) -> None:
        o = N_FIXED
        for b in self._blocks.values():
            b.offset = o
            o += b.size

    # --- prediction -------------------------------------------------------------------------
    def predict(self, v: float, omega: float, dt: float, var_v: float, var_omega: float,
                roll: float = 0.0, pitch: float = 0.0) -> None:
        """Eq. 15-16 over ``dt`` s with EKF-I's ``v`` (m/s), ``ω`` (rad/s) and their variances;
        ``roll``, ``pitch`` (rad) are kept as the attitude for the following observations."""
        v, omega, dt = _f("v", v), _f("omega", omega), _f("dt", dt)
        var_v, var_omega = float(var_v), float(var_omega)
        if dt < 0 or not (var_v >= 0 and var_omega >= 0):
            raise PipelineError(f"vslam ekf predict: need dt >= 0 and variances >= 0, got "
                                f"dt={dt}, var_v={var_v}, var_omega={var_omega}")
        self.roll, self.pitch = _f("roll", roll), _f("pitch", pitch)
        r_new, Fr, G = motion_model(self._x[IR], v, omega, dt)
        phi = np.exp(-dt / self.tau_b)
        with np.errstate(invalid="ignore", over="ignore"):  # inf/NaN: caught by _check_cov
            Q_r = var_v * np.outer(G[:, 0], G[:, 0]) + var_omega * np.outer(G[:, 1], G[:, 1])
        Q_r[_DIAG4] += self.q * dt
        P = self._P
        # F = diag(F_r, diag(φ)): F P_r· = F_r P_r·, F P_b· = φ P_b·
        FA = np.empty((7, P.shape[1]))
        FA[:4] = Fr @ P[:4, :]
        FA[4:] = phi[:, None] * P[4:7, :]
        P[:7, :] = FA
        P[:, :7] = FA.T
        Prr = FA[:, :7].copy()
        Prr[:, :4] = Prr[:, :4] @ Fr.T  # (F P_rr) Fᵀ
        Prr[:, 4:] *= phi
        Prr[:4, :4] += Q_r
        Prr[_DIAG3B] += self.sigma_b**2 * (1.0 - phi * phi)  # Q_b = σ²(1 − e^{−2dt/τ})
        P[:7, :7] = _sym(Prr)
        self._x[IR] = r_new
        self._x[3] = wrap_angle(r_new[3])
        self._x[IB] = phi * self._x[IB]
        self._check_cov("predict")

    # --- landmark initialisation ------------------------------------------------------------
    def add_inverse_depth(self, uv: Sequence[float], rho: float, sigma_rho: float,
                          sigma_px: float | None = None, roll: float | None = None,
                          pitch: float | None = None) -> int:
        """Augment the state with an inverse-depth landmark seen at ideal pixel ``uv`` now.

        ``y = g(r, uv, ρ)`` (:func:`inverse_depth_from_pixel`);
        ``P_yy = G_r P_rr G_rᵀ + σ_px² G_uv G_uvᵀ + σ_ρ² e_6 e_6ᵀ``, ``P_yx = G_r P_rx``.
        Civera's defaults for an unknown depth are ``ρ = 0.1``, ``σ_ρ = 0.5`` (1/m); a depth
        from the epipolar geometry of eq. 19 gives a tighter prior.

        Returns:
            the new landmark id.
        """
        roll, pitch = self._attitude(roll, pitch)
        uv = _arr("uv", uv, (2,))
        rho, sigma_rho = _f("rho", rho), _f("sigma_rho", sigma_rho)
        spx = self.sigma_px if sigma_px is None else _f("sigma_px", sigma_px)
        y, G_r, G_uv = inverse_depth_from_pixel(self._x[IR], uv, rho, self.camera, roll, pitch)
        Pyy = G_r @ self._P[IR, IR] @ G_r.T + spx**2 * (G_uv @ G_uv.T)
        Pyy[5, 5] += sigma_rho**2
        cross = G_r @ self._P[IR, :]
        return self._append(y, Pyy, cross, INVERSE_DEPTH)

    def add_xyz(self, point: Sequence[float], cov: np.ndarray,
                cross: np.ndarray | None = None) -> int:
        """Insert a known point (G, m) with covariance ``cov`` (3, 3) and optional cross-covariance
        ``cross`` (3, n) with the current state (default 0). Returns its id."""
        pt = _arr("point", point, (3,))
        C = _sym(_arr("cov", cov, (3, 3)))
        X = np.zeros((3, self.size)) if cross is None else _arr("cross", cross, (3, self.size))
        return self._append(pt, C, X, XYZ)

    def _append(self, y: np.ndarray, Pyy: np.ndarray, cross: np.ndarray, kind: str,
                lm_id: int | tuple[str, int] | None = None) -> int | tuple[str, int]:
        n, s = self.size, len(y)
        P = np.empty((n + s, n + s))
        P[:n, :n] = self._P
        P[n:, :n] = cross
        P[:n, n:] = cross.T
        P[n:, n:] = _sym(Pyy)
        self._P = P
        self._x = np.concatenate([self._x, y])
        i = self._new_id() if lm_id is None else lm_id
        self._blocks[i] = _Block(n, kind)
        self._check_cov("add landmark")
        return i

    # --- inverse depth -> XYZ ---------------------------------------------------------------
    def linearity(self, lm_id: int, roll: float | None = None,
                  pitch: float | None = None) -> float:
        """:func:`linearity_index` of a landmark from the current camera (0 for XYZ)."""
        b = self._block(lm_id)
        if b.kind != INVERSE_DEPTH:
            return 0.0
        roll, pitch = self._attitude(roll, pitch)
        _, _, pc = camera_pose(self._x[IR], self.camera, roll, pitch)
        o = b.offset
        return float(linearity_index(self._x[o:o + 6], self._P[o + 5, o + 5], pc))

    def convert_linear(self, threshold: float = 0.1, roll: float | None = None,
                       pitch: float | None = None) -> list[int]:
        """Inverse-depth landmarks with linearity index below ``threshold`` become XYZ
        (Civera 2008 switch at 10 %), ``P`` mapped through ``J = ∂point/∂y`` (all cross terms).

        Returns:
            the ids converted (they keep their ids).
        """
        cand = [i for i, b in self._blocks.items() if b.kind == INVERSE_DEPTH]
        if not cand:
            return []
        roll, pitch = self._attitude(roll, pitch)
        _, _, pc = camera_pose(self._x[IR], self.camera, roll, pitch)
        offs = np.array([self._blocks[i].offset for i in cand])
        L = linearity_index(self._x[offs[:, None] + np.arange(6)], self._P[offs + 5, offs + 5],
                            pc)
        done = [i for i, li in zip(cand, L) if li < threshold]
        for i in done:
            o = self._blocks[i].offset
            pt, J = inverse_depth_to_xyz(self._x[o:o + 6])
            self._replace_block(i, pt, J, XYZ)
        return done

    def _replace_block(self, lm_id: int, new: np.ndarray, J: np.ndarray, kind: str) -> None:
        """Replace a block ``y`` by ``g(y)`` with ``J = ∂g/∂y``: ``P ← T P Tᵀ`` where T is the
        identity elsewhere (O(n²))."""
        b = self._blocks[lm_id]
        o, s, k = b.offset, b.size, len(new)
        n, m = self.size, self.size - b.size + len(new)
        JA = J @ self._P[o:o + s, :]  # rows of T P for the block, (k, n)
        keep, rest = np.r_[0:o, o + s:n], np.r_[0:o, o + k:m]
        P = np.empty((m, m))
        P[np.ix_(rest, rest)] = self._P[np.ix_(keep, keep)]
        P[o:o + k, rest] = JA[:, keep]
        P[rest, o:o + k] = JA[:, keep].T
        P[o:o + k, o:o + k] = _sym(JA[:, o:o + s] @ J.T)
        self._P = P
        self._x = np.concatenate([self._x[:o], new, self._x[o + s:]])
        b.kind = kind
        self._reindex()
        self._check_cov("convert landmark")

    # --- observations -----------------------------------------------------------------------
    def _observe(self, ids: Sequence[int], roll: float, pitch: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Predicted pixels ``(K, 2)``, state indices ``(K, 10)``, Jacobians ``(K, 2, 10)`` on
        those indices (``[H_r, H_lm]``; XYZ rows padded with zero columns on index 0) and
        optical depths ``(K,)``."""
        K = len(ids)
        uv = np.full((K, 2), np.nan)
        depth = np.full(K, np.nan)
        idx = np.zeros((K, 10), dtype=np.intp)
        H = np.zeros((K, 2, 10))
        r = self._x[IR]
        blocks = [self._block(i) for i in ids]
        for kind, fn in ((XYZ, observe_xyz), (INVERSE_DEPTH, observe_inverse_depth)):
            sel = np.array([k for k, b in enumerate(blocks) if b.kind == kind], dtype=np.intp)
            if not len(sel):
                continue
            s = _SIZE[kind]
            cols = np.array([blocks[k].offset for k in sel])[:, None] + np.arange(s)
            u, H_r, H_l, dep = fn(r, self._x[cols], self.camera, roll, pitch)
            uv[sel], depth[sel] = u, dep
            idx[sel, :4] = np.arange(4)
            idx[sel, 4:4 + s] = cols
            H[sel, :, :4] = H_r
            H[sel, :, 4:4 + s] = H_l
        return uv, idx, H, depth

    def _innovation_cov(self, idx: np.ndarray, H: np.ndarray, var_px: float) -> np.ndarray:
        """``S_k = H_k P H_kᵀ + σ² I`` for each observation ``(K, 2, 2)``."""
        Ps = self._P[idx[:, :, None], idx[:, None, :]]
        return H @ Ps @ H.transpose(0, 2, 1) + var_px * np.eye(2)

    def predict_observations(self, ids: Sequence[int], roll: float | None = None,
                             pitch: float | None = None, sigma_px: float | None = None
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predicted ideal pixels ``(M, 2)``, innovation covariances ``S = H P Hᵀ + σ_px² I``
        ``(M, 2, 2)`` and ``visible`` ``(M,)``: in front (depth > ``min_depth_m``) and inside
        the image by ``margin_px``. Pixels and S are NaN where the point is not in front."""
        roll, pitch = self._attitude(roll, pitch)
        spx = self.sigma_px if sigma_px is None else _f("sigma_px", sigma_px)
        ids = [int(i) for i in ids]
        uv, idx, H, depth = self._observe(ids, roll, pitch)
        front = np.asarray(depth > self.min_depth_m)
        S = self._innovation_cov(idx, H, spx**2)
        S[~front] = np.nan
        uv[~front] = np.nan
        visible = front & self.camera.inside(np.where(front[:, None], uv, -1.0), self.margin_px)
        return uv, S, visible

    def update_features(self, ids: Sequence[int], uv_meas: np.ndarray,
                        sigma_px: float | None = None, roll: float | None = None,
                        pitch: float | None = None, gate_prob: float = 0.99,
                        iterations: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 17-18 with the ideal pixels ``uv_meas`` (M, 2) of landmarks ``ids``.

        Each observation is gated alone by its NIS ``νᵀ S⁻¹ ν`` against χ²(2) at ``gate_prob``
        (``>= 1``: no gate); those behind the camera are rejected (NIS ``inf``). The accepted
        ones go in one stacked update. ``iterations > 1`` relinearises it (iterated EKF, Bell &
        Cathey 1993): ``x_{i+1} = x̂ + K_i (z − h(x_i) − H_i (x̂ − x_i))``, ``H_i``, ``K_i`` at
        ``x_i``, ``P`` from the last ``H_i`` — worth it when one update carries much more
        information than the prior (a poorly known inverse depth seen from a new angle).

        Returns:
            ``(nis (M,), accepted (M,) bool)``, both from the prior.
        """
        roll, pitch = self._attitude(roll, pitch)
        spx = self.sigma_px if sigma_px is None else _f("sigma_px", sigma_px)
        ids = [int(i) for i in ids]
        z = np.asarray(uv_meas, dtype=float).reshape(-1, 2)
        if len(z) != len(ids):
            raise PipelineError(f"vslam ekf update_features: {len(ids)} ids but {len(z)} pixels")
        if len(set(ids)) != len(ids):
            raise PipelineError("vslam ekf update_features: an id is observed twice")
        nis = np.full(len(ids), np.inf)
        if not ids:
            return nis, np.zeros(0, bool)
        uv, idx, H, depth = self._observe(ids, roll, pitch)
        ok = (depth > self.min_depth_m) & np.all(np.isfinite(z), axis=1)
        S = self._innovation_cov(idx, H, spx**2)
        nu = z - uv
        det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            q = (S[:, 1, 1] * nu[:, 0] ** 2 - (S[:, 0, 1] + S[:, 1, 0]) * nu[:, 0] * nu[:, 1]
                 + S[:, 0, 0] * nu[:, 1] ** 2) / det  # νᵀ S⁻¹ ν (2 x 2 inverse)
        nis[ok] = q[ok]
        accepted = nis <= chi2_quantile(gate_prob, 2)
        acc = np.flatnonzero(accepted)
        if not len(acc):
            return nis, accepted
        R = np.full(2 * len(acc), spx**2)
        idx, H, nu = idx[acc], H[acc], nu[acc]
        x0 = self._x
        acc_ids = [ids[k] for k in acc]
        ang = self._angle_indices()
        for _ in range(int(iterations) - 1):
            _, K = self._gain(idx, H, R)
            xi = x0 + K @ nu.ravel()
            self._x = xi
            uv_i, idx_i, H_i, dep_i = self._observe(acc_ids, roll, pitch)
            self._x = x0
            if not np.all(dep_i > self.min_depth_m):
                break  # an iterate put a point behind the camera: keep the last good one
            dx = x0 - xi
            dx[ang] = wrap_angle(dx[ang])
            idx, H = idx_i, H_i
            nu = z[acc] - uv_i - np.einsum("kdc,kc->kd", H, dx[idx])
        self._stacked_update(idx, H, nu.ravel(), R, "update_features")
        return nis, accepted

    def _angle_indices(self) -> np.ndarray:
        """State indices holding angles that wrap: ψ, ψ_c and every inverse-depth θ."""
        return np.array([3, 10] + [b.offset + 3 for b in self._blocks.values()
                                   if b.kind in (INVERSE_DEPTH, BASE)], dtype=np.intp)

    def update_gps(self, p_enu: Sequence[float], R_white: np.ndarray,
                   lever_arm_body: Sequence[float] | None = None, roll: float | None = None,
                   pitch: float | None = None, gate_prob: float = 0.99,
                   axes: tuple[int, ...] = (0, 1, 2)) -> tuple[float, bool]:
        """A GPS position fix ``z = p + R_G_body l + b_g + w``, ``cov(w) = R_white`` (3, 3), on
        the ENU rows ``axes`` ((0, 1): a 2-D fix).

        Gated by χ²(len(axes)) at ``gate_prob`` (``>= 1``: no gate). Returns ``(nis, accepted)``.
        """
        roll, pitch = self._attitude(roll, pitch)
        z = _arr("p_enu", p_enu, (3,))
        R = _sym(_arr("R_white", R_white, (3, 3)))
        lever = np.zeros(3) if lever_arm_body is None else _arr("lever_arm_body",
                                                                 lever_arm_body, (3,))
        Rb = rotation_body(float(self._x[3]), roll, pitch)
        h = self._x[:3] + Rb @ lever + self._x[IB]
        Hs = np.zeros((3, 7))
        Hs[:, :3] = np.eye(3)
        Hs[:, 3] = _E @ Rb @ lever  # ∂(R_G_body l)/∂ψ
        Hs[:, 4:] = np.eye(3)
        ix = list(axes)
        Hs, R, nu = Hs[ix], R[np.ix_(ix, ix)], (z - h)[ix]
        S = Hs @ self._P[:7, :7] @ Hs.T + R
        nis = float(nu @ np.linalg.solve(S, nu))
        if not nis <= chi2_quantile(gate_prob, len(ix)):
            return nis, False
        self._stacked_update(np.arange(7)[None], Hs[None], nu, R, "update_gps")
        return nis, True

    def _gain(self, idx: np.ndarray, H: np.ndarray, R: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """``(PHᵀ (n, D), K = PHᵀ S⁻¹ (n, D))`` for a block-sparse H: row block k ``(d, c)``
        of ``H`` acts on the state indices ``idx[k]`` ``(c,)`` only; ``R`` ``(D,)`` diagonal
        or ``(D, D)``. ``PHᵀ`` and ``H P Hᵀ`` use the nonzero columns only."""
        P = self._P
        n = self.size
        Kb, d, c = H.shape
        D = Kb * d
        PHt = np.einsum("nkc,kdc->nkd", P[:, idx], H).reshape(n, D)
        S = np.einsum("kdc,kcm->kdm", H, PHt[idx]).reshape(D, D)
        S = _sym(S + (np.diag(R) if R.ndim == 1 else R))
        try:
            L = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            raise PipelineError("vslam ekf update: innovation covariance is not positive "
                                "definite") from None
        Li = np.linalg.inv(L)
        return PHt, PHt @ (Li.T @ Li)  # S⁻¹ = L⁻ᵀ L⁻¹

    def _stacked_update(self, idx: np.ndarray, H: np.ndarray, nu: np.ndarray, R: np.ndarray,
                        where: str) -> None:
        """``x ← x + K ν`` and the Joseph form ``P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ``, evaluated
        as ``A = (I − KH) P = P − K (PHᵀ)ᵀ``, ``P ← A − (A Hᵀ − K R) Kᵀ``: two ``n x D x n``
        products, O(n² D) (:meth:`_gain` for the arguments)."""
        PHt, K = self._gain(idx, H, R)
        n = self.size
        self._x = self._x + K @ nu
        A = self._P - K @ PHt.T
        AHt = np.einsum("nkc,kdc->nkd", A[:, idx], H).reshape(n, -1)
        KR = K * R if R.ndim == 1 else K @ R
        self._P = _sym(A - (AHt - KR) @ K.T)
        self._wrap()
        self._check_cov(where)

    def _wrap(self) -> None:
        self._x[3] = wrap_angle(self._x[3])
        self._x[10] = wrap_angle(self._x[10])
        for b in self._blocks.values():
            if b.kind in (INVERSE_DEPTH, BASE):
                self._x[b.offset + 3] = wrap_angle(self._x[b.offset + 3])

    # --- stochastic cloning -----------------------------------------------------------------
    def clone_pose(self) -> None:
        """Replace the clone ``c`` by a copy of ``r`` with its full cross-covariance
        (stochastic cloning, Roumeliotis & Burdick 2002): ``P_cx = P_rx``, ``P_cc = P_rr``."""
        self._x[IC] = self._x[IR]
        self._P[IC, :] = self._P[IR, :]
        self._P[:, IC] = self._P[:, IR]

    def relative_motion(self) -> RelativeMotion:
        """Motion between the clone and now, for EKF-I's velocity updates.

        ``Δψ = wrap(ψ − ψ_c)``, ``ψ̄ = ψ_c + Δψ/2``, ``d = (x − x_c) cos ψ̄ + (y − y_c) sin ψ̄``
        (the displacement along the mean heading; divided by the time elapsed it is the mean
        speed). ``cov = J P_[r,c] Jᵀ`` with J from the joint covariance of r and c.
        """
        r, c = self._x[IR], self._x[IC]
        dpsi = float(wrap_angle(r[3] - c[3]))
        psi_bar = c[3] + 0.5 * dpsi
        cb, sb = math.cos(psi_bar), math.sin(psi_bar)
        dx, dy = r[0] - c[0], r[1] - c[1]
        d = dx * cb + dy * sb
        lat = -dx * sb + dy * cb  # ∂d/∂ψ̄
        J = np.zeros((2, 8))
        J[0, :4] = [cb, sb, 0.0, 0.5 * lat]
        J[0, 4:] = [-cb, -sb, 0.0, 0.5 * lat]
        J[1, 3], J[1, 7] = 1.0, -1.0
        ix = np.r_[0:4, 7:11]
        cov = _sym(J @ self._P[np.ix_(ix, ix)] @ J.T)
        return RelativeMotion(float(d), dpsi, cov)

    # --- submap support ---------------------------------------------------------------------
    def add_base(self, base_id: int) -> None:
        """Augment the state with the base ``B_k`` of local map ``base_id``: a stochastic clone
        of ``r`` now (``P_Bx = P_rx``, ``P_BB = P_rr``) that stays in the state for the rest of
        the run. The chain of eq. 22-24 is then part of the EKF: every later update that
        moves a base (a loop closure) moves the maps stored relative to it, and the robot's,
        the GPS bias's and every other base's cross-covariance with each base is kept exact."""
        key = (BASE, int(base_id))
        if key in self._blocks:
            raise PipelineError(f"vslam ekf: base {base_id} is already in the state")
        self._append(self._x[IR].copy(), self._P[IR, IR], self._P[IR, :], BASE, key)

    def _base_frame(self, base_id: int) -> tuple[np.ndarray, float, np.ndarray]:
        """``(state indices (4,), ψ_B, p_B)`` of a base."""
        s = self.base_slice(base_id)
        return np.arange(s.start, s.stop), float(self._x[s.start + 3]), self._x[s][:3].copy()

    def remove_landmarks_local(self, ids: Iterable[int], base_id: int) -> RemovedLandmarks:
        """Take landmarks out of the state, expressed in the frame of base ``B`` (eq. 24's
        local map): ``m^B = Rz(ψ_B)ᵀ (m − p_B)``, their ``(3K, 3K)`` covariance
        ``J Σ Jᵀ`` from the joint covariance ``Σ`` of ``[B, m_1 … m_K]`` with
        ``∂m^B/∂p_B = −Rzᵀ``, ``∂m^B/∂ψ_B = −Rzᵀ E (m − p_B)``, ``∂m^B/∂m = Rzᵀ``.

        What is dropped is the cross-covariance of ``m^B`` with the rest of the state (the
        robot, the bias, the other bases), which is small where the map was built from poses
        near its base: their common error is ``B``'s, and ``B`` stays in the state
        (conditionally independent local maps, Piniés & Tardós 2008).
        """
        ids = [int(i) for i in ids]
        if len(set(ids)) != len(ids):
            raise PipelineError("vslam ekf remove_landmarks_local: an id is given twice")
        bidx, psi, p = self._base_frame(base_id)
        mean, cov = self.xyz_joint(ids, with_pose=False, lead=bidx)
        K = len(ids)
        m = mean[4:].reshape(K, 3)
        Rt = rotation_body(psi).T  # Rz(ψ)ᵀ
        local = (m - p) @ Rt.T
        J = np.zeros((3 * K, 4 + 3 * K))
        for k in range(K):
            J[3 * k:3 * k + 3, :3] = -Rt
            J[3 * k:3 * k + 3, 3] = -Rt @ _E @ (m[k] - p)
            J[3 * k:3 * k + 3, 4 + 3 * k:7 + 3 * k] = Rt
        self._drop(ids)
        return RemovedLandmarks(np.array(ids, dtype=np.int64), local, _sym(J @ cov @ J.T))

    def local_to_g(self, points_local: np.ndarray, base_id: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points of a local map ``(K, 3)`` in G through base ``B``: ``m = p_B + Rz(ψ_B) m^B``,
        with ``J_B = ∂m/∂B`` ``(K, 3, 4)`` and ``Rz(ψ_B)`` (``∂m/∂m^B``) for the covariances:
        ``(m (K, 3), J_B, Rz)``."""
        _, psi, p = self._base_frame(base_id)
        L = np.asarray(points_local, float).reshape(-1, 3)
        Rz = rotation_body(psi)
        J_B = np.zeros((len(L), 3, 4))
        J_B[:, :, :3] = np.eye(3)
        J_B[:, :, 3] = (L @ Rz.T) @ _E.T  # E Rz m^B
        return p + L @ Rz.T, J_B, Rz

    def stored_in_g(self, points_local: np.ndarray, cov_local: np.ndarray, base_id: int
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(K, 3)`` and joint covariance ``(3K, 3K)`` in G of a stored local map:
        ``J_B P_BB J_Bᵀ + Rz C Rzᵀ`` (the base's uncertainty and the map's own)."""
        pts, C, _ = self._through_base(points_local, cov_local, base_id)
        return pts, C

    def _through_base(self, points_local: np.ndarray, cov_local: np.ndarray, base_id: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`stored_in_g`'s mean and covariance, and ``J_B`` stacked ``(3K, 4)``."""
        pts, J_B, Rz = self.local_to_g(points_local, base_id)
        K = len(pts)
        s = self.base_slice(base_id)
        JB = J_B.reshape(3 * K, 4)
        RR = np.kron(np.eye(K), Rz)
        C = _sym(_arr("cov_local", cov_local, (3 * K, 3 * K)))
        return pts, _sym(JB @ self._P[s, s] @ JB.T + RR @ C @ RR.T), JB

    def insert_landmarks_local(self, points_local: np.ndarray, cov_local: np.ndarray,
                               base_id: int, ids: Sequence[int] | None = None) -> np.ndarray:
        """Re-insert a local map's landmarks (eq. 26) as XYZ in G through its base ``B`` in the
        state: ``m = p_B + Rz(ψ_B) m^B``, ``P_mx = J_B P_Bx``,
        ``P_mm = J_B P_BB J_Bᵀ + Rz C Rzᵀ`` (:meth:`stored_in_g`). The correlation of the old
        map with the robot through the chain of bases (and the GPS bias) is so part of the
        update that follows: a re-observation corrects the robot relative to ``B``, not to a map
        it takes as independent of itself. ``ids`` as :meth:`insert_landmarks`."""
        pts, C, JB = self._through_base(points_local, cov_local, base_id)
        cross = JB @ self._P[self.base_slice(base_id), :]
        return self.insert_landmarks(pts, C, ids=ids, cross=cross)

    def remove_landmarks(self, ids: Iterable[int]) -> RemovedLandmarks:
        """Take landmarks out of the state (marginalisation: the rest is unchanged).

        Returns their XYZ means and XYZ joint covariance (inverse depth converted), in the
        order given, so a submap can store them.
        """
        ids = [int(i) for i in ids]
        if len(set(ids)) != len(ids):
            raise PipelineError("vslam ekf remove_landmarks: an id is given twice")
        mean, cov = self.xyz_joint(ids, with_pose=False)
        self._drop(ids)
        return RemovedLandmarks(np.array(ids, dtype=np.int64), mean.reshape(-1, 3), cov)

    def _drop(self, ids: list[int]) -> None:
        """Marginalise landmarks out (delete their rows and columns)."""
        for i in ids:
            self._block(i)  # raises for an unknown id
        self._drop_keys([int(i) for i in ids])

    def _drop_keys(self, keys: list[int | tuple[str, int]]) -> None:
        spans = [self._blocks[k] for k in keys]
        drop = np.concatenate([np.arange(b.offset, b.offset + b.size) for b in spans]) \
            if spans else np.zeros(0, int)
        keep = np.setdiff1d(np.arange(self.size), drop)
        self._x = self._x[keep]
        self._P = self._P[np.ix_(keep, keep)]
        for k in keys:
            del self._blocks[k]
        self._reindex()

    def remove_base(self, base_id: int) -> None:
        """Marginalise base ``B_k`` out of the state (its map can then no longer re-enter)."""
        self.base_slice(base_id)  # raises for an unknown base
        self._drop_keys([(BASE, int(base_id))])

    def insert_landmarks(self, points: np.ndarray, cov: np.ndarray,
                         ids: Sequence[int] | None = None,
                         cross: np.ndarray | None = None) -> np.ndarray:
        """Insert XYZ landmarks ``(K, 3)`` with joint covariance ``(3K, 3K)`` and
        cross-covariance ``cross`` ``(3K, n)`` to the rest of the state (default zero).

        Zero cross-covariance is an approximation: a stored submap was estimated from the same
        robot trajectory that led to the current pose, so its errors and the robot's (and the
        current map's) are correlated — typically positively, through the pose error the robot
        had when it mapped them. Dropping that treats the old map as independent information:
        a re-observation then shrinks the robot's covariance more than it should, so the fused
        estimate is over-confident (never under-confident), by the share of error the two
        have in common.

        Args:
            ids: re-insert under these ids (landmarks removed earlier from this filter, so a
                frontend keeps its descriptors); default: new ids.
            cross: their cross-covariance with the current state
                (:meth:`insert_landmarks_local` gives the one through a base).

        Returns:
            the ids ``(K,)``.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        K = len(pts)
        C = _sym(_arr("cov", cov, (3 * K, 3 * K)))
        if not np.all(np.isfinite(pts)):
            raise PipelineError("vslam ekf insert_landmarks: points are not finite")
        if ids is not None:
            ids = [int(i) for i in ids]
            bad = [i for i in ids if i not in self._issued or i in self._blocks]
            if len(ids) != K or bad or len(set(ids)) != K:
                raise PipelineError(f"vslam ekf insert_landmarks: ids must be {K} distinct ids "
                                    f"issued earlier and not in the state (bad: {bad[:5]})")
        n = self.size
        P = np.zeros((n + 3 * K, n + 3 * K))
        P[:n, :n] = self._P
        P[n:, n:] = C
        if cross is not None:
            X = _arr("cross", cross, (3 * K, n))
            P[n:, :n] = X
            P[:n, n:] = X.T
        self._P = P
        self._x = np.concatenate([self._x, pts.ravel()])
        out = []
        for k in range(K):
            i = self._new_id() if ids is None else ids[k]
            self._blocks[i] = _Block(n + 3 * k, XYZ)
            out.append(i)
        self._check_cov("insert_landmarks")
        return np.array(out, dtype=np.int64)
