"""Compiled kernels of the ICP pipeline (numba, ``cache=True``), beside their NumPy references.

Scan preparation (:mod:`pipelines.icp.preprocess`) and registration
(:mod:`pipelines.icp.registration`) call these by default; the NumPy functions there are the
references the tests (``tests/icp/test_kernels.py``) hold them to (``compiled=False`` runs them):

=================================== ======================================================= ========================
kernel                              NumPy reference                                         agreement
=================================== ======================================================= ========================
:func:`cloud_from_depth`            ``formats.decode.depth_to_cloud(...).xyz``              bit for bit
:func:`keep_mask`, :func:`edge_mask` range gate, ``preprocess._edge_mask_from_range``       exact (bool)
:func:`nonzero_2d`                  ``np.nonzero``                                          exact
:func:`moments_integral`            ``preprocess._window_cov_integral``                     bit for bit
:func:`moments_gathered`            ``preprocess._window_cov_gathered``                     rounding (4e-15 · trace)
:func:`smallest_eigvecs`            ``preprocess._smallest_eigenvectors_sym`` (closed form) bit for bit
:func:`orient_normals`              ``organized_normals``' orientation and validity rules   exact (bool)
:func:`round_robin`                 ``preprocess.normal_space_sample`` after its draw       exact
:func:`kdtree_build`, ``_knn``      ``scipy.spatial.cKDTree`` (k nearest within a bound)    the same neighbours
:func:`icp`                         ``registration.register``'s NumPy loop                  rounding (1e-12 m, rad)
=================================== ======================================================= ========================

"Bit for bit" holds because each kernel performs the reference's floating-point operations in
the reference's order (sequential cumulative sums, the same closed-form expressions, the same
libm calls; numba does not fuse a multiply and an add unless told to); "rounding" kernels sum in
another order than NumPy's pairwise/SIMD loops and BLAS, and ``icp`` solves its 6×6 system by
Jacobi rotations rather than LAPACK. Random draws stay in NumPy (the callers draw with the scan's
``Generator`` exactly as the references do), so both paths sample the same pixels.

The map's k-d tree (:func:`kdtree_build`) splits at the midpoint of each node's bounding box along
its widest side (sliding to the data when one side would be empty), keeps each node's tight
bounding box for pruning and the points of each leaf contiguous; :func:`_knn` returns the ``k``
nearest points strictly closer than a bound, as ``cKDTree.query(k=k, distance_upper_bound=bound)``
does (the same points; among points at exactly equal distances either may come first).

The kernels avoid ``np.argsort`` and NumPy's linear algebra, which would add seconds each to the
first compile (cold numba cache); the compiled code is cached beside this module.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

_SMALL_ANGLE_RAD = 1e-6  # as pipelines.lie: below it the series of Exp
_TWO_PI_3 = 2.0 * np.pi / 3.0  # the constant of the reference's closed-form eigenvalue


# --- scan preparation -------------------------------------------------------------------------


@njit(cache=True)
def cloud_from_depth(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """``(H, W, 3)`` float64 cloud of a ``(H, W)`` float32 depth image (m, NaN: no depth), equal
    to ``depth_to_cloud(...).xyz``: float64 pinhole back-projection rounded to float32 per
    coordinate, as the decoder's cloud stores it."""
    H, W = depth.shape
    out = np.empty((H, W, 3))
    for v in range(H):
        fv = float(v) - cy
        for u in range(W):
            z = np.float64(depth[v, u])
            out[v, u, 0] = np.float64(np.float32((float(u) - cx) * z / fx))
            out[v, u, 1] = np.float64(np.float32(fv * z / fy))
            out[v, u, 2] = z
    return out


@njit(cache=True)
def _edge_or_keep(xyz: np.ndarray, min_range_m: float, max_range_m: float, jump_rel: float,
                  jump_abs_m: float, radius_px: int, keep: bool) -> np.ndarray:
    """The depth-edge mask of ``preprocess._edge_mask_from_range`` on the range of ``xyz``
    (``keep`` False), or its complement within the range gate (``keep`` True).

    Holes (a non-finite range) are edges, as is every pixel closer than ``r`` to the border and
    every pixel whose ``(2r+1)²`` window holds a valid range ``s`` with ``|s − c| >
    jump_rel · c + jump_abs_m`` (``c`` the centre's range; holes in the window are skipped); as
    in the reference that test is ``max − c > thr or c − min > thr`` on the exact window maximum
    and minimum. One pass over the image: the row maxima and minima of the last ``2r + 1`` rows
    are kept in ring buffers, so the intermediate images stay in cache. (holes are −inf for the
    maxima and +inf for the minima: no NaN reaches a max/min, and a hole decides neither)
    """
    H, W = xyz.shape[0], xyz.shape[1]
    r = radius_px
    out = np.empty((H, W), dtype=np.bool_)
    L = 2 * r + 1
    n = W - 2 * r  # interior columns r .. W-r-1
    interior = r > 0 and H > 2 * r and W > 2 * r
    ring_rng = np.empty((L, W))  # range of the last L rows
    ring_hi = np.empty((L, max(n, 0)))
    ring_lo = np.empty((L, max(n, 0)))
    hi = np.empty(max(n, 0))
    lo = np.empty(max(n, 0))
    filled_hi = np.empty(W)
    filled_lo = np.empty(W)
    for i in range(H + r):
        if i < H:  # take in row i: its range and its row-window maxima and minima
            rr = ring_rng[i % L]
            for j in range(W):
                x, y, z = xyz[i, j, 0], xyz[i, j, 1], xyz[i, j, 2]
                v = math.sqrt(x * x + y * y + z * z)
                rr[j] = v
                ok = math.isfinite(v)
                filled_hi[j] = v if ok else -np.inf
                filled_lo[j] = v if ok else np.inf
            if interior:
                s0 = i % L
                for j in range(n):
                    ring_hi[s0, j] = filled_hi[j]
                    ring_lo[s0, j] = filled_lo[j]
                for d in range(1, L):
                    for j in range(n):
                        ring_hi[s0, j] = max(ring_hi[s0, j], filled_hi[j + d])
                        ring_lo[s0, j] = min(ring_lo[s0, j], filled_lo[j + d])
        o = i - r  # the row whose window is now complete
        if o < 0:
            continue
        rr = ring_rng[o % L]
        for j in range(W):
            out[o, j] = not math.isfinite(rr[j])  # holes
        if r > 0:
            if o < r or o >= H - r:
                for j in range(W):
                    out[o, j] = True
            else:
                for j in range(min(r, W)):
                    out[o, j] = True
                    out[o, W - 1 - j] = True
        if interior and r <= o < H - r:
            s0 = (o - r) % L
            for j in range(n):
                hi[j] = ring_hi[s0, j]
                lo[j] = ring_lo[s0, j]
            for d in range(1, L):
                sd = (o - r + d) % L
                for j in range(n):
                    hi[j] = max(hi[j], ring_hi[sd, j])
                    lo[j] = min(lo[j], ring_lo[sd, j])
            for j in range(n):
                c = rr[j + r]
                if not math.isfinite(c):
                    continue  # a hole: an edge already
                thresh = jump_rel * c + jump_abs_m
                if hi[j] - c > thresh or c - lo[j] > thresh:
                    out[o, j + r] = True
        if keep:
            for j in range(W):
                v = rr[j]
                out[o, j] = (not out[o, j]) and v >= min_range_m and v <= max_range_m
    return out


