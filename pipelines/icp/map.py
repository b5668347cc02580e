"""The scan-matching map: points, normals and one k-d tree per map version."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from formats.errors import PipelineError
from pipelines import lie
from pipelines.icp import kernels
from pipelines.icp.preprocess import voxel_downsample

if TYPE_CHECKING:  # SciPy's tree serves the NumPy reference only: imported when first built
    from scipy.spatial import cKDTree

KDTREE_LEAF_SIZE = 16  # measured on a 314 000-point map: builds faster than 8, searches as fast


@dataclass(frozen=True, eq=False)
class IcpMap:
    """An immutable map version; :meth:`aggregated` returns the next version.

    The k-d tree is built once, when the version is created, and reused by every scan matched
    against it.

    Attributes:
        points: ``(N, 3)`` world-frame points, m.
        normals: ``(N, 3)`` unit normals.
        version: 0 for the initial map, +1 per aggregated scan.
        kdtree: the compiled k-d tree over ``points`` (:class:`pipelines.icp.kernels.KdTree`),
            which registration and :meth:`novel_mask` search.
        kdtree_normals: ``normals`` in the tree's point order (``normals[kdtree.order]``).
        origin: ``(N,)`` the version that added each point (a map built from scans), or ``None``
            (a prior map, trusted as given).
        placement: per version, ``(T_world_body, P_body)`` of the scan that added it: the pose
            estimate it was placed at and that estimate's covariance (the filter's body-frame
            convention) — the map's own error, which every later match against it inherits.
        point_noise_m2: the mean variance of a map point along its normal from the depth noise
            of the scan that measured it (0 for a prior map), m²: every pair's residual holds it
            besides the scan point's own (``"sensor"`` covariance).
    """

    points: np.ndarray
    normals: np.ndarray
    version: int = 0
    origin: np.ndarray | None = None
    placement: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    point_noise_m2: float = 0.0
    kdtree: kernels.KdTree = field(init=False, repr=False)
    kdtree_normals: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 3 or self.points.shape != self.normals.shape:
            raise PipelineError(
                f"map: points and normals must both be (N, 3), got {self.points.shape} and {self.normals.shape}"
            )
        if self.points.shape[0] == 0:
            raise PipelineError("map: no points")
        if not (np.all(np.isfinite(self.points)) and np.all(np.isfinite(self.normals))):
            raise PipelineError("map: points or normals hold NaN or inf")
        object.__setattr__(self, "points", np.ascontiguousarray(self.points, dtype=np.float64))
        object.__setattr__(self, "normals", np.ascontiguousarray(self.normals, dtype=np.float64))
        if self.origin is not None and self.origin.shape != (self.points.shape[0],):
            raise PipelineError(f"map: origin must be ({self.points.shape[0]},), got {self.origin.shape}")
        object.__setattr__(self, "kdtree", kernels.kdtree_build(self.points, KDTREE_LEAF_SIZE))
        object.__setattr__(self, "kdtree_normals", self.normals[self.kdtree.order])

    @cached_property
    def tree(self) -> cKDTree:
        """SciPy's ``cKDTree`` over ``points``, built on first use (the NumPy reference path of
        registration and :meth:`novel_mask` searches it)."""
        from scipy.spatial import cKDTree

        return cKDTree(self.points, balanced_tree=False, compact_nodes=False)

    @classmethod
    def from_points(cls, points_world: np.ndarray, normals_world: np.ndarray, voxel_m: float,
                    placement: tuple[np.ndarray, np.ndarray] | None = None,
                    point_noise_m2: float = 0.0) -> IcpMap:
        """Version 0 from a prior map or the first scan placed at the initial pose (voxel-averaged);
        ``placement`` and ``point_noise_m2``: that pose, its covariance and the scan's mean point
        variance, for a map built from a scan."""
        pts, nrm = voxel_downsample(np.asarray(points_world, float), np.asarray(normals_world, float), voxel_m)
        assert nrm is not None
        if placement is None:
            return cls(pts, nrm, 0)
        return cls(pts, nrm, 0, np.zeros(pts.shape[0], dtype=np.int64), (placement,),
                   float(point_noise_m2))

    def placement_covariance(self, points_world: np.ndarray, T_world_body: np.ndarray
                             ) -> np.ndarray | None:
        """The map's own error as a covariance of a pose measured against it (``None`` for a
        prior map), in the filters' body-frame convention (``R = R̂ exp(φ)``, ``p = p̂ + R̂ ρ``).

        Points added at the estimate ``(R_k, p_k)`` with covariance ``P_k`` are off by that
        estimate's error, ``δθ = R_k φ_k``, ``δp = R_k ρ_k`` in the world; a scan registered
        against them at ``(R, p)`` inherits the same world error, rotated about ``p_k``:
        ``ν_R = Rᵀ δθ``, ``ν_p = Rᵀ (δp − S(p − p_k) δθ)``. The versions the scan's points
        (``points_world``, registered) fall on are weighted by their share ``f_k``:
        ``Σ = Σ_k f_k J_k P_k J_kᵀ`` (the versions' errors are correlated along the chain of
        scans that built them; the weighted mean does not pretend they average out).
        """
        f = self.placement_fractions(points_world)
        if f.shape[0] == 0 or len(self.placement) != f.shape[0]:
            return None
        R, p = T_world_body[:3, :3], T_world_body[:3, 3]
        S = np.zeros((6, 6))
        for f_k, (T_k, P_k) in zip(f, self.placement, strict=True):
            if f_k == 0.0:
                continue
            R_k, p_k = T_k[:3, :3], T_k[:3, 3]
            J = np.zeros((6, 6))
            J[:3, :3] = J[3:, 3:] = R.T @ R_k
            J[3:, :3] = -R.T @ lie.hat(p - p_k) @ R_k
            S += f_k * (J @ P_k @ J.T)
        return 0.5 * (S + S.T)

    def placement_fractions(self, points_world: np.ndarray) -> np.ndarray:
        """``(version + 1,)`` the fraction of ``points_world`` whose nearest map point each
        version added (empty for a prior map)."""
        if self.origin is None or points_world.shape[0] == 0:
            return np.zeros(0)
        _, idx = self.tree.query(np.ascontiguousarray(points_world, dtype=np.float64), k=1)
        counts = np.bincount(self.origin[idx], minlength=self.version + 1)
        return counts / counts.sum()

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def novel_mask(self, points_world: np.ndarray, novelty_distance_m: float, workers: int = -1,
                   *, compiled: bool = True) -> np.ndarray:
        """``(M,)`` True for scan points with no map point closer than ``novelty_distance_m``
        (``compiled=False``: SciPy's tree, ``workers`` threads; the compiled search is one
        thread)."""
        x = np.ascontiguousarray(points_world, dtype=np.float64).reshape(-1, 3)
        if compiled:
            return ~kernels.kdtree_has_within(self.kdtree, x, float(novelty_distance_m))
        d, _ = self.tree.query(x, k=1, distance_upper_bound=novelty_distance_m, workers=workers)
        return ~np.isfinite(d)

    def aggregated(
        self,
        points_world: np.ndarray,
        normals_world: np.ndarray,
        *,
        novelty_distance_m: float,
        novelty_fraction: float,
        voxel_m: float,
        workers: int = -1,
        placement: tuple[np.ndarray, np.ndarray] | None = None,
        point_noise_m2: float = 0.0,
    ) -> IcpMap:
        """The next map version if the scan holds enough novel content, else ``self``.

        A scan point is novel when no map point lies within ``novelty_distance_m``; when the novel
        fraction of the (registered, world-frame) scan exceeds ``novelty_fraction``, its novel points,
        voxel-averaged at ``voxel_m``, are appended and a new tree is built (version + 1).

        Args:
            points_world, normals_world: ``(M, 3)`` registered scan points and unit normals.
            placement: the scan's pose estimate and its covariance (kept when the map has an
                ``origin``).
            point_noise_m2: the scan's mean point variance (averaged into the map's, by points).
        """
        if points_world.shape[0] == 0:
            return self
        novel = self.novel_mask(points_world, novelty_distance_m, workers)
        if novel.mean() <= novelty_fraction:
            return self
        pts, nrm = voxel_downsample(points_world[novel], normals_world[novel], voxel_m)
        assert nrm is not None
        origin, kept, noise = None, self.placement, self.point_noise_m2
        if self.origin is not None and placement is not None:
            origin = np.concatenate([self.origin, np.full(pts.shape[0], self.version + 1)])
            kept = (*self.placement, placement)
            n_old = len(self)
            noise = (n_old * self.point_noise_m2 + pts.shape[0] * point_noise_m2) / (n_old + pts.shape[0])
        return IcpMap(np.vstack([self.points, pts]), np.vstack([self.normals, nrm]), self.version + 1,
                      origin, kept, float(noise))
