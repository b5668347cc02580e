"""Nearest ray–segment hits, compiled (numba), for scoring every scan against the true world.

The same arithmetic as :func:`pipelines.simulation.laser.cast_rays`, the NumPy reference the
simulators use (and the tests hold this one to): a ray ``o + r d``, ``d = (cos a, sin a)``, hits
segment ``A + u e`` where ``r = (w × e) / (d × e) > 0`` and ``0 ≤ u = (w × d) / (d × e) ≤ 1``,
``w = A − o``; the smallest ``r`` wins (the first segment on a tie). The reference builds
``(N, S, 2)`` arrays: for a 721-beam scan against a building's 124 faces that is ~4 ms a scan,
more than the tracker's own filter; one pass without temporaries is ~20× faster.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _nearest_hits(ox, oy, dx, dy, seg, rng, idx):  # pragma: no cover - compiled
    for n in range(ox.shape[0]):
        best = np.inf
        k = -1
        for s in range(seg.shape[0]):
            ax, ay = seg[s, 0, 0], seg[s, 0, 1]
            ex, ey = seg[s, 1, 0] - ax, seg[s, 1, 1] - ay
            den = dx[n] * ey - dy[n] * ex
            if not abs(den) > 1e-12:
                continue
            wx, wy = ax - ox[n], ay - oy[n]
            r = (wx * ey - wy * ex) / den
            if not r > 0.0:
                continue
            u = (wx * dy[n] - wy * dx[n]) / den
            if u >= 0.0 and u <= 1.0 and r < best:
                best = r
                k = s
        rng[n] = best
        idx[n] = k


def cast_rays(origin_xy: np.ndarray, angle_rad: np.ndarray,
              segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of each ray on ``segments``.

    Args:
        origin_xy: ``(N, 2)`` ray origins, metres.
        angle_rad: ``(N,)`` ray directions in the same frame.
        segments: ``(S, 2, 2)`` segment end points.

    Returns:
        range ``(N,)`` (inf where no hit) and hit segment index ``(N,)`` (-1 where none).
    """
    o = np.ascontiguousarray(origin_xy, dtype=np.float64).reshape(-1, 2)
    a = np.asarray(angle_rad, dtype=np.float64).reshape(-1)
    seg = np.ascontiguousarray(segments, dtype=np.float64).reshape(-1, 2, 2)
    rng = np.empty(a.shape[0])
    idx = np.empty(a.shape[0], dtype=np.int64)
    _nearest_hits(np.ascontiguousarray(o[:, 0]), np.ascontiguousarray(o[:, 1]),
                  np.cos(a), np.sin(a), seg, rng, idx)
    return rng, idx