@njit(cache=True)
def edge_mask(xyz: np.ndarray, jump_rel: float, jump_abs_m: float, radius_px: int) -> np.ndarray:
    """``(H, W)`` True at depth edges, holes and border pixels (``preprocess.depth_edge_mask``)."""
    return _edge_or_keep(xyz, 0.0, 0.0, jump_rel, jump_abs_m, radius_px, False)


@njit(cache=True)
def keep_mask(xyz: np.ndarray, min_range_m: float, max_range_m: float, jump_rel: float,
              jump_abs_m: float, radius_px: int) -> np.ndarray:
    """``(H, W)`` True where a pixel passes the range gate and is no depth edge
    (``surface_points``' candidate mask)."""
    return _edge_or_keep(xyz, min_range_m, max_range_m, jump_rel, jump_abs_m, radius_px, True)


@njit(cache=True)
def nonzero_2d(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.nonzero`` of a 2-D bool array: int64 rows and columns in raster order."""
    H, W = mask.shape
    n = 0
    for i in range(H):
        for j in range(W):
            n += mask[i, j]
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(H):
        for j in range(W):
            if mask[i, j]:
                rows[m] = i
                cols[m] = j
                m += 1
    return rows, cols


@njit(cache=True)
def _counting_order(key: np.ndarray, n_keys: int) -> np.ndarray:
    """A permutation sorting ``key`` (ints in ``[0, n_keys)``), stable: a counting sort (a few
    loops, where ``np.argsort`` would add seconds to the first compile)."""
    count = np.zeros(n_keys + 1, dtype=np.int64)
    for i in range(key.shape[0]):
        count[key[i] + 1] += 1
    for b in range(n_keys):
        count[b + 1] += count[b]
    out = np.empty(key.shape[0], dtype=np.int64)
    for i in range(key.shape[0]):
        out[count[key[i]]] = i
        count[key[i]] += 1
    return out


@njit(cache=True)
def _valid_point(xyz: np.ndarray, i: int, j: int) -> bool:
    return (math.isfinite(xyz[i, j, 0]) and math.isfinite(xyz[i, j, 1])
            and math.isfinite(xyz[i, j, 2]))


@njit(cache=True)
def moments_integral(xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Valid-point count ``(M,)`` and covariance components ``(6, M)`` (``xx, xy, xz, yy, yz,
    zz``) of the windows at ``rows, cols`` from integral images of the 10 moments, as
    ``preprocess._window_cov_integral`` computes them (the same sums in the same order)."""
    H, W = xyz.shape[0], xyz.shape[1]
    W1 = W + 1
    integral = np.zeros((10, H + 1, W1))
    for i in range(H):
        for j in range(W):
            if _valid_point(xyz, i, j):
                x, y, z = xyz[i, j, 0], xyz[i, j, 1], xyz[i, j, 2]
                integral[0, i + 1, j + 1] = 1.0
                integral[1, i + 1, j + 1] = x
                integral[2, i + 1, j + 1] = y
                integral[3, i + 1, j + 1] = z
                integral[4, i + 1, j + 1] = x * x
                integral[5, i + 1, j + 1] = x * y
                integral[6, i + 1, j + 1] = x * z
                integral[7, i + 1, j + 1] = y * y
                integral[8, i + 1, j + 1] = y * z
                integral[9, i + 1, j + 1] = z * z
    for c in range(10):  # cumulative sums down the rows, then along them (np.cumsum, in order)
        for i in range(2, H + 1):
            for j in range(1, W1):
                integral[c, i, j] = integral[c, i - 1, j] + integral[c, i, j]
        for i in range(1, H + 1):
            for j in range(2, W1):
                integral[c, i, j] = integral[c, i, j - 1] + integral[c, i, j]
    m = rows.shape[0]
    count = np.empty(m)
    S = np.empty((6, m))
    s = np.empty(10)
    for t in range(m):
        r0, r1 = min(max(rows[t] - k, 0), H), min(max(rows[t] + k + 1, 0), H)
        c0, c1 = min(max(cols[t] - k, 0), W), min(max(cols[t] + k + 1, 0), W)
        for c in range(10):
            s[c] = (integral[c, r1, c1] - integral[c, r0, c1] - integral[c, r1, c0]
                    + integral[c, r0, c0])
        n = s[0]
        count[t] = n
        n_safe = max(n, 1.0)
        mx, my, mz = s[1] / n_safe, s[2] / n_safe, s[3] / n_safe
        S[0, t] = s[4] / n_safe - mx * mx
        S[1, t] = s[5] / n_safe - mx * my
        S[2, t] = s[6] / n_safe - mx * mz
        S[3, t] = s[7] / n_safe - my * my
        S[4, t] = s[8] / n_safe - my * mz
        S[5, t] = s[9] / n_safe - mz * mz
    return count, S


@njit(cache=True)
def moments_gathered(xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Valid-point count ``(M,)`` and covariance components ``(6, M)`` of the windows at
    ``rows, cols`` (clipped at the border), two-pass as ``preprocess._window_cov_gathered``:
    centred on the window mean before the products (the sums run in window order rather than
    NumPy's pairwise order, so the two agree to rounding: within 4e-15 of the window's trace).
    """
    H, W = xyz.shape[0], xyz.shape[1]
    m = rows.shape[0]
    count = np.empty(m)
    S = np.empty((6, m))
    # windows row by row: neighbouring windows share cache lines (the same sums either way)
    visit = _counting_order(np.minimum(np.maximum(rows, 0), H - 1), H)
    buf = np.empty(((2 * k + 1) ** 2, 3))
    for tt in range(m):
        t = visit[tt]
        i0, i1 = max(rows[t] - k, 0), min(rows[t] + k + 1, H)
        j0, j1 = max(cols[t] - k, 0), min(cols[t] + k + 1, W)
        n = 0
        sx = sy = sz = 0.0
        for i in range(i0, i1):
            for j in range(j0, j1):
                x, y, z = xyz[i, j, 0], xyz[i, j, 1], xyz[i, j, 2]
                if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
                    buf[n, 0], buf[n, 1], buf[n, 2] = x, y, z
                    n += 1
                    sx += x
                    sy += y
                    sz += z
        count[t] = n
        n_safe = max(float(n), 1.0)
        mx, my, mz = sx / n_safe, sy / n_safe, sz / n_safe
        xx = xy = xz = yy = yz = zz = 0.0
        for e in range(n):
            dx, dy, dz = buf[e, 0] - mx, buf[e, 1] - my, buf[e, 2] - mz
            xx += dx * dx
            xy += dx * dy
            xz += dx * dz
            yy += dy * dy
            yz += dy * dz
            zz += dz * dz
        S[0, t], S[1, t], S[2, t] = xx / n_safe, xy / n_safe, xz / n_safe
        S[3, t], S[4, t], S[5, t] = yy / n_safe, yz / n_safe, zz / n_safe
    return count, S


@njit(cache=True)
def smallest_eigvecs(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form unit eigenvectors of the smallest eigenvalue of the symmetric 3×3 matrices
    ``S`` ``(6, M)`` and where that form is well conditioned ``(M,)``: the expressions of
    ``preprocess._smallest_eigenvectors_sym`` element by element (the caller applies its
    ``eigh`` fallback where ``good`` is False)."""
    m = S.shape[1]
    out = np.full((m, 3), np.nan)
    good = np.zeros(m, dtype=np.bool_)
    cand = np.empty((3, 3))
    n2 = np.empty(3)
    for t in range(m):
        xx, xy, xz, yy, yz, zz = S[0, t], S[1, t], S[2, t], S[3, t], S[4, t], S[5, t]
        q = (xx + yy + zz) / 3.0
        b0, b1, b2 = xx - q, yy - q, zz - q
        off2 = xy * xy + xz * xz + yz * yz
        p = math.sqrt((b0 * b0 + b1 * b1 + b2 * b2 + 2.0 * off2) / 6.0)
        det_b = b0 * (b1 * b2 - yz * yz) - xy * (xy * b2 - yz * xz) + xz * (xy * yz - b1 * xz)
        r = det_b / (2.0 * math.pow(p if p > 0 else 1.0, 3.0))
        if r < -1.0:  # np.clip keeps NaN
            r = -1.0
        elif r > 1.0:
            r = 1.0
        lam = q + 2.0 * p * math.cos(math.acos(r) / 3.0 + _TWO_PI_3)
        m0, m1, m2 = xx - lam, yy - lam, zz - lam
        cand[0, 0], cand[0, 1], cand[0, 2] = xy * yz - xz * m1, xz * xy - m0 * yz, m0 * m1 - xy * xy
        cand[1, 0], cand[1, 1], cand[1, 2] = xy * m2 - xz * yz, xz * xz - m0 * m2, m0 * yz - xy * xz
        cand[2, 0], cand[2, 1], cand[2, 2] = m1 * m2 - yz * yz, yz * xz - xy * m2, xy * yz - m1 * xz
        best = 0
        for c in range(3):
            n2[c] = cand[c, 0] * cand[c, 0] + cand[c, 1] * cand[c, 1] + cand[c, 2] * cand[c, 2]
        for c in range(1, 3):  # np.argmax: the first maximum; NaN wins
            if n2[c] > n2[best] or (math.isnan(n2[c]) and not math.isnan(n2[best])):
                best = c
        norm2 = n2[best]
        scale2 = (m0 * m0 + m1 * m1 + m2 * m2 + 2.0 * off2) ** 2
        if p > 0 and norm2 > 1e-12 * scale2 and math.isfinite(norm2):
            good[t] = True
            s = math.sqrt(norm2)
            out[t, 0], out[t, 1], out[t, 2] = cand[best, 0] / s, cand[best, 1] / s, cand[best, 2] / s
    return out, good


@njit(cache=True)
def orient_normals(normals: np.ndarray, xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                   count: np.ndarray, min_points: int) -> np.ndarray:
    """Turn each normal towards the sensor (origin) and zero those without a valid window or
    centre, in place; returns ``ok`` ``(M,)`` (``organized_normals``' rules)."""
    m = rows.shape[0]
    ok = np.empty(m, dtype=np.bool_)
    big = np.finfo(np.float64).max
    for t in range(m):
        i, j = rows[t], cols[t]
        dot = 0.0
        centre_ok = True
        for c in range(3):
            v = xyz[i, j, c]
            if not math.isfinite(v):
                centre_ok = False
                v = 0.0 if math.isnan(v) else (big if v > 0 else -big)  # np.nan_to_num
            dot += normals[t, c] * v
        if dot > 0.0:
            for c in range(3):
                normals[t, c] = -normals[t, c]
        finite = (math.isfinite(normals[t, 0]) and math.isfinite(normals[t, 1])
                  and math.isfinite(normals[t, 2]))
        ok[t] = count[t] >= min_points and finite and centre_ok
        if not ok[t]:
            normals[t, 0] = normals[t, 1] = normals[t, 2] = 0.0
    return ok


@njit(cache=True)
def round_robin(bucket: np.ndarray, perm: np.ndarray, n_buckets: int, n_samples: int) -> np.ndarray:
    """Normal-space sampling after the draw: ``perm`` (a random permutation of the points) is
    walked bucket by bucket, round-robin (rank 0 of every bucket, then rank 1, ...), and the first
    ``n_samples`` are returned: ``perm[argsort(rank · n_buckets + bucket)[:n_samples]]`` of
    ``preprocess.normal_space_sample``."""
    m = perm.shape[0]
    counts = np.zeros(n_buckets, dtype=np.int64)
    for t in range(m):
        counts[bucket[perm[t]]] += 1
    starts = np.zeros(n_buckets, dtype=np.int64)
    for b in range(1, n_buckets):
        starts[b] = starts[b - 1] + counts[b - 1]
    fill = starts.copy()
    by_bucket = np.empty(m, dtype=np.int64)  # perm order within each bucket
    for t in range(m):
        b = bucket[perm[t]]
        by_bucket[fill[b]] = perm[t]
        fill[b] += 1
    n = min(n_samples, m)
    out = np.empty(n, dtype=np.int64)
    o = 0
    rank = 0
    while o < n:
        for b in range(n_buckets):
            if rank < counts[b] and o < n:
                out[o] = by_bucket[starts[b] + rank]
                o += 1
        rank += 1
    return out


# --- k-d tree -------------------------------------------------------------------------------


class KdTree(NamedTuple):
    """A k-d tree of ``N`` points as plain arrays (a numba argument as a tuple).

    ``points`` ``(N, 3)`` in leaf order (``order[i]`` is the input index of ``points[i]``);
    per node: ``lo``, ``hi`` ``(n, 3)`` bounding box, ``start``, ``end`` the node's range of
    ``points``, ``left``, ``right`` children (``-1`` for a leaf). ``depth`` bounds a search stack.
    """

    points: np.ndarray
    order: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    start: np.ndarray
    end: np.ndarray
    left: np.ndarray
    right: np.ndarray
    depth: int


@njit(cache=True)
def _grow3(a: np.ndarray, n: int) -> np.ndarray:
    out = np.empty((n, 3))
    for i in range(a.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = a[i, 0], a[i, 1], a[i, 2]
    return out


@njit(cache=True)
def _grow1(a: np.ndarray, n: int) -> np.ndarray:
    out = np.full(n, -1, dtype=np.int64)
    for i in range(a.shape[0]):
        out[i] = a[i]
    return out


@njit(cache=True)
def _bbox(pts: np.ndarray, s: int, e: int, lo: np.ndarray, hi: np.ndarray, node: int) -> None:
    l0 = l1 = l2 = np.inf
    h0 = h1 = h2 = -np.inf
    for t in range(s, e):
        l0, h0 = min(l0, pts[t, 0]), max(h0, pts[t, 0])
        l1, h1 = min(l1, pts[t, 1]), max(h1, pts[t, 1])
        l2, h2 = min(l2, pts[t, 2]), max(h2, pts[t, 2])
    lo[node, 0], lo[node, 1], lo[node, 2] = l0, l1, l2
    hi[node, 0], hi[node, 1], hi[node, 2] = h0, h1, h2


@njit(cache=True)
def _kdtree_arrays(points: np.ndarray, leaf_size: int):
    N = points.shape[0]
    pts = points.copy()  # permuted in place with ``order``: leaves end up contiguous
    order = np.arange(N)
    cap = 2 * (N // max(leaf_size, 1)) + 16
    lo = np.empty((cap, 3))
    hi = np.empty((cap, 3))
    start = np.empty(cap, dtype=np.int64)
    end = np.empty(cap, dtype=np.int64)
    left = np.full(cap, -1, dtype=np.int64)
    right = np.full(cap, -1, dtype=np.int64)
    st_node = np.empty(128, dtype=np.int64)
    st_depth = np.empty(128, dtype=np.int64)
    st_node[0], st_depth[0] = 0, 1
    sp = 1
    n_nodes = 1
    start[0], end[0] = 0, N
    _bbox(pts, 0, N, lo, hi, 0)
    max_depth = 1
    while sp > 0:
        sp -= 1
        node, depth = st_node[sp], st_depth[sp]
        s, e = start[node], end[node]
        max_depth = max(max_depth, depth)
        left[node] = right[node] = -1
        if e - s <= leaf_size:
            continue
        d = 0
        for c in range(1, 3):
            if hi[node, c] - lo[node, c] > hi[node, d] - lo[node, d]:
                d = c
        if not hi[node, d] > lo[node, d]:
            continue  # all points equal: a leaf
        split = 0.5 * (lo[node, d] + hi[node, d])
        i, j = s, e - 1
        while i <= j:  # [s, i) below the split, (j, e) at or above it
            if pts[i, d] < split:
                i += 1
            else:
                for c in range(3):
                    pts[i, c], pts[j, c] = pts[j, c], pts[i, c]
                order[i], order[j] = order[j], order[i]
                j -= 1
        mid = i
        if mid == s or mid == e:  # rounding put every point on one side: slide to the data
            best = s
            for t in range(s + 1, e):
                if pts[t, d] < pts[best, d]:
                    best = t
            for c in range(3):
                pts[s, c], pts[best, c] = pts[best, c], pts[s, c]
            order[s], order[best] = order[best], order[s]
            mid = s + 1
        if n_nodes + 2 > cap:
            cap = 2 * cap
            lo, hi = _grow3(lo, cap), _grow3(hi, cap)
            start, end = _grow1(start, cap), _grow1(end, cap)
            left, right = _grow1(left, cap), _grow1(right, cap)
        a, b = n_nodes, n_nodes + 1
        n_nodes += 2
        left[node], right[node] = a, b
        start[a], end[a], start[b], end[b] = s, mid, mid, e
        _bbox(pts, s, mid, lo, hi, a)  # tight boxes: prune better than the split cells
        _bbox(pts, mid, e, lo, hi, b)
        if sp + 2 > st_node.shape[0]:
            st_node, st_depth = _grow1(st_node, 2 * sp + 4), _grow1(st_depth, 2 * sp + 4)
        st_node[sp], st_depth[sp] = b, depth + 1
        st_node[sp + 1], st_depth[sp + 1] = a, depth + 1
        sp += 2
    return (pts, order, _grow3(lo[:n_nodes], n_nodes), _grow3(hi[:n_nodes], n_nodes),
            _grow1(start[:n_nodes], n_nodes), _grow1(end[:n_nodes], n_nodes),
            _grow1(left[:n_nodes], n_nodes), _grow1(right[:n_nodes], n_nodes), max_depth)


def kdtree_build(points: np.ndarray, leaf_size: int = 8) -> KdTree:
    """The k-d tree of ``points`` ``(N, 3)``, ``N >= 1``."""
    return KdTree(*_kdtree_arrays(np.ascontiguousarray(points, dtype=np.float64), int(leaf_size)))


@njit(cache=True)
def _box_d2(lo: np.ndarray, hi: np.ndarray, node: int, x0: float, x1: float, x2: float) -> float:
    d0 = max(lo[node, 0] - x0, x0 - hi[node, 0], 0.0)
    d1 = max(lo[node, 1] - x1, x1 - hi[node, 1], 0.0)
    d2 = max(lo[node, 2] - x2, x2 - hi[node, 2], 0.0)
    return d0 * d0 + d1 * d1 + d2 * d2


@njit(cache=True)
def _knn(tree, x0: float, x1: float, x2: float, k: int, bound2: float, out_i: np.ndarray,
         out_d2: np.ndarray, st_node: np.ndarray, st_d2: np.ndarray) -> None:
    """The ``k`` nearest tree points strictly within ``sqrt(bound2)`` of ``x``: their positions
    in ``tree.points`` ``out_i`` (``-1`` past the last found; ``tree.order`` maps them to input
    indices) and squared distances ``out_d2`` (``bound2`` there), ascending. ``st_*`` are
    scratch stacks of at least ``2 · depth + 2`` entries."""
    pts, lo, hi, start, end, left, right = (tree[0], tree[2], tree[3], tree[4], tree[5], tree[6],
                                            tree[7])
    for c in range(k):
        out_i[c] = -1
        out_d2[c] = bound2
    st_node[0] = 0
    st_d2[0] = _box_d2(lo, hi, 0, x0, x1, x2)
    sp = 1
    while sp > 0:
        sp -= 1
        node = st_node[sp]
        if st_d2[sp] >= out_d2[k - 1]:
            continue
        a = left[node]
        if a < 0:
            for t in range(start[node], end[node]):
                d0, d1, d2_ = pts[t, 0] - x0, pts[t, 1] - x1, pts[t, 2] - x2
                d2 = d0 * d0 + d1 * d1 + d2_ * d2_
                if d2 < out_d2[k - 1]:
                    c = k - 1
                    while c > 0 and out_d2[c - 1] > d2:
                        out_d2[c] = out_d2[c - 1]
                        out_i[c] = out_i[c - 1]
                        c -= 1
                    out_d2[c] = d2
                    out_i[c] = t
            continue
        b = right[node]
        da = _box_d2(lo, hi, a, x0, x1, x2)
        db = _box_d2(lo, hi, b, x0, x1, x2)
        if da > db:  # the nearer child on top
            a, b, da, db = b, a, db, da
        if db < out_d2[k - 1]:
            st_node[sp], st_d2[sp] = b, db
            sp += 1
        if da < out_d2[k - 1]:
            st_node[sp], st_d2[sp] = a, da
            sp += 1


@njit(cache=True)
def kdtree_has_within(tree, x: np.ndarray, bound: float) -> np.ndarray:
    """``(M,)`` True where a tree point lies strictly within ``bound`` of ``x[i]``
    (``isfinite(cKDTree.query(x, k=1, distance_upper_bound=bound)[0])``)."""
    m = x.shape[0]
    out = np.empty(m, dtype=np.bool_)
    oi = np.empty(1, dtype=np.int64)
    od = np.empty(1)
    st_n = np.empty(2 * tree[8] + 4, dtype=np.int64)
    st_d = np.empty(2 * tree[8] + 4)
    b2 = bound * bound
    for t in range(m):
        _knn(tree, x[t, 0], x[t, 1], x[t, 2], 1, b2, oi, od, st_n, st_d)
        out[t] = oi[0] >= 0
    return out


@njit(cache=True)
def kdtree_query(tree, x: np.ndarray, k: int, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """``cKDTree.query(x, k, distance_upper_bound=bound)``: distances ``(M, k)`` (inf where
    fewer were found) and input indices (``-1`` there)."""
    m = x.shape[0]
    d = np.empty((m, k))
    idx = np.empty((m, k), dtype=np.int64)
    od = np.empty(k)
    oi = np.empty(k, dtype=np.int64)
    st_n = np.empty(2 * tree[8] + 4, dtype=np.int64)
    st_d = np.empty(2 * tree[8] + 4)
    b2 = bound * bound
    order = tree[1]
    for t in range(m):
        _knn(tree, x[t, 0], x[t, 1], x[t, 2], k, b2, oi, od, st_n, st_d)
        for c in range(k):
            idx[t, c] = order[oi[c]] if oi[c] >= 0 else -1
            d[t, c] = math.sqrt(od[c]) if oi[c] >= 0 else np.inf
    return d, idx


# --- registration ---------------------------------------------------------------------------


@njit(cache=True)
def _so3_exp(p0: float, p1: float, p2: float, R: np.ndarray) -> None:
    """``R[:] = lie.so3_exp((p0, p1, p2))`` (Rodrigues, the same series below
    ``_SMALL_ANGLE_RAD``)."""
    theta = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    if theta < _SMALL_ANGLE_RAD:
        a, b = 1.0, 0.5
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / (theta * theta)
    # I + a K + b K², K = S(p), K² = p pᵀ − |p|² I
    R[0, 0] = 1.0 + b * (p0 * p0 - theta * theta)
    R[1, 1] = 1.0 + b * (p1 * p1 - theta * theta)
    R[2, 2] = 1.0 + b * (p2 * p2 - theta * theta)
    R[0, 1] = -a * p2 + b * p0 * p1
    R[1, 0] = a * p2 + b * p0 * p1
    R[0, 2] = a * p1 + b * p0 * p2
    R[2, 0] = -a * p1 + b * p0 * p2
    R[1, 2] = -a * p0 + b * p1 * p2
    R[2, 1] = a * p0 + b * p1 * p2


@njit(cache=True)
def _jacobi_eigh(A: np.ndarray, w: np.ndarray, V: np.ndarray) -> None:
    """Eigenvalues ``w`` and eigenvectors (columns of ``V``) of the symmetric ``A`` (n, n) by
    cyclic Jacobi rotations (``A`` is overwritten)."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            V[i, j] = 1.0 if i == j else 0.0
    for _sweep in range(100):
        off = 0.0
        diag = 0.0
        for i in range(n):
            diag += A[i, i] * A[i, i]
            for j in range(i + 1, n):
                off += A[i, j] * A[i, j]
        if not off > 1e-36 * diag:  # converged (or NaN: stop, the caller's checks catch it)
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for r in range(n):  # A ← A J (columns p, q)
                    arp, arq = A[r, p], A[r, q]
                    A[r, p] = c * arp - s * arq
                    A[r, q] = s * arp + c * arq
                for r in range(n):  # A ← Jᵀ A (rows p, q)
                    apr, aqr = A[p, r], A[q, r]
                    A[p, r] = c * apr - s * aqr
                    A[q, r] = s * apr + c * aqr
                A[p, q] = A[q, p] = 0.0
                for r in range(n):
                    vrp, vrq = V[r, p], V[r, q]
                    V[r, p] = c * vrp - s * vrq
                    V[r, q] = s * vrp + c * vrq
    for i in range(n):
        w[i] = A[i, i]


@njit(cache=True)
def _solve(A: np.ndarray, g: np.ndarray, length_m: float, out: np.ndarray) -> None:
    """``out = registration._solve(A, g, length_m)``: the minimum-norm least-squares solution of
    ``A x = −g`` in length-scaled coordinates, directions whose eigenvalue is below 1e-10 of the
    largest left out (``lstsq``'s ``rcond``; ``A`` is symmetric, so its singular values are the
    absolute eigenvalues)."""
    d = np.ones(6)
    d[0] = d[1] = d[2] = 1.0 / length_m
    As = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            As[i, j] = A[i, j] * d[i] * d[j]
    w = np.empty(6)
    V = np.empty((6, 6))
    _jacobi_eigh(As, w, V)
    w_max = 0.0
    for i in range(6):
        w_max = max(w_max, abs(w[i]))
    for i in range(6):
        out[i] = 0.0
    for e in range(6):
        if not abs(w[e]) > 1e-10 * w_max:
            continue
        c = 0.0
        for i in range(6):
            c += V[i, e] * (-g[i] * d[i])
        c /= w[e]
        for i in range(6):
            out[i] += c * V[i, e]
    for i in range(6):
        out[i] *= d[i]


@njit(cache=True)
def _refresh(tree, tree_normals: np.ndarray, x: np.ndarray, i: int, k: int, bound: float,
             at: np.ndarray, cand_xyz: np.ndarray, cand_nrm: np.ndarray, valid: np.ndarray,
             lower: np.ndarray, oi: np.ndarray, od: np.ndarray, st_n: np.ndarray,
             st_d: np.ndarray) -> None:
    """Query point ``i`` afresh: its ``k`` candidates (points and normals, copied so that later
    iterations read them in order) and the bound beyond them
    (``registration._NearestMapPoints._refresh``)."""
    pts = tree[0]
    b2 = bound * bound
    if valid[i, k - 1]:
        # the k old candidates bound the k-th nearest distance at the new position: a search
        # started with that bound (widened by a few ulps so that they pass it) prunes sooner
        # and finds the same points
        far = 0.0
        for c in range(k):
            d0 = cand_xyz[i, c, 0] - x[i, 0]
            d1 = cand_xyz[i, c, 1] - x[i, 1]
            d2_ = cand_xyz[i, c, 2] - x[i, 2]
            far = max(far, d0 * d0 + d1 * d1 + d2_ * d2_)
        b2 = min(b2, far * (1.0 + 1e-12))
    _knn(tree, x[i, 0], x[i, 1], x[i, 2], k, b2, oi, od, st_n, st_d)
    for c in range(3):
        at[i, c] = x[i, c]
    for c in range(k):
        t = oi[c]
        valid[i, c] = t >= 0
        if t < 0:
            t = 0
        for e in range(3):
            cand_xyz[i, c, e] = pts[t, e]
            cand_nrm[i, c, e] = tree_normals[t, e]
    lower[i] = math.sqrt(od[k - 1]) if oi[k - 1] >= 0 else bound


@njit(cache=True)
def _morton_order(x: np.ndarray) -> np.ndarray:
    """A permutation of the points ``x`` ``(N, 3)`` along a Z-order curve over their bounding
    box (5 bits per axis: 32³ cells, input order within a cell)."""
    N = x.shape[0]
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(N):
        for c in range(3):
            lo[c] = min(lo[c], x[i, c])
            hi[c] = max(hi[c], x[i, c])
    key = np.zeros(N, dtype=np.int64)
    for i in range(N):
        code = 0
        for c in range(3):
            span = hi[c] - lo[c]
            q = int((x[i, c] - lo[c]) / span * 31.0) if span > 0 else 0
            q = min(max(q, 0), 31)
            for b in range(5):
                code |= ((q >> b) & 1) << (3 * b + c)
        key[i] = code
    return _counting_order(key, 1 << 15)


@njit(cache=True)
def _nearest_candidate(x: np.ndarray, i: int, k: int, cand_xyz: np.ndarray,
                       valid: np.ndarray) -> tuple[int, float]:
    """The nearest of point ``i``'s candidates and its distance (inf without any)."""
    best, best_d2 = 0, np.inf
    for c in range(k):
        if valid[i, c]:
            d0 = cand_xyz[i, c, 0] - x[i, 0]
            d1 = cand_xyz[i, c, 1] - x[i, 1]
            d2_ = cand_xyz[i, c, 2] - x[i, 2]
            d2 = d0 * d0 + d1 * d1 + d2_ * d2_
            if d2 < best_d2:
                best, best_d2 = c, d2
    return best, math.sqrt(best_d2)


@njit(cache=True)
def icp(q: np.ndarray, nq: np.ndarray, tree, tree_normals: np.ndarray, T0: np.ndarray,
        cos_max: float, bound: float, max_iterations: int, stop: bool, stop_rotation: float,
        stop_translation: float, k: int):
    """Point-to-plane ICP, the loop of ``registration.register``, in one call.

    Per iteration: source points ``q`` into the map frame; each matched to its nearest map point
    through ``k`` cached candidates, re-queried only where a nearer map point may have appeared
    (``_NearestMapPoints``); pairs farther than ``bound`` or whose normals differ by more than
    ``acos(cos_max)`` rejected; ``A = Σ HᵢᵀHᵢ``, ``g = Σ Hᵢᵀyᵢ`` in the source frame; the
    length-scaled minimum-norm step applied as a right perturbation. ``tree_normals`` are the
    map normals in the tree's point order.

    Returns ``(T, A, B, n_kept, n_rejected_distance, n_rejected_normal, residual_rms_m,
    iterations, converged, length_m)``; ``B = Σ ρᵢ² (nᵢ·aᵢ)² HᵢᵀHᵢ`` (``ρᵢ = |aᵢ|``) over the
    same pairs as ``A``, the depth-noise weights of ``covariance.icp_covariance``'s ``"sensor"``
    model.
    """
    N = q.shape[0]
    T = np.empty((4, 4))
    for r in range(4):
        for c in range(4):
            T[r, c] = T0[r, c]
    at = np.empty((N, 3))
    cand_xyz = np.empty((N, k, 3))
    cand_nrm = np.empty((N, k, 3))
    valid = np.zeros((N, k), dtype=np.bool_)
    lower = np.empty(N)
    x = np.empty((N, 3))
    best = np.empty(N, dtype=np.int64)
    dist = np.empty(N)
    a_k = np.empty((N, 3))  # kept pairs of the current iteration, source frame
    b_k = np.empty((N, 3))
    n_k = np.empty((N, 3))
    oi = np.empty(k, dtype=np.int64)
    od = np.empty(k)
    st_n = np.empty(2 * tree[8] + 4, dtype=np.int64)
    st_d = np.empty(2 * tree[8] + 4)
    visit = np.arange(N)
    A = np.zeros((6, 6))
    B = np.zeros((6, 6))
    g = np.zeros(6)
    step = np.zeros(6)
    dR = np.empty((3, 3))
    R = np.empty((3, 3))
    t = np.empty(3)
    H = np.empty(6)
    length = 1.0
    if N > 0:
        s = 0.0
        for i in range(N):
            s += q[i, 0] * q[i, 0] + q[i, 1] * q[i, 1] + q[i, 2] * q[i, 2]
        length = math.sqrt(s / N)
    n_kept = n_rej_d = n_rej_n = 0
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):
        for r in range(3):
            t[r] = T[r, 3]
            for c in range(3):
                R[r, c] = T[r, c]
        for i in range(N):
            for c in range(3):
                x[i, c] = R[c, 0] * q[i, 0] + R[c, 1] * q[i, 1] + R[c, 2] * q[i, 2] + t[c]
        if it == 1:
            visit = _morton_order(x)  # queries in space-filling-curve order share cached nodes
        for ii in range(N):
            i = visit[ii]
            if it > 1:
                best[i], dist[i] = _nearest_candidate(x, i, k, cand_xyz, valid)
                m0, m1, m2 = x[i, 0] - at[i, 0], x[i, 1] - at[i, 1], x[i, 2] - at[i, 2]
                if dist[i] < lower[i] - math.sqrt(m0 * m0 + m1 * m1 + m2 * m2):
                    continue  # no map point outside the candidates can be nearer
            _refresh(tree, tree_normals, x, i, k, bound, at, cand_xyz, cand_nrm, valid, lower,
                     oi, od, st_n, st_d)
            best[i], dist[i] = _nearest_candidate(x, i, k, cand_xyz, valid)
        n_found = 0
        n_kept = 0
        for i in range(N):
            if not dist[i] < bound:
                continue
            n_found += 1
            c_ = best[i]
            nm0, nm1, nm2 = cand_nrm[i, c_, 0], cand_nrm[i, c_, 1], cand_nrm[i, c_, 2]
            ns0 = R[0, 0] * nq[i, 0] + R[0, 1] * nq[i, 1] + R[0, 2] * nq[i, 2]  # R nq_i
            ns1 = R[1, 0] * nq[i, 0] + R[1, 1] * nq[i, 1] + R[1, 2] * nq[i, 2]
            ns2 = R[2, 0] * nq[i, 0] + R[2, 1] * nq[i, 1] + R[2, 2] * nq[i, 2]
            if not abs(ns0 * nm0 + ns1 * nm1 + ns2 * nm2) >= cos_max:  # sign-agnostic 45° rule
                continue
            p0 = cand_xyz[i, c_, 0] - t[0]
            p1 = cand_xyz[i, c_, 1] - t[1]
            p2 = cand_xyz[i, c_, 2] - t[2]
            for c in range(3):  # Rᵀ (p − t), Rᵀ n
                a_k[n_kept, c] = q[i, c]
                b_k[n_kept, c] = p0 * R[0, c] + p1 * R[1, c] + p2 * R[2, c]
                n_k[n_kept, c] = nm0 * R[0, c] + nm1 * R[1, c] + nm2 * R[2, c]
            n_kept += 1
        n_rej_d = N - n_found
        n_rej_n = n_found - n_kept
        if n_kept < 6:
            break
        A[:, :] = 0.0
        B[:, :] = 0.0
        g[:] = 0.0
        s = 0.0
        for p in range(n_kept):
            a0, a1, a2 = a_k[p, 0], a_k[p, 1], a_k[p, 2]
            n0, n1, n2 = n_k[p, 0], n_k[p, 1], n_k[p, 2]
            H[0] = a1 * n2 - a2 * n1  # H = [(a × n)ᵀ, nᵀ] (eq. 8)
            H[1] = a2 * n0 - a0 * n2
            H[2] = a0 * n1 - a1 * n0
            H[3], H[4], H[5] = n0, n1, n2
            y = n0 * (a0 - b_k[p, 0]) + n1 * (a1 - b_k[p, 1]) + n2 * (a2 - b_k[p, 2])
            rho2 = a0 * a0 + a1 * a1 + a2 * a2
            na = n0 * a0 + n1 * a1 + n2 * a2
            w = rho2 * na * na
            for r in range(6):
                g[r] += H[r] * y
                for c in range(r, 6):
                    A[r, c] += H[r] * H[c]
                    B[r, c] += w * H[r] * H[c]
            s += rho2
        for r in range(6):
            for c in range(r):
                A[r, c] = A[c, r]
                B[r, c] = B[c, r]
        length = math.sqrt(s / n_kept)
        _solve(A, g, length, step)
        _so3_exp(step[0], step[1], step[2], dR)
        for r in range(3):  # T ← T · (exp(x_R), x_T)
            tr = T[r, 3]
            for c in range(3):
                tr += T[r, c] * step[3 + c]
            T[r, 3] = tr
        for r in range(3):
            row0, row1, row2 = T[r, 0], T[r, 1], T[r, 2]
            for c in range(3):
                T[r, c] = row0 * dR[0, c] + row1 * dR[1, c] + row2 * dR[2, c]
        if stop:
            rot = math.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
            tr = math.sqrt(step[3] * step[3] + step[4] * step[4] + step[5] * step[5])
            if rot < stop_rotation and tr < stop_translation:
                converged = True
                break
    residual = np.nan
    if n_kept >= 6:  # residuals of the last pairs after the last step
        Rs = np.empty((3, 3))
        _so3_exp(step[0], step[1], step[2], Rs)
        s = 0.0
        for p in range(n_kept):
            e = 0.0
            for c in range(3):
                moved = (Rs[c, 0] * a_k[p, 0] + Rs[c, 1] * a_k[p, 1] + Rs[c, 2] * a_k[p, 2]
                         + step[3 + c])
                e += n_k[p, c] * (moved - b_k[p, c])
            s += e * e
        residual = math.sqrt(s / n_kept)
    return T, A, B, n_kept, n_rej_d, n_rej_n, residual, it, converged, length
