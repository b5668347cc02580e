"""The Invariant EKF and the Multiplicative EKF of the paper (§IV), discrete form.

Both estimate ``T_world_body = (R, p)`` from body-frame inputs (ω, µ) and scan-matching pose
measurements ``y = (R_y, p_y)`` with body-frame noise ``y_R = R (I + S(ν_R))``, ``y_p = p + R ν_p``,
``cov(ν) = R_ν`` (paper eq. 15). They predict at the input rate and update at the scan rate, share
the state order ``(rotation ζ_R, position ζ_p)`` and the mean propagation
``T ← T · exp((ω, µ) dt)`` (exact for constant body velocities over ``dt``), and differ only in
their error definitions:

- IEKF: ``η_R = Rᵀ R̂ ≈ I + S(ζ_R)``, ``η_p = Rᵀ (p̂ − p) = ζ_p`` (left-invariant, η = T⁻¹ T̂).
  ``A = [[−S(ω), 0], [−S(µ), −S(ω)]]`` from the measured inputs only; ``B = C = D = I``.
  Its ``P`` is the covariance of ζ.
- MEKF: ``R̂ᵀ R ≈ I + S(δγ)``, ``δp = p − p̂`` (world frame); its matrices depend on ``R̂``.
  Its ``P`` is the covariance of ``(δγ, δp)``.

``P_body()`` converts either into the one reported convention: ``T = T̂ · (exp(ξ_R), ξ_p)``,
``ξ = (log(R̂ᵀ R), R̂ᵀ (p − p̂))`` (see :func:`pipelines.lie.pose_error_body`). For the IEKF
``ξ = −ζ`` to first order, so ``P_body = P``; for the MEKF ``ξ = (δγ, R̂ᵀ δp)``, so
``P_body = J P Jᵀ`` with ``J = diag(I, R̂ᵀ)``.

Process noise: ``Q_psd`` is the 6×6 power spectral density of the input noise ``(ν_ω, ν_µ)``
(body frame, ``(rad/s)²·s`` and ``(m/s)²·s``); a per-sample std σ at sample period Δt gives
``σ² Δt`` (see :mod:`pipelines.icp.inputs`). Over a step, ``Q_d = Φ G Q_psd Gᵀ Φᵀ dt``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from formats.errors import PipelineError
from pipelines import lie


@dataclass(frozen=True)
class UpdateRecord:
    """What one measurement update did (filter's own convention unless named ``_body``).

    Attributes:
        K: ``(6, 6)`` Kalman gain (rows: state correction, columns: innovation).
        innovation: ``(6,)`` output error ``z`` (rad, m) the gain multiplied.
        correction: ``(6,)`` ``K z`` applied to the state.
        P: ``(6, 6)`` posterior covariance.
        P_body: ``(6, 6)`` posterior covariance in the common body-frame convention.
    """

    K: np.ndarray
    innovation: np.ndarray
    correction: np.ndarray
    P: np.ndarray
    P_body: np.ndarray


def _check(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape or not np.isfinite(arr).all():
        raise PipelineError(f"filter {name}: expected finite array of shape {shape}, got {arr.shape}")
    return arr


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def _blockdiag(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    out = np.zeros((6, 6))
    out[:3, :3] = A
    out[3:, 3:] = B
    return out


@dataclass
class _PoseFilter:
    """State, covariance, noise and the predict/update skeleton common to both filters."""

    R: np.ndarray
    p: np.ndarray
    P: np.ndarray
    Q_psd: np.ndarray
    transition: str = "expm"
    keep_history: bool = True  # False: the caller keeps what it needs (long runs)
    history: list[UpdateRecord] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.R = lie.project_to_so3(_check("R", self.R, (3, 3)))
        self.p = _check("p", self.p, (3,)).copy()
        self.P = _sym(_check("P", self.P, (6, 6)))
        self.Q_psd = _sym(_check("Q_psd", self.Q_psd, (6, 6)))
        if self.transition not in ("expm", "first_order"):
            raise PipelineError(f"filter transition: expected 'expm' or 'first_order', got {self.transition!r}")

    @property
    def T(self) -> np.ndarray:
        """Current estimate ``T_world_body`` (4, 4)."""
        return lie.pose(self.R, self.p)

    # --- hooks the two filters fill in -------------------------------------------------------
    def _transition(self, omega: np.ndarray, mu: np.ndarray, dt: float) -> np.ndarray:
        raise NotImplementedError

    def _noise_map(self) -> np.ndarray:
        """G in ``Q_d = Φ G Q Gᵀ Φᵀ dt`` (process) and ``R_w = G R_ν Gᵀ`` (measurement)."""
        raise NotImplementedError

    def _innovation(self, R_y: np.ndarray, p_y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _apply(self, dx: np.ndarray) -> None:
        raise NotImplementedError

    def P_body(self) -> np.ndarray:
        """Covariance in the common convention ``T = T̂ (exp(ξ_R), ξ_p)``, ξ body frame (6, 6)."""
        raise NotImplementedError

    # --- shared steps -----------------------------------------------------------------------
    def predict(self, omega: np.ndarray, mu: np.ndarray, dt: float, Q_psd: np.ndarray | None = None) -> None:
        """Propagate over ``dt`` s with measured body rates ``omega`` (rad/s) and velocity ``mu`` (m/s).

        Args:
            omega, mu: ``(3,)`` measured inputs, body frame.
            dt: step, s (>= 0).
            Q_psd: optional ``(6, 6)`` noise density for this step (default: the filter's).
        """
        omega = _check("omega", omega, (3,))
        mu = _check("mu", mu, (3,))
        if not dt >= 0.0:
            raise PipelineError(f"filter predict: dt must be >= 0 s, got {dt}")
        Q = self.Q_psd if Q_psd is None else _sym(_check("Q_psd", Q_psd, (6, 6)))
        G = self._noise_map()
        Phi = self._transition(omega, mu, dt)
        # P = Φ P Φᵀ + Φ G Q Gᵀ Φᵀ dt
        self.P = _sym(Phi @ (self.P + G @ Q @ G.T * dt) @ Phi.T)
        T = self.T @ lie.se3_exp(np.concatenate([omega, mu]) * dt)
        self.R, self.p = lie.project_to_so3(T[:3, :3]), T[:3, 3].copy()

    def nis(self, R_y: np.ndarray, p_y: np.ndarray, R_nu: np.ndarray | None = None, *,
            info_nu: np.ndarray | None = None) -> tuple[float, int]:
        """The normalised innovation squared of a pose measurement and its degrees of freedom,
        before :meth:`update`: ``zᵀ (P + R)⁻¹ z`` (6), or with ``info_nu`` = Λ (possibly
        singular) ``zᵀ Λ (I + P Λ)⁻¹ z`` — the same where both exist — over the rank of Λ."""
        G = self._noise_map()
        z = self._innovation(_check("R_y", R_y, (3, 3)), _check("p_y", p_y, (3,)))
        if R_nu is not None:
            S = self.P + G @ _sym(_check("R_nu", R_nu, (6, 6))) @ G.T
            return float(z @ np.linalg.solve(S, z)), 6
        Lam = G @ _sym(_check("info_nu", info_nu, (6, 6))) @ G.T
        W = Lam @ np.linalg.inv(np.eye(6) + self.P @ Lam)
        lam = np.linalg.eigvalsh(_sym(Lam))
        dof = int(np.sum(lam > 1e-9 * max(float(lam[-1]), 0.0))) if lam[-1] > 0 else 0
        return float(z @ _sym(W) @ z), dof

    def update(
        self,
        R_y: np.ndarray,
        p_y: np.ndarray,
        R_nu: np.ndarray | None = None,
        *,
        info_nu: np.ndarray | None = None,
    ) -> UpdateRecord:
        """Correct with a pose measurement; give its body-frame noise as ``R_nu`` or ``info_nu``.

        With ``R_nu``: ``K = P (P + R_w)⁻¹`` and the Joseph form. With ``info_nu`` (possibly
        singular, e.g. a degenerate ICP): ``K = P Λ (I + P Λ)⁻¹``, ``P⁺ = (I − K) P`` — the same
        gain where both exist, and no correction along directions the scan does not constrain.

        Returns:
            the :class:`UpdateRecord`, also appended to ``history`` (``keep_history``).
        """
        R_y = _check("R_y", R_y, (3, 3))
        p_y = _check("p_y", p_y, (3,))
        if (R_nu is None) == (info_nu is None):
            raise PipelineError("filter update: give exactly one of R_nu and info_nu")
        G = self._noise_map()
        z = self._innovation(R_y, p_y)
        I6 = np.eye(6)
        if R_nu is not None:
            Rw = G @ _sym(_check("R_nu", R_nu, (6, 6))) @ G.T
            K = np.linalg.solve(self.P + Rw, self.P).T  # K = P (P + R)⁻¹  (B = C = D = I)
            IK = I6 - K
            P_post = IK @ self.P @ IK.T + K @ Rw @ K.T  # Joseph form
        else:
            Lam = G @ _sym(_check("info_nu", info_nu, (6, 6))) @ G.T  # G orthogonal: G⁻ᵀ = G
            PL = self.P @ Lam
            K = np.linalg.solve((I6 + PL).T, PL.T).T  # K = P Λ (I + P Λ)⁻¹
            P_post = (I6 - K) @ self.P
        dx = K @ z
        self._apply(dx)
        self.P = _sym(P_post)
        rec = UpdateRecord(K=K, innovation=z, correction=dx, P=self.P.copy(), P_body=self.P_body())
        if self.keep_history:
            self.history.append(rec)
        return rec


class InvariantEKF(_PoseFilter):
    """Left-invariant EKF (paper §IV-B): gains independent of the estimate.

    Args:
        R, p: initial estimate of ``T_world_body``.
        P: ``(6, 6)`` initial covariance of ζ = (ζ_R, ζ_p) (equal to the body-frame convention).
        Q_psd: ``(6, 6)`` input noise density, order (ν_ω, ν_µ), body frame.
        transition: ``"expm"`` (Φ = expm(A dt), computed exactly as Ad(exp(−u dt))) or
            ``"first_order"`` (Φ = I + A dt).
    """

    def _transition(self, omega: np.ndarray, mu: np.ndarray, dt: float) -> np.ndarray:
        u = np.concatenate([omega, mu])
        if self.transition == "first_order":
            return np.eye(6) - lie.se3_ad(u) * dt  # A = −ad(u) = [[−S(ω), 0], [−S(µ), −S(ω)]]  (eq. 18)
        return lie.se3_adjoint(lie.se3_exp(-u * dt))  # expm(A dt) = Ad(exp(−u dt))

    def _noise_map(self) -> np.ndarray:
        return np.eye(6)  # B = D = I

    def _innovation(self, R_y: np.ndarray, p_y: np.ndarray) -> np.ndarray:
        # E_R = log(R̂ᵀ y_R) (≈ S⁻¹(π(R̂ᵀ y_R))), E_p = R̂ᵀ (y_p − p̂); z ≈ −ζ + ν
        return np.concatenate([lie.so3_log(self.R.T @ R_y), self.R.T @ (p_y - self.p)])

    def _apply(self, dx: np.ndarray) -> None:
        # observer (16): R̂ ← R̂ exp(L_R·E), p̂ ← p̂ + R̂ (L_p·E)
        self.p = self.p + self.R @ dx[3:]
        self.R = lie.project_to_so3(self.R @ lie.so3_exp(dx[:3]))

    def P_body(self) -> np.ndarray:
        return self.P.copy()


class MultiplicativeEKF(_PoseFilter):
    """Multiplicative EKF baseline (paper §IV-C): attitude error in the body, position in the world.

    Args:
        R, p: initial estimate of ``T_world_body``.
        P: ``(6, 6)`` initial covariance of ``(δγ, δp)`` — δp in the WORLD frame. Use
            :func:`mekf_P_from_body` to build it from a body-frame covariance.
        Q_psd: ``(6, 6)`` input noise density, order (ν_ω, ν_µ), body frame.
        transition: ``"expm"`` (Φ = expm(F dt)) or ``"first_order"`` (Φ = I + F dt).
    """

    def _transition(self, omega: np.ndarray, mu: np.ndarray, dt: float) -> np.ndarray:
        # F = [[−S(ω), 0], [−R̂ S(µ), 0]]:  dδγ/dt = −S(ω) δγ + ν_ω, dδp/dt = −R̂ S(µ) δγ + R̂ ν_µ (eq. 21)
        if self.transition == "first_order":
            F = np.zeros((6, 6))
            F[:3, :3] = -lie.hat(omega)
            F[3:, :3] = -self.R @ lie.hat(mu)
            return np.eye(6) + F * dt
        # expm(F dt) in closed form: [[exp(−S(ω)dt), 0], [−R̂ S(µ) dt J_l(−ω dt), I]],
        # since ∫₀ᵈᵗ exp(−S(ω)s) ds = dt·J_l(−ω dt) (R̂, µ held over the step)
        Phi = np.eye(6)
        Phi[:3, :3] = lie.so3_exp(-omega * dt)
        Phi[3:, :3] = -self.R @ lie.hat(mu) @ lie.so3_left_jacobian(-omega * dt) * dt
        return Phi

    def _noise_map(self) -> np.ndarray:
        return _blockdiag(np.eye(3), self.R)  # R̂ ν_µ, and δy_p = δp + R̂ ν_p

    def _innovation(self, R_y: np.ndarray, p_y: np.ndarray) -> np.ndarray:
        # δy_R = S⁻¹(π(R̂ᵀ y_R)) (log here), δy_p = y_p − p̂
        return np.concatenate([lie.so3_log(self.R.T @ R_y), p_y - self.p])

    def _apply(self, dx: np.ndarray) -> None:
        # p̂⁺ = p̂ + δp, R̂⁺ = R̂ exp(S(δγ))
        self.p = self.p + dx[3:]
        self.R = lie.project_to_so3(self.R @ lie.so3_exp(dx[:3]))

    def P_body(self) -> np.ndarray:
        J = _blockdiag(np.eye(3), self.R.T)
        return _sym(J @ self.P @ J.T)


def mekf_P_from_body(P_body: np.ndarray, R: np.ndarray) -> np.ndarray:
    """MEKF covariance ``(δγ, δp_world)`` from a body-frame one at attitude ``R`` (inverse of ``P_body``)."""
    J = _blockdiag(np.eye(3), R)
    return _sym(J @ P_body @ J.T)
