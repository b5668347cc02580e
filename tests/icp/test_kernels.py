"""The compiled ICP kernels (``pipelines.icp.kernels``) against their NumPy references.

Integer and mask outputs must be equal; float outputs are held to the tolerance each kernel's
docstring states: bit for bit where the kernel performs the reference's operations in its order
(back-projection, integral-image moments, closed-form normals), rounding level elsewhere
(gathered moments 4e-15 of the window's trace, normals 1e-10, ICP poses 1e-12 m / 1e-12 rad). Edge cases: NaN holes,
zero and infinite ranges, image borders, images smaller than the window, a single valid pixel,
no valid pixel, fewer map points than neighbours asked for, duplicate map points.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from formats import records as r
from formats.decode import depth_to_cloud
from pipelines import lie
from pipelines.icp import kernels as K
from pipelines.icp import preprocess as P
from pipelines.icp.config import IcpConfig
from pipelines.icp.map import IcpMap
from pipelines.icp.registration import register

SEED = 3


def scene(seed: int, H: int = 48, W: int = 64) -> np.ndarray:
    """A noisy tilted wall with a box in front (depth jumps), NaN holes and blobs, a hole on the
    border, one NaN coordinate, zero-depth pixels and a far patch beyond the range gate."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    f = 0.9 * W
    rays = np.stack([(u - W / 2) / f, (v - H / 2) / f, np.ones((H, W))], axis=-1)
    n = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 1.0])
    depth = rng.uniform(1.5, 4.0) / (rays @ (n / np.linalg.norm(n)))
    r0, c0 = rng.integers(3, H // 2), rng.integers(3, W // 2)
    depth[r0:r0 + H // 3, c0:c0 + W // 3] *= rng.uniform(0.4, 0.8)
    depth[-H // 4:, :W // 6] *= 2.5  # beyond max_range_m
    depth = depth + rng.normal(scale=0.002, size=depth.shape)
    xyz = rays * depth[..., None]
    xyz[rng.random((H, W)) < 0.03] = np.nan
    rh, ch = rng.integers(0, H - 4), rng.integers(0, W - 4)
    xyz[rh:rh + 4, ch:ch + 4] = np.nan
    xyz[rng.integers(0, H), rng.integers(0, W), rng.integers(0, 3)] = np.nan
    xyz[0, rng.integers(0, W)] = np.nan
    xyz[rng.integers(0, H), rng.integers(0, W)] = 0.0  # zero range: below min_range_m
    return xyz


def single_valid_pixel(H: int = 20, W: int = 30, at: tuple[int, int] = (10, 15)) -> np.ndarray:
    xyz = np.full((H, W, 3), np.nan)
    xyz[at] = [0.1, -0.2, 2.0]
    return xyz


SPECIAL = {
    "single valid pixel": single_valid_pixel(),
    "single valid pixel on the border": single_valid_pixel(at=(0, 29)),
    "no valid pixel": np.full((12, 16, 3), np.nan),
    "all zero": np.zeros((12, 16, 3)),
    "with inf": np.where(np.arange(16)[None, :, None] == 5, np.inf, scene(9, 12, 16)),
    "one row": scene(4, 48, 64)[20:21],
    "smaller than the window": scene(5)[10:15, 20:29],
    "plane": np.stack(np.broadcast_arrays(*np.meshgrid(np.linspace(-1, 1, 40), np.linspace(-1, 1, 30)),
                                          np.full((30, 40), 2.0)), axis=-1).astype(np.float64),
}
CLOUDS = {f"scene {s}": scene(s) for s in range(4)} | SPECIAL


def _reference_keep(xyz: np.ndarray, cfg: IcpConfig) -> np.ndarray:
    rng_m = P._range_m(xyz)
    with np.errstate(invalid="ignore"):
        keep = (rng_m >= cfg.min_range_m) & (rng_m <= cfg.max_range_m)
    radius = max(cfg.window_radii(None))  # the reference radii (2, 3) unless set
    return keep & ~P._edge_mask_from_range(rng_m, cfg.edge_jump_rel, cfg.edge_jump_abs_m, radius)


# --- scan preparation ---------------------------------------------------------------------


@pytest.mark.parametrize("H, W", [(2, 1), (7, 5), (48, 64), (120, 160)])
def test_cloud_from_depth_is_the_decoders_cloud_bit_for_bit(H: int, W: int) -> None:
    rng = np.random.default_rng(H * W)
    depth = rng.uniform(0.3, 6.0, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.2] = np.nan  # 16UC1 zeros decode to NaN
    header = r.Header(0, "camera_depth_optical_frame")
    K_ = np.array([[0.9 * W + 0.37, 0, W / 2 - 0.41], [0, 0.88 * W + 0.11, H / 2 + 0.23], [0, 0, 1]])
    info = r.CameraInfo(header, H, W, "plumb_bob", np.zeros(5), K_, np.eye(3), np.zeros((3, 4)))
    want = depth_to_cloud(r.DepthImage(header, "32FC1", depth), info).xyz
    got = P.DepthScan(depth, K_[0, 0], K_[1, 1], K_[0, 2], K_[1, 2]).cloud()
    np.testing.assert_array_equal(got, want)  # NaN where NaN, every other bit equal
    assert got.dtype == np.float64 and got.shape == (H, W, 3)


@pytest.mark.parametrize("name", list(CLOUDS))
@pytest.mark.parametrize("radius", [0, 1, 2, 3, 5])
def test_edge_mask_equals_the_reference(name: str, radius: int) -> None:
    xyz = CLOUDS[name]
    for jump_rel, jump_abs_m in [(0.05, 0.02), (0.0, 0.004), (0.01, 0.0)]:
        np.testing.assert_array_equal(
            P.depth_edge_mask(xyz, jump_rel, jump_abs_m, radius),
            P.depth_edge_mask(xyz, jump_rel, jump_abs_m, radius, compiled=False))


@pytest.mark.parametrize("name", list(CLOUDS))
@pytest.mark.parametrize("edge_radius", [0, 1, 3])
def test_candidate_mask_and_its_pixels_equal_the_reference(name: str, edge_radius: int) -> None:
    xyz = CLOUDS[name]
    cfg = IcpConfig().replace(edge_radius_px=edge_radius, normal_radius_px=max(edge_radius, 1),
                              normal_min_points=3)
    radius = max(cfg.window_radii(None))
    keep = K.keep_mask(np.ascontiguousarray(xyz), cfg.min_range_m, cfg.max_range_m,
                       cfg.edge_jump_rel, cfg.edge_jump_abs_m, radius)
    want = _reference_keep(xyz, cfg)
    np.testing.assert_array_equal(keep, want)
    rows, cols = K.nonzero_2d(keep)
    want_rows, want_cols = np.nonzero(want)
    np.testing.assert_array_equal(rows, want_rows)
    np.testing.assert_array_equal(cols, want_cols)
    assert rows.dtype == cols.dtype == np.int64


def _pixels(xyz: np.ndarray, seed: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Random pixels anywhere (borders, holes), plus every corner."""
    rng = np.random.default_rng(seed)
    H, W = xyz.shape[:2]
    rows = np.concatenate([rng.integers(0, H, m), [0, 0, H - 1, H - 1]])
    cols = np.concatenate([rng.integers(0, W, m), [0, W - 1, 0, W - 1]])
    return rows.astype(np.int64), cols.astype(np.int64)


@pytest.mark.parametrize("name", list(CLOUDS))
@pytest.mark.parametrize("k", [1, 3, 4])
def test_window_moments_equal_the_reference(name: str, k: int) -> None:
    xyz = np.ascontiguousarray(CLOUDS[name])
    rows, cols = _pixels(xyz, k, 300)
    n, S = K.moments_integral(xyz, rows, cols, k)
    n_ref, S_ref = P._window_cov_integral(xyz, rows, cols, k)
    np.testing.assert_array_equal(n, n_ref)
    np.testing.assert_array_equal(S, S_ref)  # the same sums in the same order
    n, S = K.moments_gathered(xyz, rows, cols, k)
    n_ref, S_ref = P._window_cov_gathered(xyz, rows, cols, k)
    np.testing.assert_array_equal(n, n_ref)
    # rounding of the window's own spread: 4e-15 of its trace (windows across a depth jump
    # spread over metres; a plane's 2 cm window agrees to ~1e-19 m²)
    trace = S_ref[0] + S_ref[3] + S_ref[5]
    assert np.all(np.abs(S - S_ref) <= 4e-15 * trace + 1e-20)


def test_closed_form_normals_equal_the_reference_bit_for_bit() -> None:
    rng = np.random.default_rng(SEED)
    m = 3000
    Q = np.linalg.qr(rng.normal(size=(m, 3, 3)))[0]
    spread = np.stack([rng.uniform(1e-2, 1.0, m), rng.uniform(1e-2, 1.0, m),
                       rng.uniform(1e-8, 1e-3, m)], axis=1)
    C = np.einsum("nij,nj,nkj->nik", Q, spread, Q)
    C[:20] = np.eye(3) * 0.3  # isotropic: the reference falls back to eigh
    C[20:40] = np.einsum("ni,nj->nij", Q[20:40, :, 0], Q[20:40, :, 0])  # a line
    C[40] = np.nan
    C[41] = 0.0
    S = np.stack([C[:, i, j] for i, j in P._TRIU])
    got, good = K.smallest_eigvecs(np.ascontiguousarray(S))
    want = P._smallest_eigenvectors_sym(*S)
    assert 0.95 < good.mean() < 1.0 and not good[:20].any() and not good[40:42].any()
    np.testing.assert_array_equal(got[good], want[good])
    assert np.all(np.isnan(got[~good]))  # the caller's eigh fallback fills these


@pytest.mark.parametrize("name", list(CLOUDS))
@pytest.mark.parametrize("n_requests", [40, 4000])  # gathered windows, integral images
def test_organized_normals_equal_the_reference(name: str, n_requests: int) -> None:
    xyz = CLOUDS[name]
    rows, cols = _pixels(xyz, n_requests, n_requests)
    got, ok = P.organized_normals(xyz, rows, cols, 3, 12)
    want, ok_ref = P.organized_normals(xyz, rows, cols, 3, 12, compiled=False)
    np.testing.assert_array_equal(ok, ok_ref)
    gathered = rows.shape[0] * 49 < P._GATHER_PER_PIXEL * xyz.shape[0] * xyz.shape[1]
    if gathered:
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)
    else:
        np.testing.assert_array_equal(got, want)
    assert np.all(got[~ok] == 0.0)


@pytest.mark.parametrize("m, n_samples, n_buckets", [(0, 10, 3), (5, 10, 3), (10, 10, 3),
                                                     (11, 10, 3), (500, 100, 3), (500, 499, 7),
                                                     (2000, 300, 1), (2000, 300, 50)])
def test_normal_space_sampling_draws_the_same_points(m: int, n_samples: int, n_buckets: int) -> None:
    rng = np.random.default_rng(m + n_samples)
    normals = rng.normal(size=(m, 3))
    normals[: m // 2] = [0.0, 0.0, 1.0]  # one crowded bucket
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    got = P.normal_space_sample(normals, n_samples, n_buckets, np.random.default_rng(1))
    want = P.normal_space_sample(normals, n_samples, n_buckets, np.random.default_rng(1),
                                 compiled=False)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("name", list(CLOUDS))
@pytest.mark.parametrize("n_pairs", [30, 800])
def test_scan_points_equal_the_reference(name: str, n_pairs: int) -> None:
    xyz = CLOUDS[name]
    cfg = IcpConfig().replace(n_pairs=n_pairs, min_pairs=min(30, n_pairs))
    for fn in (P.select_scan_points, P.surface_points):
        pts, nrm = fn(xyz, cfg, np.random.default_rng(7))
        pts_ref, nrm_ref = fn(xyz, cfg, np.random.default_rng(7), compiled=False)
        np.testing.assert_array_equal(pts, pts_ref)  # the same pixels
        np.testing.assert_allclose(nrm, nrm_ref, rtol=0, atol=1e-10)
    if name in ("no valid pixel", "single valid pixel", "all zero"):
        assert pts.shape == (0, 3)


# --- k-d tree -------------------------------------------------------------------------------


def _tree_cases() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(SEED)
    slab = rng.uniform(-1, 1, (5000, 3)) * [1, 1, 0.02]
    dup = np.repeat(rng.uniform(-1, 1, (300, 3)), 3, axis=0)  # every point three times
    line = np.column_stack([np.linspace(0, 1, 200), np.zeros(200), np.zeros(200)])
    return {"slab": slab, "duplicates": dup, "line": line, "one point": np.array([[0.1, 0.2, 0.3]]),
            "all equal": np.tile([[0.5, 0.5, 0.5]], (40, 1)), "two points": np.array([[0, 0, 0.0], [1, 0, 0]])}


@pytest.mark.parametrize("name", list(_tree_cases()))
@pytest.mark.parametrize("leaf_size", [1, 8, 16])
def test_kdtree_finds_the_neighbours_scipy_finds(name: str, leaf_size: int) -> None:
    pts = _tree_cases()[name]
    tree = K.kdtree_build(pts, leaf_size)
    ref = cKDTree(pts)
    rng = np.random.default_rng(leaf_size)
    x = np.concatenate([pts[rng.integers(0, len(pts), 50)] + rng.normal(scale=0.01, size=(50, 3)),
                        rng.uniform(-1.5, 1.5, (300, 3)), pts[:5]])  # exact hits too
    np.testing.assert_array_equal(np.sort(tree.order), np.arange(len(pts)))
    np.testing.assert_array_equal(tree.points, pts[tree.order])
    for k in (1, 2, 3, 5):
        for bound in (0.05, 0.3, 10.0):
            d, i = K.kdtree_query(tree, x, k, bound)
            d_ref, i_ref = ref.query(x, k=k, distance_upper_bound=bound)
            d_ref, i_ref = d_ref.reshape(-1, k), i_ref.reshape(-1, k)
            np.testing.assert_allclose(d, d_ref, rtol=1e-15, atol=0)
            found = np.isfinite(d_ref)
            np.testing.assert_array_equal(i >= 0, found)
            # the points returned are at the distances returned (among points at equal distance,
            # duplicates or a query midway between two, either may come first), each once
            at = np.linalg.norm(pts[np.where(found, i, 0)] - x[:, None, :], axis=2)
            np.testing.assert_allclose(at[found], d[found], rtol=1e-15, atol=1e-15)
            for row, f in zip(i, found):
                assert len(set(row[f])) == f.sum()
            np.testing.assert_array_equal(K.kdtree_has_within(tree, x, bound), found[:, 0])


def test_map_novelty_equals_scipys() -> None:
    rng = np.random.default_rng(SEED)
    floor = np.column_stack([rng.uniform(0, 2, 4000), rng.uniform(0, 2, 4000), np.zeros(4000)])
    m = IcpMap(floor, np.tile([0, 0, 1.0], (4000, 1)))
    x = rng.uniform(-0.5, 2.5, (2000, 3)) * [1, 1, 0.05]
    np.testing.assert_array_equal(m.novel_mask(x, 0.05), m.novel_mask(x, 0.05, compiled=False))
    assert 0.1 < m.novel_mask(x, 0.05).mean() < 0.9
    np.testing.assert_array_equal(m.kdtree_normals, m.normals[m.kdtree.order])


# --- registration ---------------------------------------------------------------------------

T_WORLD_SENSOR = lie.pose(lie.so3_exp(np.array([0.1, -0.2, 0.7])), np.array([2.1, 1.9, 1.2]))


def _registration_case(scenes: SimpleNamespace, which: str, seed: int):
    rng = np.random.default_rng(seed)
    rects = getattr(scenes, which)()
    pts, nrm = scenes.sample(rects, 2500.0 if which != "corridor" else 400.0, rng)
    target = IcpMap(pts, nrm)
    src, src_n = scenes.sample(rects, 150.0 if which != "corridor" else 20.0, rng, margin_m=0.05)
    src = src + rng.normal(scale=0.003, size=src.shape)
    q, nq = scenes.to_frame(T_WORLD_SENSOR, src, src_n)
    offset = lie.se3_exp(rng.normal(scale=[0.02] * 3 + [0.03] * 3))
    return q, nq, target, T_WORLD_SENSOR @ offset


@pytest.mark.parametrize("which", ["room_with_boxes", "corridor", "single_plane"])
@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("preset", ["paper", "default"])
def test_compiled_icp_equals_the_numpy_loop(scenes: SimpleNamespace, which: str, seed: int,
                                            preset: str) -> None:
    q, nq, target, T0 = _registration_case(scenes, which, seed)
    cfg = IcpConfig.paper() if preset == "paper" else IcpConfig()
    got = register(q, nq, target, T0, cfg)
    want = register(q, nq, target, T0, cfg, compiled=False)
    assert (got.n_kept, got.n_rejected_distance, got.n_rejected_normal, got.iterations,
            got.converged) == (want.n_kept, want.n_rejected_distance, want.n_rejected_normal,
                               want.iterations, want.converged)
    np.testing.assert_allclose(got.T_target_source, want.T_target_source, rtol=0, atol=1e-12)
    scale = np.abs(want.A).max()
    np.testing.assert_allclose(got.A, want.A, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(got.B, want.B, rtol=0, atol=1e-12 * np.abs(want.B).max())
    np.testing.assert_allclose(got.eigenvalues, want.eigenvalues, rtol=0, atol=1e-12 * scale)
    assert got.residual_rms_m == pytest.approx(want.residual_rms_m, rel=1e-9, abs=1e-15)
    assert got.length_scale_m == pytest.approx(want.length_scale_m, rel=1e-12)


@pytest.mark.parametrize("n_source", [0, 1, 5])
def test_compiled_icp_with_too_few_points(scenes: SimpleNamespace, n_source: int) -> None:
    q, nq, target, T0 = _registration_case(scenes, "room_with_boxes", 0)
    far = q[:n_source] + 100.0  # no map point within reach either
    for src in (q[:n_source], far):
        got = register(src, nq[:n_source], target, T0, IcpConfig())
        want = register(src, nq[:n_source], target, T0, IcpConfig(), compiled=False)
        assert got.n_kept == want.n_kept < 6 and np.isnan(got.residual_rms_m)
        assert got.iterations == want.iterations == 1
        np.testing.assert_array_equal(got.T_target_source, T0)
        assert got.length_scale_m == pytest.approx(want.length_scale_m, rel=1e-12)


def test_compiled_icp_on_a_map_smaller_than_the_candidate_count(scenes: SimpleNamespace) -> None:
    target = IcpMap(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), np.tile([0.0, 0.0, 1.0], (2, 1)))
    rng = np.random.default_rng(1)
    q = rng.uniform(-0.1, 0.1, (50, 3))
    nq = np.tile([0.0, 0.0, 1.0], (50, 1))
    got = register(q, nq, target, np.eye(4), IcpConfig())
    want = register(q, nq, target, np.eye(4), IcpConfig(), compiled=False)
    assert (got.n_kept, got.iterations) == (want.n_kept, want.iterations)
    np.testing.assert_allclose(got.T_target_source, want.T_target_source, rtol=0, atol=1e-12)


def test_solve_is_the_minimum_norm_least_squares_solution() -> None:
    rng = np.random.default_rng(SEED)
    for rank in (6, 5, 3):
        J = rng.normal(size=(40, rank)) @ rng.normal(size=(rank, 6))
        A = J.T @ J
        g = rng.normal(size=6)
        length = float(rng.uniform(0.5, 3.0))
        out = np.empty(6)
        K._solve(A, g, length, out)
        d = np.array([1 / length] * 3 + [1.0] * 3)
        want = np.linalg.lstsq(A * d[:, None] * d[None, :], -g * d, rcond=1e-10)[0] * d
        np.testing.assert_allclose(out, want, rtol=0, atol=1e-9 * np.abs(want).max())
