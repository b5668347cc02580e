"""Per-scan ICP time at the paper's settings, ours against Open3D's ``registration_icp``.

A synthetic room (floor, four walls, boxes) sampled to a few hundred thousand map points; each
"scan" is 3000 points of it seen from a random pose, started from a small pose offset. Both
implementations get the same pairs' inputs: source points, the map with normals, 0.25 m, 25
iterations (Open3D's early stop disabled). Our k-d tree is built once per map version, as in a
run; Open3D builds its own inside every call, which is part of what its call costs.

Usage: ``python benchmarks/icp_core.py [--scans 20] [--map-points 300000] [--out icp_core.json]``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import open3d as o3d

from pipelines import lie
from pipelines.icp.config import IcpConfig
from pipelines.icp.map import IcpMap
from pipelines.icp.registration import register

BOXES = [([0.6, 0.7, 0.0], [0.5, 0.4, 0.6]), ([2.9, 1.0, 0.0], [0.4, 0.7, 0.9]), ([1.5, 3.0, 0.0], [0.8, 0.5, 0.4])]


def _rects() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    e = np.eye(3)
    out = [(np.zeros(3), 4 * e[0], 4 * e[1]), (np.zeros(3), 4 * e[1], 2.5 * e[2]),
           (4 * e[0], 4 * e[1], 2.5 * e[2]), (np.zeros(3), 4 * e[0], 2.5 * e[2]),
           (4 * e[1], 4 * e[0], 2.5 * e[2])]
    for lo, (sx, sy, sz) in BOXES:
        o = np.array(lo)
        out += [(o + sz * e[2], sx * e[0], sy * e[1]), (o, sy * e[1], sz * e[2]),
                (o + sx * e[0], sy * e[1], sz * e[2]), (o, sx * e[0], sz * e[2]),
                (o + sy * e[1], sx * e[0], sz * e[2])]
    return out


def _sample(n_total: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    rects = _rects()
    area = np.array([np.linalg.norm(np.cross(u, v)) for _, u, v in rects])
    counts = rng.multinomial(n_total, area / area.sum())
    pts, nrm = [], []
    for (o, u, v), k in zip(rects, counts):
        s, t = rng.uniform(size=(2, k))
        pts.append(o + s[:, None] * u + t[:, None] * v)
        n = np.cross(u, v)
        nrm.append(np.tile(n / np.linalg.norm(n), (k, 1)))
    return np.vstack(pts), np.vstack(nrm)


def _stats(ms: list[float]) -> dict[str, float]:
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--map-points", type=int, default=300_000)
    ap.add_argument("--out", default="icp_core.json")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    cfg = IcpConfig.paper()
    map_pts, map_nrm = _sample(args.map_points, rng)
    map_pts += rng.normal(scale=0.003, size=map_pts.shape)
    t0 = time.perf_counter()
    target = IcpMap(map_pts, map_nrm)
    build_ms = (time.perf_counter() - t0) * 1e3
    o3d_target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(map_pts))
    o3d_target.normals = o3d.utility.Vector3dVector(map_nrm)
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0,
                                                              max_iteration=cfg.max_iterations)
    ours_ms, o3d_ms, gaps_mm = [], [], []
    for _ in range(args.scans):
        T_ws = lie.pose(lie.so3_exp(rng.normal(scale=0.3, size=3)), rng.uniform([1.5, 1.5, 0.8], [2.5, 2.5, 1.5]))
        pts, nrm = _sample(cfg.n_pairs, rng)
        pts += rng.normal(scale=0.005, size=pts.shape)
        q, nq = (pts - T_ws[:3, 3]) @ T_ws[:3, :3], nrm @ T_ws[:3, :3]
        T0 = T_ws @ lie.se3_exp(rng.normal(scale=[0.02] * 3 + [0.03] * 3))
        t0 = time.perf_counter()
        ours = register(q, nq, target, T0, cfg)
        ours_ms.append((time.perf_counter() - t0) * 1e3)
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q))
        t0 = time.perf_counter()
        ref = o3d.pipelines.registration.registration_icp(src, o3d_target, cfg.reject_distance_m, T0, est, crit)
        o3d_ms.append((time.perf_counter() - t0) * 1e3)
        gaps_mm.append(float(np.linalg.norm(ours.T_target_source[:3, 3] - np.asarray(ref.transformation)[:3, 3])) * 1e3)
    result = {
        "map_points": int(len(target)),
        "pairs": cfg.n_pairs,
        "iterations": cfg.max_iterations,
        "scans": args.scans,
        "map_tree_build_ms": build_ms,
        "ours": _stats(ours_ms),
        "open3d": _stats(o3d_ms),
        "ratio_ours_over_open3d_median": float(np.median(ours_ms) / np.median(o3d_ms)),
        "max_translation_gap_mm": float(max(gaps_mm)),
    }
    print(json.dumps(result, indent=2))
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(result, fh, indent=2)


if __name__ == "__main__":
    main()
