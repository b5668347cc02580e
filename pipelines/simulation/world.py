"""Indoor world geometry for the simulator: planar rectangles, ray casting, map sampling.

Every surface (floor, wall, face of a box) is a :class:`Quad`: a rectangle with a
corner ``origin`` and two orthogonal edge vectors ``u`` and ``v``; its unit
``normal`` points to the side a sensor sees (into the room for walls, out of a
box for box faces). All coordinates are metres in the ``world`` frame (z up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Quad:
    """A rectangle ``origin + a*u + b*v``, ``a, b in [0, 1]``.

    Attributes:
        origin: ``(3,)`` corner, metres, world frame.
        u: ``(3,)`` first edge vector, metres.
        v: ``(3,)`` second edge vector (orthogonal to ``u``), metres.
        normal: ``(3,)`` unit normal facing the visible side.
        name: e.g. ``"floor"``, ``"wall_x0"``, ``"box0_top"``.
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    normal: np.ndarray
    name: str

    @property
    def area_m2(self) -> float:
        return float(np.linalg.norm(self.u) * np.linalg.norm(self.v))

    def offset_m(self) -> float:
        """Plane offset ``d`` in ``normal . x = d``."""
        return float(self.normal @ self.origin)


def _quad(origin: np.ndarray, u: np.ndarray, v: np.ndarray, inside: np.ndarray, name: str) -> Quad:
    """A quad whose normal points towards the point ``inside`` (the visible side)."""
    n = np.cross(u, v)
    n = n / np.linalg.norm(n)
    centre = origin + 0.5 * (u + v)
    if n @ (inside - centre) < 0:
        n = -n
    return Quad(np.asarray(origin, float), np.asarray(u, float), np.asarray(v, float), n, name)


