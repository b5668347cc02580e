"""Local submaps, the base-frame chain and loop closing (Berrabah et al. 2011, §4.4, eq. 22-26).

Local maps. At a key instant ``t_k`` a new local map ``M_k`` starts with base reference
``B_k = x_{t_k} = [x, y, z, ψ]``, the robot pose then (k = 0, 1, ...). The key-instant rule:
start a new map when its feature count ``n_k > Th⁻`` and a scene cut is detected, or when
``n_k >= Th⁺``. The paper gives ``Th⁺ = 60`` (its experiment); it names but does not give
``Th⁻``: we take ``Th⁻ = 20`` (a third of Th⁺), so a scene cut never leaves a map with fewer
than ~20 features to localise against later.

Base-frame chain (eq. 22-24). ``T^i_{i−1}`` is base ``B_i`` expressed in ``B_{i−1}``: rotation
``Rz(ψ_i − ψ_{i−1})`` (planar: bases carry yaw only) and translation
``Rz(ψ_{i−1})ᵀ (p_i − p_{i−1})`` (z included), as a 4x4 homogeneous matrix (eq. 24);
``T^k_0 = T^1_0 T^2_1 … T^k_{k−1}`` (eq. 23), and the global map is the list of bases
``x^k`` in ``B_0`` (eq. 22, ``x^0 = 0``). ``T_G_B0`` takes them to G.

Where the landmarks live. While its map is current, a landmark is estimated in G (§4.1:
"features are represented ... in the local world coordinate system G"), with the full
covariance of robot, bias, bases and map. The bases themselves are states of the EKF
(:meth:`~pipelines.gps_slam.vslam.ekf.VslamEkf.add_base`: a clone of the robot pose at the key
instant that is never removed), so the chain of eq. 22-24 and every base's correlation with
the robot and the GPS bias are kept exactly. A frozen map stores its landmarks in the frame of
its own base, ``m^B = Rz(ψ_B)ᵀ (m − p_B)``, with their joint covariance in that frame
(:meth:`~pipelines.gps_slam.vslam.ekf.VslamEkf.remove_landmarks_local`): what the map knows
of the place around its base, without the base's own error, which stays in the EKF. The
paper's fusion (eq. 26) transforms ``M_j`` into the frame of ``M_i`` with the relative transform
``(T^i_0)⁻¹ T^j_0`` and fuses the two; here ``M_j``'s landmarks re-enter the EKF through their
base (``m = p_Bj + Rz(ψ_Bj) m^B``, cross-covariance ``J_B P_Bj·``,
:meth:`~pipelines.gps_slam.vslam.ekf.VslamEkf.insert_landmarks_local`), and the feature updates
that match current observations against them correct the robot, ``B_j``, ``M_i`` and the GPS
bias through the EKF's correlations — the map ``M_{i+j}``. The one approximation is the
dropped cross-covariance of a stored map's local coordinates with the rest of the state
(conditionally independent local maps, Piniés & Tardós 2008): it is small when a map was built
from poses near its base, and the robot's error that an old map shares with the robot now —
the error of its base — is no longer counted twice. Each stored map also keeps its landmarks
in G (``landmarks``, ``landmark_cov``: through its base, refreshed by
:meth:`SubmapManager.sync`) for association and the outputs.

Bookkeeping. Each landmark id belongs to the submap that first mapped it. While an older map
is fused, its landmarks sit in the EKF; when a new map starts (or when another old map is
fused) they go back, updated, to the submap they belong to. So a submap keeps describing the
place around its base, and the EKF holds at most the current map plus one older one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from formats.errors import PipelineError
from pipelines.gps_slam.vslam.ekf import VslamEkf, wrap_angle

TH_PLUS = 60  # Th⁺: features per local map (the paper's experiment)
TH_MINUS = 20  # Th⁻: our choice (the paper gives none)
REASONS = ("start", "th_plus", "scene_cut")


@dataclass
class Submap:
    """One local map ``M_k``.

    Attributes:
        id: k (the order of creation; ids are consecutive).
        base: ``B_k = [x, y, z, ψ]`` in G at the key instant; ``base_cov`` its (4, 4) covariance.
        parent: the previous map's id (None for M_0).
        start_ns, end_ns: key instant that started it, and the one that froze it (None: current).
        reason: ``"start"``, ``"th_plus"`` or ``"scene_cut"`` (why it was started).
        landmark_ids: ``(K,)`` ids of its stored landmarks; ``landmarks_local`` ``(K, 3)``
            XYZ in the frame of its base and ``landmark_cov_local`` ``(3K, 3K)`` their joint
            covariance there; ``landmarks``, ``landmark_cov``: the same in G through the base's
            estimate (its uncertainty included), as of the last :meth:`SubmapManager.sync`.
        feature_count: landmarks it held when last frozen.
    """

    id: int
    base: np.ndarray
    base_cov: np.ndarray
    parent: int | None
    start_ns: int
    end_ns: int | None = None
    reason: str = "start"
    landmark_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    landmarks: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    landmark_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    landmarks_local: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    landmark_cov_local: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    feature_count: int = 0


@dataclass(frozen=True)
class LoopClosure:
    """A fusion of the current map with an older one (eq. 26).

    Attributes:
        t_ns: when.
        current: the current map's id; ``matched``: the older map's id.
        landmarks_matched: observations of the older map's landmarks the update accepted.
        correction: ``(3,)`` ``(Δx, Δy, Δψ)`` the update moved the robot by (m, m, rad).
    """

    t_ns: int
    current: int
    matched: int
    landmarks_matched: int
    correction: np.ndarray


# --- base-frame chain (eq. 22-24) ------------------------------------------------------------
def base_matrix(base: Sequence[float]) -> np.ndarray:
    """``(4, 4)`` pose of a base ``[x, y, z, ψ]`` (yaw only) in its parent frame."""
    x, y, z, psi = (float(a) for a in base)
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])


def base_from_matrix(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`base_matrix`: ``[x, y, z, ψ]`` (ψ wrapped)."""
    return np.array([T[0, 3], T[1, 3], T[2, 3], math.atan2(T[1, 0], T[0, 0])])


