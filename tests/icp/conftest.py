"""Synthetic planar scenes with exact normals for the ICP tests (world frame, metres)."""

from __future__ import annotations

import types

import numpy as np
import pytest

# A rectangle: corner, two edge vectors; its normal is u × v (normalised).
Rect = tuple[np.ndarray, np.ndarray, np.ndarray]


def _r(o: list[float], u: list[float], v: list[float]) -> Rect:
    return np.array(o, float), np.array(u, float), np.array(v, float)


def box(lo: list[float], size: list[float]) -> list[Rect]:
    """The five visible faces (no bottom) of an axis-aligned box (normal signs arbitrary)."""
    x, y, z = lo
    sx, sy, sz = size
    return [
        _r([x, y, z + sz], [sx, 0, 0], [0, sy, 0]),  # top, +z
        _r([x, y, z], [0, sy, 0], [0, 0, sz]),
        _r([x + sx, y, z], [0, sy, 0], [0, 0, sz]),
        _r([x, y, z], [sx, 0, 0], [0, 0, sz]),
        _r([x, y + sy, z], [sx, 0, 0], [0, 0, sz]),
    ]


def room_with_boxes() -> list[Rect]:
    """A 4 m × 4 m × 2.5 m room (floor and four walls) with three boxes: well conditioned."""
    rects = [
        _r([0, 0, 0], [4, 0, 0], [0, 4, 0]),  # floor
        _r([0, 0, 0], [0, 4, 0], [0, 0, 2.5]),  # wall x=0
        _r([4, 0, 0], [0, 4, 0], [0, 0, 2.5]),  # wall x=4
        _r([0, 0, 0], [4, 0, 0], [0, 0, 2.5]),  # wall y=0
        _r([0, 4, 0], [4, 0, 0], [0, 0, 2.5]),  # wall y=4
    ]
    rects += box([0.6, 0.7, 0.0], [0.5, 0.4, 0.6])
    rects += box([2.9, 1.0, 0.0], [0.4, 0.7, 0.9])
    rects += box([1.5, 3.0, 0.0], [0.8, 0.5, 0.4])
    return rects


def corridor() -> list[Rect]:
    """Two parallel walls (y = 0 and y = 2) and a floor, 30 m long along x: x is unobservable."""
    return [
        _r([-15, 0, 0], [30, 0, 0], [0, 2, 0]),
        _r([-15, 0, 0], [30, 0, 0], [0, 0, 2.5]),
        _r([-15, 2, 0], [30, 0, 0], [0, 0, 2.5]),
    ]


def single_plane() -> list[Rect]:
    """A 6 m × 6 m floor: only z, roll and pitch are observable."""
    return [_r([-3, -3, 0], [6, 0, 0], [0, 6, 0])]


def sample(rects: list[Rect], n_per_m2: float, rng: np.random.Generator,
           margin_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Random points (uniform on each rectangle, ``margin_m`` away from its edges) and normals."""
    pts, nrm = [], []
    for o, u, v in rects:
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        k = max(int(n_per_m2 * lu * lv), 1)
        su = rng.uniform(margin_m / lu, 1 - margin_m / lu, k)
        sv = rng.uniform(margin_m / lv, 1 - margin_m / lv, k)
        pts.append(o + su[:, None] * u + sv[:, None] * v)
        n = np.cross(u, v)
        nrm.append(np.tile(n / np.linalg.norm(n), (k, 1)))
    return np.vstack(pts), np.vstack(nrm)


def to_frame(T_world_frame: np.ndarray, pts: np.ndarray, nrm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points and normals expressed in ``frame``."""
    R, t = T_world_frame[:3, :3], T_world_frame[:3, 3]
    return (pts - t) @ R, nrm @ R


@pytest.fixture
def scenes() -> types.SimpleNamespace:
    """The scene builders above, for tests (conftest modules are not importable by name)."""
    return types.SimpleNamespace(
        room_with_boxes=room_with_boxes, corridor=corridor, single_plane=single_plane,
        box=box, sample=sample, to_frame=to_frame,
    )
