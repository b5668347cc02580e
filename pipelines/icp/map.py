"""The scan-matching map: points, normals and one k-d tree per map version."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from formats.errors import PipelineError
from pipelines.icp.preprocess import voxel_downsample


@dataclass(frozen=True, eq=False)
class IcpMap:
    """An immutable map version; :meth:`aggregated` returns the next version.

    The k-d tree is built once, when the version is created, and reused by every scan matched
    against it.

    Attributes:
        points: ``(N, 3)`` world-frame points, m.
        normals: ``(N, 3)`` unit normals.
        version: 0 for the initial map, +1 per aggregated scan.
        tree: ``cKDTree`` over ``points``.
    """

    points: np.ndarray
    normals: np.ndarray
    version: int = 0
    tree: cKDTree = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 3 or self.points.shape != self.normals.shape:
            raise PipelineError(
                f"map: points and normals must both be (N, 3), got {self.points.shape} and {self.normals.shape}"
            )
        if self.points.shape[0] == 0:
            raise PipelineError("map: no points")
        if not (np.all(np.isfinite(self.points)) and np.all(np.isfinite(self.normals))):
            raise PipelineError("map: points or normals hold NaN or inf")
        object.__setattr__(self, "tree", cKDTree(self.points, balanced_tree=False, compact_nodes=False))

    @classmethod
    def from_points(cls, points_world: np.ndarray, normals_world: np.ndarray, voxel_m: float) -> IcpMap:
        """Version 0 from a prior map or the first scan placed at the initial pose (voxel-averaged)."""
        pts, nrm = voxel_downsample(np.asarray(points_world, float), np.asarray(normals_world, float), voxel_m)
        assert nrm is not None
        return cls(pts, nrm, 0)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def novel_mask(self, points_world: np.ndarray, novelty_distance_m: float, workers: int = -1) -> np.ndarray:
        """``(M,)`` True for scan points farther than ``novelty_distance_m`` from every map point."""
        d, _ = self.tree.query(points_world, k=1, distance_upper_bound=novelty_distance_m, workers=workers)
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
    ) -> IcpMap:
        """The next map version if the scan holds enough novel content, else ``self``.

        A scan point is novel when no map point lies within ``novelty_distance_m``; when the novel
        fraction of the (registered, world-frame) scan exceeds ``novelty_fraction``, its novel points,
        voxel-averaged at ``voxel_m``, are appended and a new tree is built (version + 1).

        Args:
            points_world, normals_world: ``(M, 3)`` registered scan points and unit normals.
        """
        if points_world.shape[0] == 0:
            return self
        novel = self.novel_mask(points_world, novelty_distance_m, workers)
        if novel.mean() <= novelty_fraction:
            return self
        pts, nrm = voxel_downsample(points_world[novel], normals_world[novel], voxel_m)
        assert nrm is not None
        return IcpMap(np.vstack([self.points, pts]), np.vstack([self.normals, nrm]), self.version + 1)