def relative_transform(base_prev: Sequence[float], base_next: Sequence[float]) -> np.ndarray:
    """``T^i_{i−1}`` (eq. 24): base ``B_i`` expressed in ``B_{i−1}``."""
    a, b = np.asarray(base_prev, float), np.asarray(base_next, float)
    c, s = math.cos(a[3]), math.sin(a[3])
    d = b[:3] - a[:3]
    t = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])  # Rz(ψ_{i−1})ᵀ (p_i − p_{i−1})
    return base_matrix([t[0], t[1], t[2], wrap_angle(b[3] - a[3])])


def compose_chain(relative: Iterable[np.ndarray]) -> list[np.ndarray]:
    """``[T^0_0 = I, T^1_0, …, T^k_0]`` with ``T^k_0 = T^1_0 T^2_1 … T^k_{k−1}`` (eq. 23)."""
    out = [np.eye(4)]
    for T in relative:
        out.append(out[-1] @ np.asarray(T, float))
    return out


def bases_in_b0(bases: np.ndarray) -> np.ndarray:
    """``(K, 4)`` bases ``x^k`` in ``B_0`` (eq. 22, ``x^0 = 0``) through the chain of
    :func:`relative_transform` between consecutive bases (``bases`` in G, ``(K, 4)``)."""
    B = np.asarray(bases, float).reshape(-1, 4)
    rel = [relative_transform(B[i - 1], B[i]) for i in range(1, len(B))]
    return np.array([base_from_matrix(T) for T in compose_chain(rel)]).reshape(-1, 4)


def bases_in_g(bases_b0: np.ndarray, base0_g: Sequence[float]) -> np.ndarray:
    """``(K, 4)`` bases in G from their values in ``B_0`` and ``B_0`` in G (``T_G_B0 T^k_0``)."""
    T0 = base_matrix(base0_g)
    return np.array([base_from_matrix(T0 @ base_matrix(b))
                     for b in np.asarray(bases_b0, float).reshape(-1, 4)]).reshape(-1, 4)