def _rz(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _box_faces(lo: np.ndarray, size: np.ndarray, yaw_rad: float, name: str,
               outward: bool, faces: tuple[str, ...]) -> list[Quad]:
    """Faces of a box with corner ``lo`` (before yaw about that corner) and edge lengths ``size``.

    ``outward`` normals face away from the box (a solid box); otherwise into it (a room).
    """
    R = _rz(yaw_rad)
    ex, ey, ez = (R[:, i] * size[i] for i in range(3))
    centre = lo + 0.5 * (ex + ey + ez)
    specs = {
        "x0": (lo, ey, ez), "x1": (lo + ex, ey, ez),
        "y0": (lo, ex, ez), "y1": (lo + ey, ex, ez),
        "bottom": (lo, ex, ey), "top": (lo + ez, ex, ey),
    }
    quads = []
    for key in faces:
        origin, u, v = specs[key]
        q = _quad(origin, u, v, centre, f"{name}_{key}")
        if outward:
            q = Quad(q.origin, q.u, q.v, -q.normal, q.name)
        quads.append(q)
    return quads


@dataclass(frozen=True)
class Box:
    """A solid rectangular box standing on the floor, rotated by ``yaw_rad`` about its corner.

    Attributes:
        corner_xy: ``(2,)`` corner on the floor before rotation, metres.
        size_m: ``(3,)`` length along its own x, y and height, metres.
        yaw_rad: rotation about z through ``corner_xy``.
    """

    corner_xy: tuple[float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class World:
    """A set of quads, with ray casting and surface sampling.

    Attributes:
        quads: every surface of the scene.
        bounds_lo / bounds_hi: ``(3,)`` extent of the enclosing room/corridor.
    """

    quads: tuple[Quad, ...]
    bounds_lo: np.ndarray
    bounds_hi: np.ndarray

    @property
    def area_m2(self) -> float:
        return sum(q.area_m2 for q in self.quads)

    def raycast(self, origin: np.ndarray, dirs: np.ndarray,
                chunk: int = 32768) -> tuple[np.ndarray, np.ndarray]:
        """First hit along each ray.

        Args:
            origin: ``(3,)`` ray origin, world frame, metres.
            dirs: ``(M, 3)`` ray directions (any length; ``t`` is in units of it).
            chunk: rays per vectorised block (bounds memory at ``chunk * len(quads)``).

        Returns:
            ``t`` ``(M,)`` ray parameter of the hit (``inf`` if none, so the point is
            ``origin + t * dir``) and ``quad_index`` ``(M,)`` int (``-1`` if none).
        """
        C0 = np.stack([q.origin for q in self.quads])  # (Q, 3) quad origins
        U = np.stack([q.u for q in self.quads])
        V = np.stack([q.v for q in self.quads])
        N = np.stack([q.normal for q in self.quads])
        uu = np.einsum("ij,ij->i", U, U)
        vv = np.einsum("ij,ij->i", V, V)
        num = np.einsum("ij,ij->i", C0 - origin, N)  # (Q,) n.(c - o)
        ou = np.einsum("ij,ij->i", origin - C0, U) / uu  # (Q,) local coords of the origin
        ov = np.einsum("ij,ij->i", origin - C0, V) / vv
        t_out = np.full(dirs.shape[0], np.inf)
        idx_out = np.full(dirs.shape[0], -1, dtype=np.int64)
        for s in range(0, dirs.shape[0], chunk):
            d = dirs[s:s + chunk]
            den = d @ N.T  # (m, Q)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num / den
            a = ou + t * (d @ U.T) / uu
            b = ov + t * (d @ V.T) / vv
            ok = (t > 1e-9) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1) & (den != 0)
            t = np.where(ok, t, np.inf)
            k = np.argmin(t, axis=1)
            tk = t[np.arange(t.shape[0]), k]
            t_out[s:s + chunk] = tk
            idx_out[s:s + chunk] = np.where(np.isfinite(tk), k, -1)
        return t_out, idx_out

    def normals_of(self, quad_index: np.ndarray) -> np.ndarray:
        """``(M, 3)`` unit normals of the given quads (zeros where the index is -1)."""
        N = np.vstack([np.stack([q.normal for q in self.quads]), np.zeros((1, 3))])
        return N[quad_index]

    def sample_surface(self, density_per_m2: float,
                       rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Points drawn uniformly on every quad, ``round(area * density)`` per quad.

        Returns:
            points ``(N, 3)`` and unit normals ``(N, 3)``, world frame.
        """
        pts, nrm = [], []
        for q in self.quads:
            n = int(round(q.area_m2 * density_per_m2))
            ab = rng.random((n, 2))
            pts.append(q.origin + ab[:, :1] * q.u + ab[:, 1:] * q.v)
            nrm.append(np.broadcast_to(q.normal, (n, 3)))
        return np.concatenate(pts), np.concatenate(nrm).copy()

    def distance_to_surfaces(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` distance of each point to the nearest quad (exact, rectangles clamped)."""
        best = np.full(points.shape[0], np.inf)
        for q in self.quads:
            rel = points - q.origin
            a = np.clip(rel @ q.u / (q.u @ q.u), 0.0, 1.0)
            b = np.clip(rel @ q.v / (q.v @ q.v), 0.0, 1.0)
            foot = q.origin + a[:, None] * q.u + b[:, None] * q.v
            best = np.minimum(best, np.linalg.norm(points - foot, axis=1))
        return best


def room_world(size_m: tuple[float, float, float], origin_m: tuple[float, float, float],
               boxes: tuple[Box, ...], with_ceiling: bool) -> World:
    """An axis-aligned room (floor, four walls, optional ceiling) holding solid boxes.

    Boxes rest on the floor: their bottom face is omitted (never visible).
    """
    lo = np.asarray(origin_m, float)
    size = np.asarray(size_m, float)
    room_faces = ("bottom", "x0", "x1", "y0", "y1") + (("top",) if with_ceiling else ())
    quads = _box_faces(lo, size, 0.0, "room", outward=False, faces=room_faces)
    names = {"room_bottom": "floor", "room_top": "ceiling"}
    quads = [Quad(q.origin, q.u, q.v, q.normal, names.get(q.name, q.name.replace("room_", "wall_")))
             for q in quads]
    for i, box in enumerate(boxes):
        corner = np.array([box.corner_xy[0], box.corner_xy[1], lo[2]])
        quads += _box_faces(corner, np.asarray(box.size_m, float), box.yaw_rad, f"box{i}",
                            outward=True, faces=("x0", "x1", "y0", "y1", "top"))
    return World(tuple(quads), lo, lo + size)
