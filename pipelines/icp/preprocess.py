"""Scan preprocessing: depth edges, normals, normal-space sampling, voxel downsampling.

Organized clouds are ``(H, W, 3)`` float arrays in the sensor frame with NaN where the sensor gave
no depth; the sensor sits at the origin and looks along +z (optical frame), but nothing here relies
on the axis, only on the origin (normals are oriented towards it).

The edge mask, the window moments, the closed-form normals and the round-robin of normal-space
sampling run as compiled kernels (:mod:`pipelines.icp.kernels`) by default; ``compiled=False``
runs the NumPy code here, their reference. Random draws are NumPy's either way, so both paths
sample the same pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipelines.icp import kernels
from pipelines.icp.config import WINDOW_REFERENCE_FOCAL_PX, IcpConfig


@dataclass(frozen=True, eq=False)
class DepthScan:
    """A depth image with its pinhole intrinsics; the organized cloud is computed where it is
    used (:meth:`cloud`), so a scan travels to the scan worker as ``(H, W)`` float32 (1.2 MB at
    640×480) rather than as a float64 cloud (7.4 MB).

    Attributes:
        depth_m: ``(H, W)`` float32 metres, NaN where no depth (``formats.records.DepthImage``).
        fx, fy, cx, cy: the camera matrix ``K``'s focal lengths and principal point, pixels.
    """

    depth_m: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float

    def cloud(self) -> np.ndarray:
        """``(H, W, 3)`` float64, equal to ``formats.decode.depth_to_cloud(...).xyz`` bit for bit."""
        return kernels.cloud_from_depth(np.ascontiguousarray(self.depth_m, dtype=np.float32),
                                        float(self.fx), float(self.fy), float(self.cx),
                                        float(self.cy))


def scan_focal_px(scan: np.ndarray | DepthScan) -> float | None:
    """A depth image's focal length in pixels (``√(fx fy)``); ``None`` for an organized cloud,
    whose windows :func:`surface_points` scales from the cloud itself."""
    return float(np.sqrt(scan.fx * scan.fy)) if isinstance(scan, DepthScan) else None


def reference_grid(scan: np.ndarray | DepthScan, cfg: IcpConfig, rng: np.random.Generator
                   ) -> tuple[np.ndarray | DepthScan, float | None]:
    """The scan on the pixel grid of the reference angle, and its focal length in pixels.

    With windows of a fixed angle (``edge_radius_px`` and ``normal_radius_px`` both ``None``) a
    scan finer than the reference (``WINDOW_REFERENCE_FOCAL_PX``, a 160-pixel-wide Kinect image)
    keeps every ``s``-th pixel of every ``s``-th row, ``s = round(f / 147.3)`` (4 at 640×480),
    starting at a phase drawn from ``rng`` so that successive scans use every pixel: the edge
    mask and the plane fits then cover the reference angle with the reference's pixel count,
    at the reference's cost. The points kept are the sensor's own, at full accuracy; 3000 pairs
    need no more than the 19 200 pixels left. A depth image is decimated before it is
    back-projected (its intrinsics divided by ``s``, the principal point shifted by the phase:
    the same points).
    """
    if cfg.edge_radius_px is not None or cfg.normal_radius_px is not None:
        return scan, scan_focal_px(scan)
    f = scan_focal_px(scan)
    if f is None:
        f = focal_length_px(np.asarray(scan, dtype=np.float64))
    s = 1 if f is None else max(1, round(f / WINDOW_REFERENCE_FOCAL_PX))
    if s == 1:
        return scan, f
    assert f is not None
    r0, c0 = (int(v) for v in rng.integers(0, s, size=2))
    if isinstance(scan, DepthScan):
        return DepthScan(scan.depth_m[r0::s, c0::s], scan.fx / s, scan.fy / s,
                         (scan.cx - c0) / s, (scan.cy - r0) / s), f / s
    return np.asarray(scan)[r0::s, c0::s], f / s


def organized_cloud(scan: np.ndarray | DepthScan) -> np.ndarray:
    """The ``(H, W, 3)`` float64 cloud of a scan given as a cloud or as a :class:`DepthScan`."""
    return scan.cloud() if isinstance(scan, DepthScan) else np.asarray(scan, dtype=np.float64)


def depth_edge_mask(
    xyz: np.ndarray, jump_rel: float, jump_abs_m: float, radius_px: int, *, compiled: bool = True
) -> np.ndarray:
    """Holes and pixels at or next to a depth discontinuity.

    Args:
        xyz: organized cloud ``(H, W, 3)``, NaN for missing points.
        jump_rel: relative range jump that makes an edge (fraction of the pixel's range).
        jump_abs_m: absolute part of the jump threshold, m.
        radius_px: a pixel is an edge if any valid pixel within this Chebyshev radius jumps.
            Holes in the window are skipped, not edges: a Kinect drops pixels at random (1–20 %
            on dark or shiny surfaces), and with holes as edges 2 % of scattered dropouts left
            no pixel of a 640×480 frame at a 12-pixel radius. An occlusion shadow still hides no
            edge: a window reaching across it holds both surfaces and their jump.

    Returns:
        ``(H, W)`` bool, True at edges, holes and image borders closer than ``radius_px``.
    """
    if compiled:
        return kernels.edge_mask(np.ascontiguousarray(xyz, dtype=np.float64), float(jump_rel),
                                 float(jump_abs_m), int(radius_px))
    return _edge_mask_from_range(_range_m(xyz), jump_rel, jump_abs_m, radius_px)


def _range_m(xyz: np.ndarray) -> np.ndarray:
    """``(H, W)`` Euclidean norm of ``(H, W, 3)`` points (as ``np.linalg.norm``, without its temporaries)."""
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def _edge_mask_from_range(
    rng_m: np.ndarray, jump_rel: float, jump_abs_m: float, radius_px: int
) -> np.ndarray:
    """:func:`depth_edge_mask` on a ``(H, W)`` range image, m (NaN or inf for holes)."""
    valid = np.isfinite(rng_m)
    H, W = rng_m.shape
    edge = ~valid
    r = int(radius_px)
    if r <= 0:
        return edge
    from scipy import ndimage  # the compiled path does without it

    # Every pixel closer than r to the border is an edge, so only full windows matter below.
    edge[:r, :] = True
    edge[H - r:, :] = True
    edge[:, :r] = True
    edge[:, W - r:] = True
    if H <= 2 * r or W <= 2 * r:
        return edge
    size = 2 * r + 1
    # Holes are -inf for the maximum and +inf for the minimum: they never decide either. Some
    # valid neighbour s differs from the centre c by more than thr (|s - c| > thr, thr from c's
    # range) iff max(s) - c > thr or c - min(s) > thr: rounding of s - c is monotone in s, so
    # this is exact, and the centre itself (|c - c| = 0) changes nothing.
    hi = ndimage.maximum_filter(np.where(valid, rng_m, -np.inf), size=size,
                                mode="nearest")[r:H - r, r:W - r]
    lo = ndimage.minimum_filter(np.where(valid, rng_m, np.inf), size=size,
                                mode="nearest")[r:H - r, r:W - r]
    c = np.where(valid, rng_m, 0.0)[r:H - r, r:W - r]
    thresh = jump_rel * c + jump_abs_m
    with np.errstate(invalid="ignore"):
        jump = (hi - c > thresh) | (c - lo > thresh)
    edge[r:H - r, r:W - r] |= jump
    return edge


def organized_normals(
    xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray, radius_px: int, min_points: int,
    *, compiled: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals at selected pixels by a least-squares plane fit over a pixel window.

    Each normal is the eigenvector of the covariance of the valid points in the ``(2k+1)²`` window
    (clipped at the image border) with the smallest eigenvalue, oriented towards the sensor
    (origin). The window moments come from whichever is cheaper: integral images of the 10 moments
    (O(H·W), for few pixels per request) or the windows gathered at the requested pixels only
    (O(M·k²), centred on their mean before the products, so also more accurate).

    Args:
        xyz: organized cloud ``(H, W, 3)`` in the sensor frame, NaN for missing points.
        rows, cols: ``(M,)`` int pixel coordinates where normals are wanted.
        radius_px: window half-size.
        min_points: windows with fewer valid points give no normal.
        compiled: the compiled kernels (default) or the NumPy reference.

    Returns:
        ``normals`` ``(M, 3)`` (zeros where not ok) and ``ok`` ``(M,)`` bool.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    k = int(radius_px)
    # measured: a gathered window element costs ~1/4 of an integral-image pixel (10 channels);
    # the compiled path keeps the choice, so that both paths compute the same moments
    gather = rows.shape[0] * (2 * k + 1) ** 2 < _GATHER_PER_PIXEL * xyz.shape[0] * xyz.shape[1]
    if compiled:
        xyz = np.ascontiguousarray(xyz)
        rows, cols = np.ascontiguousarray(rows), np.ascontiguousarray(cols)
        if gather:
            count, S = kernels.moments_gathered(xyz, rows, cols, k)
        else:
            count, S = kernels.moments_integral(xyz, rows, cols, k)
        normals, good = kernels.smallest_eigvecs(S)
        if not good.all():
            normals[~good] = _eigh_fallback(*S[:, ~good])
        ok = kernels.orient_normals(normals, xyz, rows, cols, count, int(min_points))
        return normals, ok
    if gather:
        count, S = _window_cov_gathered(xyz, rows, cols, k)
    else:
        count, S = _window_cov_integral(xyz, rows, cols, k)
    ok = count >= min_points
    normals = _smallest_eigenvectors_sym(*S)
    centre = xyz[rows, cols]
    flip = np.einsum("ij,ij->i", normals, np.nan_to_num(centre)) > 0.0  # must face the origin
    normals[flip] *= -1.0
    ok &= np.all(np.isfinite(normals), axis=1) & np.all(np.isfinite(centre), axis=1)
    normals[~ok] = 0.0
    return normals, ok


_GATHER_PER_PIXEL = 4
_TRIU = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # order of the 6 covariance components


def smallest_eigenvectors(C: np.ndarray) -> np.ndarray:
    """Unit eigenvectors of the smallest eigenvalue of symmetric 3×3 matrices ``(M, 3, 3)``, ``(M, 3)``.

    Closed form, several times faster than a batched ``eigh``: the smallest eigenvalue by the
    trigonometric solution of the characteristic cubic (O. K. Smith, CACM 1961), then the null
    vector of ``C − λ I`` as the longest cross product of two of its rows. Where that is
    ill-conditioned (nearly equal smallest eigenvalues, or an isotropic window) it falls back to
    ``numpy.linalg.eigh``. The sign is arbitrary.
    """
    C = np.asarray(C, dtype=np.float64)
    return _smallest_eigenvectors_sym(*(C[:, i, j] for i, j in _TRIU))


def _smallest_eigenvectors_sym(
    xx: np.ndarray, xy: np.ndarray, xz: np.ndarray, yy: np.ndarray, yz: np.ndarray, zz: np.ndarray
) -> np.ndarray:
    """:func:`smallest_eigenvectors` of ``[[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]``, each ``(M,)``.

    Written out per component: no ``(M, 3, 3)`` temporaries, no batched ``det``/``cross`` calls.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        q = (xx + yy + zz) / 3.0
        b0, b1, b2 = xx - q, yy - q, zz - q  # B = C − q I
        off2 = xy * xy + xz * xz + yz * yz
        p = np.sqrt((b0 * b0 + b1 * b1 + b2 * b2 + 2.0 * off2) / 6.0)
        det_B = b0 * (b1 * b2 - yz * yz) - xy * (xy * b2 - yz * xz) + xz * (xy * yz - b1 * xz)
        r = np.clip(det_B / (2.0 * np.where(p > 0, p, 1.0) ** 3), -1.0, 1.0)
        lam_min = q + 2.0 * p * np.cos(np.arccos(r) / 3.0 + 2.0 * np.pi / 3.0)
        m0, m1, m2 = xx - lam_min, yy - lam_min, zz - lam_min  # M = C − λ I, rows (m0, xy, xz), ...
        cands = np.stack([
            np.stack([xy * yz - xz * m1, xz * xy - m0 * yz, m0 * m1 - xy * xy]),  # row0 × row1
            np.stack([xy * m2 - xz * yz, xz * xz - m0 * m2, m0 * yz - xy * xz]),  # row0 × row2
            np.stack([m1 * m2 - yz * yz, yz * xz - xy * m2, xy * yz - m1 * xz]),  # row1 × row2
        ])  # (3 candidates, 3 components, M)
        n2 = np.einsum("kjm,kjm->km", cands, cands)
        best = np.argmax(n2, axis=0)
        cols = np.arange(xx.shape[0])
        v = cands[best, :, cols]  # (M, 3)
        norm2 = n2[best, cols]
        scale2 = (m0 * m0 + m1 * m1 + m2 * m2 + 2.0 * off2) ** 2
        good = (p > 0) & (norm2 > 1e-12 * scale2) & np.isfinite(norm2)  # NaN windows: NaN below
        out = np.empty((xx.shape[0], 3))
        out[good] = v[good] / np.sqrt(norm2[good])[:, None]
    bad = ~good
    if bad.any():
        out[bad] = _eigh_fallback(xx[bad], xy[bad], xz[bad], yy[bad], yz[bad], zz[bad])
    return out


def _eigh_fallback(
    xx: np.ndarray, xy: np.ndarray, xz: np.ndarray, yy: np.ndarray, yz: np.ndarray, zz: np.ndarray
) -> np.ndarray:
    """Smallest eigenvectors by ``numpy.linalg.eigh`` (NaN for non-finite matrices), where the
    closed form is ill-conditioned."""
    C = np.moveaxis(np.stack([np.stack([xx, xy, xz]), np.stack([xy, yy, yz]),
                              np.stack([xz, yz, zz])]), -1, 0)
    finite = np.all(np.isfinite(C), axis=(1, 2))
    out = np.full((xx.shape[0], 3), np.nan)
    if finite.any():
        out[finite] = np.linalg.eigh(C[finite])[1][:, :, 0]
    return out


def _window_cov_integral(
    xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Valid-point count ``(M,)`` and covariance components ``(6, M)`` (order ``_TRIU``) of each
    window, from integral images."""
    valid = np.all(np.isfinite(xyz), axis=-1)
    H, W = valid.shape
    # channel-major moments 1, x, y, z, xx, xy, xz, yy, yz, zz: contiguous cumulative sums
    integral = np.zeros((10, H + 1, W + 1))
    chans = integral[:, 1:, 1:]
    chans[0] = valid
    for c in range(3):
        np.copyto(chans[1 + c], xyz[..., c], where=valid)
    for m, (i, j) in enumerate(_TRIU, start=4):
        np.multiply(chans[1 + i], chans[1 + j], out=chans[m])
    np.cumsum(chans, axis=1, out=chans)
    np.cumsum(chans, axis=2, out=chans)
    r0, r1 = np.clip(rows - k, 0, H), np.clip(rows + k + 1, 0, H)
    c0, c1 = np.clip(cols - k, 0, W), np.clip(cols + k + 1, 0, W)
    flat = integral.reshape(10, -1)
    W1 = W + 1
    s = (np.take(flat, r1 * W1 + c1, axis=1) - np.take(flat, r0 * W1 + c1, axis=1)
         - np.take(flat, r1 * W1 + c0, axis=1) + np.take(flat, r0 * W1 + c0, axis=1))
    n = s[0]
    n_safe = np.maximum(n, 1.0)
    mean = s[1:4] / n_safe
    S = s[4:] / n_safe
    for m, (i, j) in enumerate(_TRIU):
        S[m] -= mean[i] * mean[j]
    return n, S


def _window_cov_gathered(
    xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Valid-point count ``(M,)`` and covariance components ``(6, M)`` (order ``_TRIU``) of each
    window, gathered directly."""
    H, W = xyz.shape[:2]
    # zero-padded planes (x, y, z, valid) so that every window is a fixed set of flat offsets
    Wp = W + 2 * k
    valid_img = np.all(np.isfinite(xyz), axis=-1)
    planes = np.zeros((4, H + 2 * k, Wp))
    planes[:3, k:k + H, k:k + W] = np.moveaxis(np.where(valid_img[..., None], xyz, 0.0), -1, 0)
    planes[3, k:k + H, k:k + W] = valid_img
    planes = planes.reshape(4, -1)
    offs = np.arange(-k, k + 1)
    flat = ((rows + k) * Wp + cols + k)[:, None] + (offs[:, None] * Wp + offs[None, :]).ravel()
    valid = planes[3][flat]  # (M, (2k+1)²) 1.0 / 0.0
    count = valid.sum(axis=1)
    n = np.maximum(count, 1.0)
    # two-pass covariance (centred on the window mean first): no cancellation of large moments
    centred = []
    for c in range(3):
        v = planes[c][flat]
        v -= (v.sum(axis=1) / n)[:, None]
        v *= valid
        centred.append(v)
    S = np.stack([np.einsum("mk,mk->m", centred[i], centred[j]) for i, j in _TRIU]) / n
    return count, S


def fibonacci_directions(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors on the sphere ``(n, 3)`` (the normal-space buckets)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (1.0 + 5.0**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def normal_space_sample(
    normals: np.ndarray, n_samples: int, n_buckets: int, rng: np.random.Generator,
    *, compiled: bool = True,
) -> np.ndarray:
    """Indices of ``n_samples`` points drawn evenly across ``n_buckets`` normal directions.

    Each normal goes to the nearest of :func:`fibonacci_directions` ``(n_buckets)``; points are
    then taken round-robin over the buckets, uniformly at random within each (Rusinkiewicz &
    Levoy's normal-space sampling), so small surfaces are not drowned by large ones.

    Returns:
        ``(min(n_samples, M),)`` int indices into ``normals`` ``(M, 3)``.
    """
    m = normals.shape[0]
    if m <= n_samples:
        return rng.permutation(m)
    bucket = np.argmax(normals @ fibonacci_directions(n_buckets).T, axis=1)
    perm = rng.permutation(m)
    if compiled:
        return kernels.round_robin(bucket, perm, int(n_buckets), int(n_samples))
    b = bucket[perm]
    order = np.argsort(b, kind="stable")
    counts = np.bincount(b, minlength=n_buckets)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.empty(m, dtype=np.int64)
    rank[order] = np.arange(m) - np.repeat(starts, counts)
    key = rank * n_buckets + b
    return perm[np.argsort(key, kind="stable")[:n_samples]]


def voxel_downsample(
    points: np.ndarray, normals: np.ndarray | None, voxel_m: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """Average points (and normals, renormalised) per cubic voxel of side ``voxel_m``.

    Args:
        points: ``(N, 3)`` m. normals: ``(N, 3)`` unit or None.

    Returns:
        ``(M, 3)`` points and ``(M, 3)`` normals (or None), voxels in a deterministic order.
    """
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    out = np.stack([np.bincount(inverse, points[:, k]) for k in range(3)], axis=1) / counts[:, None]
    if normals is None:
        return out, None
    nsum = np.stack([np.bincount(inverse, normals[:, k]) for k in range(3)], axis=1)
    norm = np.linalg.norm(nsum, axis=1, keepdims=True)
    return out, nsum / np.where(norm > 0.0, norm, 1.0)


def focal_length_px(xyz: np.ndarray) -> float | None:
    """The focal length (pixels) of an organized cloud, from the angle between the rays of
    horizontally adjacent pixels (``1 / f`` at the image centre, for any axis convention):
    ``1 / median angle`` over the central fifth of the image, rows and columns (off-centre the
    angle shrinks, by 8 % at a 640×480 Kinect image's top row); ``None`` with fewer than 10
    valid pairs.
    """
    H, W = xyz.shape[:2]
    rows = slice(2 * H // 5, H - 2 * H // 5 + 1, max(1, H // 40))
    a = np.asarray(xyz[rows, 2 * W // 5: W - 2 * W // 5 + 1], dtype=np.float64)
    p, q = a[:, :-1].reshape(-1, 3), a[:, 1:].reshape(-1, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", p, q) / (np.linalg.norm(p, axis=1) * np.linalg.norm(q, axis=1))
    cos = cos[np.isfinite(cos)]
    if cos.shape[0] < 10:
        return None
    angle = float(np.median(np.arccos(np.clip(cos, -1.0, 1.0))))
    return 1.0 / angle if angle > 0 else None


def surface_points(
    xyz: np.ndarray, cfg: IcpConfig, rng: np.random.Generator, max_points: int | None = None,
    *, compiled: bool = True, focal_px: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points of an organized scan away from depth edges, with plane-fit normals.

    Steps: range gate and depth-edge mask (radius ``max(edge_radius_px, normal_radius_px)``, so no
    plane-fit window crosses an edge); a random subset of at most ``max_points`` candidate
    pixels (all when ``None``); normals by :func:`organized_normals` (pixels without a normal are
    dropped).

    Args:
        xyz: organized cloud ``(H, W, 3)`` in the sensor frame, NaN for missing points.
        cfg: parameters (``edge_*``, ``normal_*``, ``*_range_m``).
        rng: random generator for the subset.
        focal_px: the scan's focal length in pixels, which scales windows configured as ``None``
            (:meth:`IcpConfig.window_radii`); ``None``: estimated from ``xyz``
            (:func:`focal_length_px`) when a window needs it.

    Returns:
        ``points`` ``(n, 3)`` and unit ``normals`` ``(n, 3)`` in the sensor frame.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if focal_px is None and None in (cfg.edge_radius_px, cfg.normal_radius_px):
        focal_px = focal_length_px(xyz)
    edge_radius, normal_radius = cfg.window_radii(focal_px)
    # a normal window must not straddle an edge either, hence the larger of the two radii
    radius = max(edge_radius, normal_radius)
    if compiled:
        xyz = np.ascontiguousarray(xyz)
        keep = kernels.keep_mask(xyz, float(cfg.min_range_m), float(cfg.max_range_m),
                                 float(cfg.edge_jump_rel), float(cfg.edge_jump_abs_m), int(radius))
        rows, cols = kernels.nonzero_2d(keep)
    else:
        rng_m = _range_m(xyz)
        with np.errstate(invalid="ignore"):
            keep = (rng_m >= cfg.min_range_m) & (rng_m <= cfg.max_range_m)
        keep &= ~_edge_mask_from_range(rng_m, cfg.edge_jump_rel, cfg.edge_jump_abs_m, radius)
        rows, cols = np.nonzero(keep)
    if max_points is not None and rows.shape[0] > max_points:
        pick = rng.choice(rows.shape[0], size=max_points, replace=False)
        rows, cols = rows[pick], cols[pick]
    # the mask's radius is at least the normal window's: no window crosses an edge or the
    # border, but a window may hold holes (they are skipped there), so the sums check validity
    normals, ok = organized_normals(xyz, rows, cols, normal_radius, cfg.normal_min_points,
                                    compiled=compiled)
    return xyz[rows[ok], cols[ok]], normals[ok]


def select_scan_points(
    xyz: np.ndarray, cfg: IcpConfig, rng: np.random.Generator, *, compiled: bool = True,
    focal_px: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The ICP source points of one organized scan: away from edges, with normals, sampled.

    :func:`surface_points` on a random subset of at most ``candidate_factor · n_pairs`` candidate
    pixels (bounds the cost), then ``cfg.n_pairs`` points by normal-space (or uniform) sampling.

    Returns:
        ``points`` ``(n, 3)`` and unit ``normals`` ``(n, 3)`` in the sensor frame, ``n <= n_pairs``.
    """
    points, normals = surface_points(xyz, cfg, rng, max_points=cfg.candidate_factor * cfg.n_pairs,
                                     compiled=compiled, focal_px=focal_px)
    return _sample(points, normals, cfg, rng, compiled)


def _sample(
    points: np.ndarray, normals: np.ndarray, cfg: IcpConfig, rng: np.random.Generator,
    compiled: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    if cfg.sampling == "normal_space":
        idx = normal_space_sample(normals, cfg.n_pairs, cfg.n_buckets, rng, compiled=compiled)
    else:
        idx = rng.permutation(points.shape[0])[: cfg.n_pairs]
    return points[idx], normals[idx]


def estimate_normals(points: np.ndarray, radius_m: float, max_nn: int = 30,
                     viewpoint: np.ndarray | None = None) -> np.ndarray:
    """Normals of an unorganized cloud (a map) with Open3D's hybrid-radius plane fit.

    Args:
        points: ``(N, 3)`` m.
        radius_m: neighbourhood radius. max_nn: at most this many neighbours.
        viewpoint: ``(3,)`` if given, normals are oriented towards it.

    Returns:
        ``(N, 3)`` unit normals.
    """
    import open3d as o3d  # heavy import kept local

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    if viewpoint is not None:
        pcd.orient_normals_towards_camera_location(np.asarray(viewpoint, dtype=np.float64))
    return np.asarray(pcd.normals)