def to_base_frame(points: np.ndarray, cov: np.ndarray,
                  base: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """XYZ points ``(K, 3)`` in G and their ``(3K, 3K)`` covariance, expressed in the base
    frame ``B`` (the base taken as exact): ``m^B = Rz(ψ)ᵀ (m − p_B)``."""
    T = base_matrix(base)
    R, p = T[:3, :3], T[:3, 3]
    pts = np.asarray(points, float).reshape(-1, 3)
    K = len(pts)
    Rt = np.kron(np.eye(K), R.T)
    return (pts - p) @ R, Rt @ np.asarray(cov, float) @ Rt.T


# --- the key-instant rule and the nearest base -----------------------------------------------
def key_instant(n_k: int, scene_cut: bool, th_minus: int = TH_MINUS,
                th_plus: int = TH_PLUS) -> str | None:
    """§4.4: ``"th_plus"`` if ``n_k >= Th⁺``, ``"scene_cut"`` if ``n_k > Th⁻`` and a scene cut
    was detected, else None (keep the current map)."""
    if n_k >= th_plus:
        return "th_plus"
    if scene_cut and n_k > th_minus:
        return "scene_cut"
    return None


def nearest_base(position: Sequence[float], bases: np.ndarray) -> int:
    """Eq. 25: ``argmin_i ‖x_t − x^i‖`` over the base positions ``(K, ≥3)`` (any common frame)."""
    B = np.asarray(bases, float)
    if B.ndim != 2 or len(B) == 0:
        raise PipelineError("submaps: no base to choose from")
    B = B[:, :3]
    return int(np.argmin(np.linalg.norm(B - np.asarray(position, float)[:3], axis=1)))


# --- the manager -----------------------------------------------------------------------------
class SubmapManager:
    """The list of local maps, the current one, and the fusion with older ones.

    Args:
        th_plus, th_minus: Th⁺ and Th⁻ of the key-instant rule.
        max_bases: at most this many bases stay in the EKF (each adds 4 states, and the update
            costs O(n²)); beyond it the base of the frozen map with the nearest other base
            (the most redundant place) is marginalised out, and that map is retired: kept for
            the outputs as it was, no longer tried for a loop closure.
    """

    def __init__(self, th_plus: int = TH_PLUS, th_minus: int = TH_MINUS,
                 max_bases: int = 10**9) -> None:
        if not 0 <= th_minus < th_plus:
            raise PipelineError(f"submaps: need 0 <= Th- < Th+, got {th_minus}, {th_plus}")
        self.th_plus, self.th_minus = int(th_plus), int(th_minus)
        self.submaps: list[Submap] = []
        self.closures: list[LoopClosure] = []
        self._owner: dict[int, int] = {}  # landmark id -> submap that mapped it
        self._loaded: set[int] = set()  # older submaps whose landmarks are in the EKF now
        if max_bases < 2:
            raise PipelineError(f"submaps: max_bases must be at least 2, got {max_bases}")
        self.max_bases = int(max_bases)
        self.retired: set[int] = set()  # maps whose base left the EKF (no more loop closures)

    @property
    def current(self) -> Submap:
        if not self.submaps:
            raise PipelineError("submaps: no local map started yet")
        return self.submaps[-1]

    @property
    def loaded(self) -> frozenset[int]:
        """Older submaps whose landmarks are in the EKF (fused with the current map)."""
        return frozenset(self._loaded)

    def owner(self, lm_id: int) -> int:
        """The submap a landmark belongs to (unknown ids: the current map's)."""
        return self._owner.get(int(lm_id), self.current.id)

    def current_ids(self, ekf: VslamEkf) -> list[int]:
        """The EKF landmarks of the current map (not those of fused older maps)."""
        cur = self.current.id
        return [i for i in ekf.ids if self._owner.get(i, cur) == cur]

    def feature_count(self, ekf: VslamEkf) -> int:
        """``n_k``: landmarks of the current map in the EKF."""
        return len(self.current_ids(ekf))

    def key_instant(self, ekf: VslamEkf, scene_cut: bool = False) -> str | None:
        """:func:`key_instant` for the current map."""
        return key_instant(self.feature_count(ekf), scene_cut, self.th_minus, self.th_plus)

    def start_new(self, ekf: VslamEkf, t_ns: int, reason: str) -> Submap:
        """Start local map ``M_{k+1}`` with base ``B_{k+1}`` = the current pose.

        Every landmark in the EKF is frozen out of it into the submap it belongs to (the
        current map's into the current map, a fused older map's back into that map, updated).
        ``reason`` is ``"start"`` for the first map, else ``"th_plus"`` or ``"scene_cut"``.
        """
        if reason not in REASONS:
            raise PipelineError(f"submaps: reason must be one of {REASONS}, got {reason!r}")
        if (reason == "start") != (not self.submaps):
            raise PipelineError("submaps: 'start' is the reason of the first map and only of it")
        parent = None
        if self.submaps:
            cur = self.current
            n_cur = self.feature_count(ekf)
            self._freeze(ekf, [i for i in ekf.ids])
            cur.end_ns = int(t_ns)
            cur.feature_count = n_cur
            parent = cur.id
        sm = Submap(len(self.submaps), ekf.pose, ekf.P_pose, parent, int(t_ns), reason=reason)
        ekf.add_base(sm.id)
        self.submaps.append(sm)
        if len(ekf.base_ids) > self.max_bases:
            self._retire_one(ekf)
        return sm

    def _retire_one(self, ekf: VslamEkf) -> None:
        """Marginalise the base of the frozen, unloaded map whose base is nearest another
        base (ties: the older), after a last refresh of its landmarks in G."""
        cand = [i for i in ekf.base_ids if i != self.current.id and i not in self._loaded]
        if not cand:
            return
        ids = list(ekf.base_ids)
        B = np.array([ekf.base(i)[:2] for i in ids])
        D = np.linalg.norm(B[:, None] - B[None], axis=2) + np.diag(np.full(len(ids), np.inf))
        gap = dict(zip(ids, D.min(axis=1).tolist()))
        victim = min(cand, key=lambda i: (gap[i], i))
        self._refresh(ekf, self.submaps[victim])
        ekf.remove_base(victim)
        self.retired.add(victim)

    def _freeze(self, ekf: VslamEkf, ids: list[int]) -> None:
        """Remove ``ids`` from the EKF and store each in its own submap, in the frame of that
        map's base (replacing what that submap stored for its landmarks in the EKF)."""
        if not ids:
            return
        cur = self.current.id
        owners = np.array([self._owner.get(int(i), cur) for i in ids])
        for sid in np.unique(owners):
            sm = self.submaps[int(sid)]
            rem = ekf.remove_landmarks_local([ids[k] for k in np.flatnonzero(owners == sid)],
                                             sm.id)
            sm.landmark_ids = rem.ids.copy()
            sm.landmarks_local, sm.landmark_cov_local = rem.xyz.copy(), rem.cov.copy()
            self._refresh(ekf, sm)
            for i in sm.landmark_ids:
                self._owner[int(i)] = sm.id
            self._loaded.discard(int(sid))

    @staticmethod
    def _refresh(ekf: VslamEkf, sm: Submap, landmarks: bool = True) -> None:
        sm.base, sm.base_cov = ekf.base(sm.id), ekf.base_cov(sm.id)
        if landmarks and len(sm.landmark_ids):
            sm.landmarks, sm.landmark_cov = ekf.stored_in_g(sm.landmarks_local,
                                                            sm.landmark_cov_local, sm.id)

    def sync(self, ekf: VslamEkf, landmarks: bool = True) -> None:
        """Bring every map's base (and, with ``landmarks``, its stored landmarks in G) up to the
        EKF's current estimate of its base."""
        for sm in self.submaps:
            if sm.id not in self.retired:  # else as it was when its base left the EKF
                self._refresh(ekf, sm, landmarks)

    def release(self, ekf: VslamEkf, submap_id: int) -> None:
        """Freeze a fused older map's landmarks back out of the EKF into it."""
        ids = [i for i in ekf.ids if self._owner.get(i) == submap_id]
        self._freeze(ekf, ids)
        self._loaded.discard(int(submap_id))

    def bases(self) -> np.ndarray:
        """``(K, 4)`` bases in G, in map order."""
        return np.array([s.base for s in self.submaps]).reshape(-1, 4)

    def chain(self) -> list[np.ndarray]:
        """``[T^0_0, …, T^k_0]`` (eq. 23) of the current list."""
        B = self.bases()
        return compose_chain(relative_transform(B[i - 1], B[i]) for i in range(1, len(B)))

    def bases_in_b0(self) -> np.ndarray:
        return bases_in_b0(self.bases())

    def nearest(self, position: Sequence[float], exclude: Iterable[int] = ()) -> int | None:
        """Eq. 25 over the maps not in ``exclude`` (None if none is left)."""
        ex = set(exclude)
        cand = [s.id for s in self.submaps if s.id not in ex]
        if not cand:
            return None
        return cand[nearest_base(position, np.array([self.submaps[i].base for i in cand]))]

    def fuse(self, ekf: VslamEkf, submap_id: int, t_ns: int,
             update: Callable[[np.ndarray], int] | None = None,
             release_others: bool = True) -> LoopClosure:
        """Close a loop with the older map ``submap_id`` (eq. 26).

        Its stored landmarks go back into the EKF under their own ids, as XYZ in G through its
        base (:meth:`~pipelines.gps_slam.vslam.ekf.VslamEkf.insert_landmarks_local`: the
        base's cross-covariance with the robot kept); ``update(ids)``, if given, then runs the feature
        update(s) against them and returns how many observations it accepted. The record
        holds the robot's ``(Δx, Δy, Δψ)`` across that update. With ``release_others``, other
        older maps fused before are frozen back out first.
        """
        sid = int(submap_id)
        if not 0 <= sid < len(self.submaps) or sid == self.current.id:
            raise PipelineError(f"submaps: cannot fuse map {submap_id} (current is "
                                f"{self.current.id}, {len(self.submaps)} maps)")
        if sid in self._loaded:
            raise PipelineError(f"submaps: map {sid} is already fused into the current map")
        if sid in self.retired:
            raise PipelineError(f"submaps: map {sid} is retired (its base left the EKF)")
        if release_others:
            for other in sorted(self._loaded):
                self.release(ekf, other)
        sm = self.submaps[sid]
        before = ekf.pose
        ids = ekf.insert_landmarks_local(sm.landmarks_local, sm.landmark_cov_local, sid,
                                         ids=sm.landmark_ids)
        self._loaded.add(sid)
        matched = int(update(ids)) if update is not None else 0
        after = ekf.pose
        corr = np.array([after[0] - before[0], after[1] - before[1],
                         wrap_angle(after[3] - before[3])])
        rec = LoopClosure(int(t_ns), self.current.id, sid, matched, corr)
        self.closures.append(rec)
        return rec
