"""Kinect-style structured-light depth camera model.

Pinhole camera in optical convention (z forward, x right, y down). A depth frame is
made in four steps:

1. ray cast every pixel into the :class:`~pipelines.simulation.world.World`
   (true depth ``z`` along the optical axis);
2. holes: no return outside ``[min_range_m, max_range_m]``, at grazing incidence
   (angle between ray and surface normal above ``max_incidence_deg``) and at depth
   edges (a 4-neighbour on another surface has a true depth differing by more than
   ``max(edge_jump_m, edge_jump_rel * z)``; both pixels, dilated to ``edge_hole_px``);
3. random noise in inverse depth (disparity): ``q = 1/z + n``, ``n ~ N(0, sigma_q)``,
   which gives ``sigma_z ~= sigma_q * z**2`` (the quadratic growth measured by
   Khoshelham & Oude Elberink 2012, Sensors 12(2), their eq. 9: sigma_z = (m / f b) z**2 sigma_d);
4. disparity quantisation: ``q`` is rounded to multiples of ``disparity_step_per_m``,
   so the depth resolution is ``dz ~= step * z**2`` (1 cm at 2 m for 2.5e-3 1/m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipelines.simulation.world import World


@dataclass(frozen=True)
class KinectModel:
    """Parameters of the depth camera (defaults: Kinect v1 as in Barczyk et al. 2015 and its ref. [21]).

    Attributes:
        width_px / height_px: image size; the field of view is kept for any size.
        hfov_deg / vfov_deg: 57 x 43 degrees.
        min_range_m / max_range_m: 0.5 - 5 m (depth along the optical axis).
        sigma_q_per_m: random inverse-depth noise; sigma_z = 1.43e-3 z**2 (m, z in m).
        disparity_step_per_m: inverse-depth quantum; 0 disables quantisation.
        max_incidence_deg: grazing limit (80 degrees).
        edge_jump_m / edge_jump_rel: depth-edge threshold, absolute and relative to z.
        edge_hole_px: dilation of the edge mask (pixels).
    """

    width_px: int = 640
    height_px: int = 480
    hfov_deg: float = 57.0
    vfov_deg: float = 43.0
    min_range_m: float = 0.5
    max_range_m: float = 5.0
    sigma_q_per_m: float = 1.43e-3
    disparity_step_per_m: float = 2.5e-3
    max_incidence_deg: float = 80.0
    edge_jump_m: float = 0.05
    edge_jump_rel: float = 0.04
    edge_hole_px: int = 1

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` intrinsics; focal lengths from the field of view, centre at the middle."""
        fx = 0.5 * self.width_px / np.tan(np.deg2rad(self.hfov_deg) / 2)
        fy = 0.5 * self.height_px / np.tan(np.deg2rad(self.vfov_deg) / 2)
        return np.array([[fx, 0.0, (self.width_px - 1) / 2],
                         [0.0, fy, (self.height_px - 1) / 2],
                         [0.0, 0.0, 1.0]])

    def pixel_rays(self) -> np.ndarray:
        """``(H, W, 3)`` ray directions in the optical frame with unit z (so t == depth z)."""
        K = self.K
        u, v = np.meshgrid(np.arange(self.width_px, dtype=float),
                           np.arange(self.height_px, dtype=float))
        return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)

    def true_depth(self, world: World, R_world_cam: np.ndarray,
                   p_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free depth ``z`` ``(H, W)`` (inf if no surface), ``cos`` of incidence
        ``(H, W)`` and the index of the hit quad ``(H, W)`` int (-1 if none)."""
        rays = self.pixel_rays().reshape(-1, 3)
        d_world = rays @ R_world_cam.T
        t, idx = world.raycast(p_world_cam, d_world)
        n = world.normals_of(idx)
        cos_inc = np.abs(np.einsum("ij,ij->i", n, d_world)) / np.linalg.norm(d_world, axis=1)
        shape = (self.height_px, self.width_px)
        return t.reshape(shape), cos_inc.reshape(shape), idx.reshape(shape)

    def holes(self, z: np.ndarray, cos_inc: np.ndarray,
              surface: np.ndarray | None = None) -> np.ndarray:
        """``(H, W)`` bool: pixels without a return (range, grazing angle, depth edges).

        With ``surface`` (quad index per pixel) an edge needs the two pixels on
        different surfaces, so a slanted floor is never mistaken for an edge.
        """
        bad = ~np.isfinite(z) | (z < self.min_range_m) | (z > self.max_range_m)
        bad |= cos_inc < np.cos(np.deg2rad(self.max_incidence_deg))
        zf = np.where(np.isfinite(z), z, 1e6)
        edge = np.zeros_like(bad)
        for axis in (0, 1):
            jump = np.abs(np.diff(zf, axis=axis))
            zmin = np.minimum(np.delete(zf, 0, axis), np.delete(zf, -1, axis))
            e = jump > np.maximum(self.edge_jump_m, self.edge_jump_rel * zmin)
            if surface is not None:
                e &= np.diff(surface, axis=axis) != 0
            # both sides of an edge lose the projected pattern (occlusion by the projector)
            pad_lo = [(0, 0), (0, 0)]
            pad_hi = [(0, 0), (0, 0)]
            pad_lo[axis] = (1, 0)
            pad_hi[axis] = (0, 1)
            edge |= np.pad(e, pad_lo) | np.pad(e, pad_hi)
        for _ in range(self.edge_hole_px - 1):
            grown = edge.copy()
            grown[1:] |= edge[:-1]
            grown[:-1] |= edge[1:]
            grown[:, 1:] |= edge[:, :-1]
            grown[:, :-1] |= edge[:, 1:]
            edge = grown
        return bad | edge

    def measure(self, z_true: np.ndarray, cos_inc: np.ndarray, rng: np.random.Generator | None,
                *, surface: np.ndarray | None = None, noise: bool = True,
                quantise: bool = True, holes: bool = True) -> np.ndarray:
        """Measured depth ``(H, W)`` float32 metres, NaN for holes.

        Args:
            z_true: ``(H, W)`` true depth (inf where no surface).
            cos_inc: ``(H, W)`` cosine of the incidence angle.
            surface: ``(H, W)`` quad index per pixel (see :meth:`holes`).
            rng: noise source (needed if ``noise``).
            noise / quantise / holes: switch the model steps off for tests.
        """
        mask = self.holes(z_true, cos_inc, surface) if holes else ~np.isfinite(z_true)
        with np.errstate(divide="ignore"):
            q = 1.0 / z_true  # inverse depth ("disparity" up to the factor f b)
        if noise:
            assert rng is not None
            q = q + rng.normal(0.0, self.sigma_q_per_m, size=q.shape)
        if quantise and self.disparity_step_per_m > 0:
            q = np.round(q / self.disparity_step_per_m) * self.disparity_step_per_m
        with np.errstate(divide="ignore"):
            z = np.where(q > 0, 1.0 / np.where(q > 0, q, 1.0), np.inf)
        z = np.where(mask | ~np.isfinite(z), np.nan, z)
        return z.astype(np.float32)

    def points(self, depth_m: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` float32 points in the optical frame (NaN where depth is NaN)."""
        return (self.pixel_rays() * depth_m[..., None]).astype(np.float32)
