"""Speed and memory of the ICP pipeline: per-scan ICP against the NumPy reference, Open3D and
small_gicp, scan preparation, whole-run real-time factor with its stage split, reading and decoding,
numba compile time, memory.

Usage: ``python benchmarks/icp.py [--quick] [--out bench_out/icp.json] [--work bench_out/icp_logs]
[--seed 0] [--compare-with DIR]``. ``benchmarks/README.md`` lists what each part prints and every
JSON key.

0. ``kernels``: seconds a fresh interpreter spends compiling the ICP kernels with an empty numba
   cache (a user's first run), and loading them from the cache (every later run).
1. ``core``: per-scan ICP milliseconds at the paper's settings (``IcpConfig.paper()``: 3000
   pairs, 25 fixed iterations) and with the default convergence stop, against the simulated map
   (every point of the ``.map.ply``, no voxel grid), on scans of a simulated ``kinect-circle``
   log pre-aligned with the ground-truth pose plus a seeded offset; on the same inputs, interleaved
   scan by scan: the NumPy reference of the same loop (``register(compiled=False)``), Open3D's
   point-to-plane ``registration_icp`` (same 0.25 m correspondence distance, same 25 iterations,
   its early stop disabled) and small_gicp's ``align`` (``PLANE_ICP``, prebuilt target k-d tree,
   one thread; skipped with a note when small_gicp is not installed). Open3D builds a k-d tree of
   the map inside every call; that build is timed on its own. Scan preparation (back-projection,
   edge mask, normals, sampling) is timed compiled and as the NumPy reference on the same frames.
2. ``runs``: the real-time factor (log duration / wall time of the ``scanloc run`` process,
   interpreter start included) of whole runs, default and paper presets, each in a fresh
   interpreter; a second, profiled run splits the time by stage (cProfile cumulative times);
   reading and decoding the log alone is timed in a third. With ``--compare-with DIR`` every run
   is repeated, alternating, with the packages in ``DIR`` (an earlier version's ``formats/``,
   ``pipelines/``, ``scanloc_cli/``, put first on ``PYTHONPATH``).
3. ``memory``: peak RSS (``resource.getrusage``) and tracemalloc peak of a whole default run on
   two log lengths, each in a fresh interpreter, and the growth per scan.

Logs are simulated with ``scanloc simulate`` into ``--work`` once and reused when present
(the simulator is deterministic, so a cached log is the log the options describe).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from _measure import (  # benchmarks/_measure.py
    peak_rss_mib,
    proc_status_mib,
    stage_seconds,
    table,
    write_result,
)

SCENARIO = "kinect-circle"
PARTS = ("kernels", "core", "runs", "steady", "memory")
LOG_TOPICS = {"depth_image": "/camera/depth/image_raw", "camera_info": "/camera/depth/camera_info",
              "ground_truth": "/mocap/pose", "tf_static": "/tf_static"}


@dataclass(frozen=True)
class Plan:
    """Sizes of one benchmark mode (durations in log seconds)."""

    map_density_per_m2: float
    core_size: str
    core_duration_s: float
    core_scans: int
    run_logs: tuple[tuple[str, float], ...]  # (depth size, duration) of the real-time-factor runs
    memory_size: str
    memory_durations_s: tuple[float, float]
    steady_logs: tuple[tuple[str, float, float], ...] = ()  # (depth size, short, long duration)
    plots: bool = True  # whole runs write their figures (as a user's run does)
    cold_compile: bool = True  # part 0 with an empty numba cache too


FULL = Plan(map_density_per_m2=5000.0, core_size="640x480", core_duration_s=35.0, core_scans=40,
            run_logs=(("160x120", 35.0), ("640x480", 35.0)), memory_size="160x120",
            memory_durations_s=(20.0, 60.0),
            steady_logs=(("160x120", 35.0, 105.0), ("640x480", 35.0, 105.0)))
QUICK = Plan(map_density_per_m2=1000.0, core_size="160x120", core_duration_s=1.0, core_scans=6,
             run_logs=(("160x120", 2.0),), memory_size="160x120", memory_durations_s=(2.0, 4.0),
             steady_logs=(("160x120", 2.0, 4.0),), plots=False, cold_compile=False)

# stage -> (module path suffix, function names); cumulative times from cProfile. Where calls
# nest (the reader's generators), the outermost, i.e. the largest, is taken.
STAGES: dict[str, tuple[str, tuple[str, ...], str]] = {
    "read_decode": ("formats/logreader.py", ("open_log", "messages", "_merged", "_decoded"), "nested"),
    # before the compiled kernels the run back-projected every depth image here; now the scan
    # worker does (DepthScan.cloud), and this stage stays ~0
    "depth_to_cloud": ("formats/decode.py", ("depth_to_cloud",), "sum"),
    "load_map": ("pipelines/icp/runner.py", ("load_map",), "sum"),
    "preprocess": ("pipelines/icp/preprocess.py", ("select_scan_points",), "sum"),
    # with the scan worker (default) preprocessing runs in the worker; the main process only
    # waits for a scan that is not ready yet
    "scan_wait": ("pipelines/icp/worker.py", ("result",), "sum"),
    "icp": ("pipelines/icp/registration.py", ("match_scan",), "sum"),
    "map_update": ("pipelines/icp/localizer.py", ("_maybe_aggregate", "_build_map"), "sum"),
    "filters": ("pipelines/icp/filters.py", ("predict", "update"), "sum"),
    "write_files": ("scanloc_cli/run.py", ("write_outputs",), "sum"),  # ICP's own files inside
    "plots": ("scanloc_cli/run.py", ("write_plots",), "sum"),
}


# --- logs -----------------------------------------------------------------------------------

def simulated_log(work: Path, size: str, duration_s: float, density: float, seed: int) -> Path:
    """``kinect-circle`` log (+ its ``.map.ply``) with these options, simulated once into ``work``."""
    stem = f"{SCENARIO}_{size}_{duration_s:g}s_d{density:g}_seed{seed}"
    log, side = work / f"{stem}.mcap", work / f"{stem}.map.ply"
    if not (log.exists() and side.exists()):
        work.mkdir(parents=True, exist_ok=True)
        _scanloc(["simulate", SCENARIO, "--out", str(log), "--duration", f"{duration_s:g}",
                  "--seed", str(seed), "--set", f"depth_size={size}",
                  "--set", f"map_density_per_m2={density:g}"])
    return log


def _scanloc(args: list[str]) -> float:
    """Run ``scanloc -q ARGS`` in a fresh interpreter; returns its wall time in s."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "scanloc_cli.main", "-q", *args], check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


# --- 1. per-scan ICP against Open3D ---------------------------------------------------------

def _stats(values: list[float]) -> dict[str, float]:
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)),
            "max": float(np.max(values))}


def _pose_error(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) of ``T_true⁻¹ T``."""
    from pipelines import lie

    D = lie.pose_inv(T_true) @ T
    return float(np.linalg.norm(D[:3, 3]) * 1e3), float(np.rad2deg(np.linalg.norm(lie.so3_log(D[:3, :3]))))


def scan_inputs(log_path: Path, n_scans: int, cfg: Any, seed: int) -> list[dict[str, Any]]:
    """Sampled scan points with normals, true sensor pose and a perturbed initial guess per scan;
    the preparation of each depth image timed as a run does it (compiled, from the depth image)
    and as the NumPy reference (the decoder's cloud, then ``select_scan_points(compiled=False)``),
    alternately, with the same generator state (both sample the same points)."""
    import copy

    from formats.decode import depth_to_cloud
    from formats.logreader import open_log
    from formats.poses import pose_matrix
    from pipelines import lie
    from pipelines.common.frames import FrameTree
    from pipelines.icp.preprocess import organized_cloud, reference_grid, select_scan_points
    from pipelines.icp.runner import depth_scan

    rng = np.random.default_rng(seed)
    tf, info, gt, depths = FrameTree(), None, {}, []
    with open_log(log_path) as log:
        for m in log.messages(LOG_TOPICS):
            if m.role == "tf_static":
                tf.add(m.record, static=True)
            elif m.role == "camera_info":
                info = m.record
            elif m.role == "ground_truth":
                gt[m.t_ns] = pose_matrix(m.record)
            elif len(depths) < n_scans:
                depths.append((m.t_ns, m.record))
    assert info is not None, f"{log_path}: no camera info"
    gt_t = np.array(sorted(gt))
    select_scan_points(depth_scan(depths[0][1], info).cloud(), cfg, np.random.default_rng(0))  # loaded
    scans = []
    for t_ns, depth in depths:
        ref_rng = copy.deepcopy(rng)
        t0 = time.perf_counter()  # as localizer.prepare_scan: the reference grid, then the points
        scan, focal = reference_grid(depth_scan(depth, info), cfg, rng)
        points, normals = select_scan_points(organized_cloud(scan), cfg, rng, focal_px=focal)
        prep_ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        cloud = depth_to_cloud(depth, info)
        ref_cloud, ref_focal = reference_grid(cloud.xyz, cfg, ref_rng)
        ref_points, _ = select_scan_points(ref_cloud, cfg, ref_rng, compiled=False,
                                           focal_px=ref_focal)
        prep_ref_ms = (time.perf_counter() - t0) * 1e3
        # a decimated depth image back-projects with its own intrinsics: the same points to 1e-12
        assert points.shape == ref_points.shape and np.allclose(points, ref_points, rtol=0,
                                                                 atol=1e-12), \
            "compiled and NumPy preparation sampled differently"
        T_body_sensor = tf.lookup("base_link", cloud.header.frame_id)
        assert T_body_sensor is not None, f"{log_path}: no base_link -> {cloud.header.frame_id}"
        t_gt = int(gt_t[np.argmin(np.abs(gt_t - t_ns))])  # mocap at 120 Hz holds every 10 Hz scan stamp
        T_true = gt[t_gt] @ T_body_sensor
        # a pre-alignment error of the size a filter's prediction leaves: ~2 cm, ~1°
        T0 = T_true @ lie.se3_exp(rng.normal(scale=[0.01] * 3 + [0.012] * 3))
        scans.append({"points": points, "normals": normals, "T_true": T_true, "T0": T0,
                      "preprocess_ms": prep_ms, "preprocess_reference_ms": prep_ref_ms,
                      "pixels": int(depth.depth_m.size)})
    return scans


def _small_gicp() -> Any:
    try:
        import small_gicp
    except ImportError:
        return None
    return small_gicp


def core_benchmark(log_path: Path, n_scans: int, seed: int) -> dict[str, Any]:
    """Part 1: our ``register`` (compiled and the NumPy reference), Open3D's
    ``registration_icp`` and small_gicp's ``align`` on the same scans and map."""
    import open3d as o3d

    from formats.pointcloud_io import read_map
    from pipelines.icp.config import IcpConfig
    from pipelines.icp.map import IcpMap
    from pipelines.icp.registration import register

    settings = {"paper": IcpConfig.paper(), "stop": IcpConfig.paper().replace(
        stop_rotation_rad=IcpConfig().stop_rotation_rad, stop_translation_m=IcpConfig().stop_translation_m)}
    cfg = settings["paper"]
    map_pts, map_nrm = read_map(log_path.with_name(log_path.name.replace(".mcap", ".map.ply")))
    assert map_nrm is not None
    map_pts, map_nrm = map_pts.astype(np.float64), map_nrm.astype(np.float64)
    IcpMap(map_pts[:100], map_nrm[:100])  # loads the compiled tree before it is timed
    t0 = time.perf_counter()
    target = IcpMap(map_pts, map_nrm)  # every map point: no voxel grid
    tree_ms = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    target.tree  # noqa: B018 - SciPy's tree, which the NumPy reference searches
    scipy_tree_ms = (time.perf_counter() - t0) * 1e3
    o3d_target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(map_pts))
    o3d_target.normals = o3d.utility.Vector3dVector(map_nrm)
    o3d_tree_ms = []
    for _ in range(3):
        t0 = time.perf_counter()
        o3d.geometry.KDTreeFlann(o3d_target)
        o3d_tree_ms.append((time.perf_counter() - t0) * 1e3)
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    crit, crit1 = (o3d.pipelines.registration.ICPConvergenceCriteria(
        relative_fitness=0.0, relative_rmse=0.0, max_iteration=k) for k in (cfg.max_iterations, 1))
    sg = _small_gicp()
    sg_note = None
    if sg is None:
        sg_note = "small_gicp is not installed (pip install small_gicp, or the bench extra): column skipped"
    else:
        t0 = time.perf_counter()
        sg_target = sg.PointCloud(map_pts)
        sg_tree = sg.KdTree(sg_target, num_threads=1)
        sg_tree_ms = (time.perf_counter() - t0) * 1e3
        # its Python PointCloud takes no normals: it estimates its own (20 neighbours), once
        sg.estimate_normals(sg_target, sg_tree, num_neighbors=20, num_threads=1)
    scans = scan_inputs(log_path, n_scans, cfg, seed)
    register(scans[0]["points"], scans[0]["normals"], target, scans[0]["T0"], cfg)  # loaded, not timed
    times: dict[str, list[float]] = {}
    iters: dict[str, list[int]] = {}
    errs: dict[str, list[tuple[float, float]]] = {}
    pairs = []

    def timed(name: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        times.setdefault(name, []).append((time.perf_counter() - t0) * 1e3)
        return out

    for s in scans:
        q, nq, T0 = s["points"], s["normals"], s["T0"]
        for key, c in settings.items():  # one after the other on each scan: the same load
            res = timed(f"ours_{key}", register, q, nq, target, T0, c)
            ref = timed(f"reference_{key}", register, q, nq, target, T0, c, compiled=False)
            iters.setdefault(f"ours_{key}", []).append(res.iterations)
            errs.setdefault(f"ours_{key}", []).append(_pose_error(res.T_target_source, s["T_true"]))
            errs.setdefault(f"reference_{key}", []).append(_pose_error(ref.T_target_source, s["T_true"]))
            if sg is not None:
                stop = c.stop_rotation_rad is not None and c.stop_translation_m is not None
                r = timed(f"small_gicp_{key}", sg.align, sg_target, sg.PointCloud(q), sg_tree,
                          init_T_target_source=T0, registration_type="PLANE_ICP",
                          max_correspondence_distance=cfg.reject_distance_m, num_threads=1,
                          max_iterations=cfg.max_iterations,
                          rotation_epsilon=float(c.stop_rotation_rad) if stop else 0.0,
                          translation_epsilon=float(c.stop_translation_m) if stop else 0.0)
                iters.setdefault(f"small_gicp_{key}", []).append(int(r.iterations))
                errs.setdefault(f"small_gicp_{key}", []).append(
                    _pose_error(np.asarray(r.T_target_source), s["T_true"]))
        pairs.append(res.n_kept)
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q))
        icp = o3d.pipelines.registration.registration_icp
        o3d_res = timed("open3d_paper", icp, src, o3d_target, cfg.reject_distance_m, T0, est, crit)
        # one iteration: the call's fixed cost (its k-d tree) + 1 iteration
        timed("open3d_1_iteration", icp, src, o3d_target, cfg.reject_distance_m, T0, est, crit1)
        errs.setdefault("open3d_paper", []).append(_pose_error(np.asarray(o3d_res.transformation), s["T_true"]))
    med = {k: float(np.median(v)) for k, v in times.items()}
    doc: dict[str, Any] = {
        "log": log_path.name, "depth_pixels": scans[0]["pixels"], "scans": len(scans),
        "map_points": len(target), "pairs_sampled": cfg.n_pairs, "pairs_kept_median": float(np.median(pairs)),
        "iterations": cfg.max_iterations, "correspondence_distance_m": cfg.reject_distance_m,
        "stop_rotation_rad": settings["stop"].stop_rotation_rad,
        "stop_translation_m": settings["stop"].stop_translation_m,
        "map_tree_build_ms": tree_ms, "scipy_tree_build_ms": scipy_tree_ms,
        "open3d_tree_build_ms": float(np.median(o3d_tree_ms)),
        "preprocess_ms": _stats([s["preprocess_ms"] for s in scans]),
        "preprocess_reference_ms": _stats([s["preprocess_reference_ms"] for s in scans]),
        "ms": {k: _stats(v) for k, v in times.items()},
        "iterations_median": {k: float(np.median(v)) for k, v in iters.items()},
        "error_mm_deg_max": {k: [max(e[0] for e in v), max(e[1] for e in v)] for k, v in errs.items()},
        "ratio_ours_over_reference_median": {k: med[f"ours_{k}"] / med[f"reference_{k}"] for k in settings},
        "ratio_ours_over_open3d_median": med["ours_paper"] / med["open3d_paper"],
        # per iteration, Open3D's own k-d tree build excluded: (25-iteration call - 1-iteration call) / 24
        "ours_per_iteration_ms": med["ours_paper"] / cfg.max_iterations,
        "open3d_per_iteration_ms": float(np.median(np.subtract(times["open3d_paper"], times["open3d_1_iteration"])))
        / (cfg.max_iterations - 1),
        "small_gicp": sg_note or "installed",
        "open3d_version": o3d.__version__, "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
    }
    if sg is not None:
        import importlib.metadata as md

        doc.update(small_gicp_version=md.version("small_gicp"), small_gicp_tree_build_ms=sg_tree_ms,
                   ratio_ours_over_small_gicp_median={k: med[f"ours_{k}"] / med[f"small_gicp_{k}"]
                                                      for k in settings})
    return doc


def kernels_child() -> dict[str, float]:
    """Load (or compile) every kernel a run calls, in this fresh interpreter; seconds taken."""
    t0 = time.perf_counter()
    from pipelines.icp.config import IcpConfig
    from pipelines.icp.map import IcpMap
    from pipelines.icp.registration import register
    from pipelines.icp.worker import warm_up

    t_import = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.0, 1.0, (500, 3)) * [1.0, 1.0, 0.01]
    t0 = time.perf_counter()
    m = IcpMap(pts, np.tile([0.0, 0.0, 1.0], (500, 1)))
    register(pts[:100], m.normals[:100], m, np.eye(4), IcpConfig())
    m.novel_mask(pts[:10], 0.05)
    t_main = time.perf_counter() - t0
    t0 = time.perf_counter()
    warm_up(IcpConfig())  # the scan worker's kernels
    return {"import_s": t_import, "registration_s": t_main, "preparation_s": time.perf_counter() - t0}


def kernels_benchmark(cold: bool) -> dict[str, Any]:
    """Part 0: compile (empty numba cache) and load (warm cache) times in fresh interpreters."""
    import tempfile

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache) if cold else dict(os.environ)
        for label in (("cold", "warm") if cold else ("warm",)):
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, __file__, "--child", "kernels"], check=True,
                                 capture_output=True, text=True, env=env)
            doc = json.loads(res.stdout.strip().splitlines()[-1])
            doc["process_wall_s"] = time.perf_counter() - t0
            out[label] = doc
    return out


def read_child(log_path: Path) -> dict[str, Any]:
    """Read and decode the messages an ICP run reads (no pipeline), in this fresh interpreter."""
    from formats.logreader import open_log

    roles = {"depth_image": "/camera/depth/image_raw", "camera_info": "/camera/depth/camera_info",
             "ground_truth": "/mocap/pose", "wheel_encoders": "/wheel_encoders", "tf_static": "/tf_static"}
    t0 = time.perf_counter()
    n = frames = 0
    with open_log(log_path) as log:
        for m in log.messages(roles):
            n += 1
            frames += m.role == "depth_image"
    return {"read_decode_s": time.perf_counter() - t0, "messages": n, "frames": frames}


# --- child: one whole run in a fresh interpreter ---------------------------------------------

def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the scan worker)."""
    import resource

    cpu = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        use = resource.getrusage(who)
        cpu += use.ru_utime + use.ru_stime
    return cpu


def _workerpeak_rss_mib() -> float:
    """Peak RSS of the largest finished child (the scan worker, a fork sharing the run's pages)."""
    import resource

    kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return kib / 1024 if sys.platform.startswith("linux") else kib / 2**20


def child(mode: str, log_path: Path, out_dir: Path, preset: str, plots: bool) -> dict[str, Any]:
    """Run ``scanloc run`` in this interpreter (``mode``: time, profile or trace) and measure it."""
    import cProfile
    import pstats
    import tracemalloc

    from scanloc_cli.main import cli

    args = ["-q", "run", str(log_path), "--pipeline", "icp", "--preset", preset, "--out", str(out_dir)]
    args += [] if plots else ["--no-plots"]
    prof = cProfile.Profile() if mode == "profile" else None
    if mode == "trace":
        tracemalloc.start()
    t0 = time.perf_counter()
    if prof is not None:
        prof.enable()
    cli.main(args, standalone_mode=False)
    if prof is not None:
        prof.disable()
    result: dict[str, Any] = {"in_process_s": time.perf_counter() - t0}
    if mode == "trace":
        import gc

        gc.collect()  # "end" is what stays reachable, not figure cycles awaiting the collector
        current, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        result.update(tracemalloc_peak_mib=peak / 2**20, tracemalloc_end_mib=current / 2**20)
    if prof is not None:
        result["stages_s"] = stage_seconds(pstats.Stats(prof), STAGES)
    manifest = json.loads((out_dir / "manifest.json").read_text(encoding="utf-8"))
    result.update(max_rss_mib=peak_rss_mib(), rss_end_mib=proc_status_mib("VmRSS"), cpu_s=_cpu_s(),
                  worker_max_rss_mib=_workerpeak_rss_mib(), scans=manifest["counts"]["scans"],
                  map_points=manifest["map"].get("points_used"))
    return result


def _spawn(mode: str, log_path: Path, out_dir: Path, plots: bool, preset: str = "default",
           code: Path | None = None) -> dict[str, Any]:
    """One child in a fresh interpreter; ``code``: a directory put first on ``PYTHONPATH`` (an
    earlier version's packages), else this checkout's."""
    cmd = [sys.executable, __file__, "--child", mode, "--log", str(log_path), "--run-out", str(out_dir),
           "--preset", preset] + ([] if plots else ["--no-plots"])
    env = None
    if code is not None:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(code), *filter(None, [os.environ.get("PYTHONPATH")])]))
    t0 = time.perf_counter()
    res = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    doc = json.loads(res.stdout.strip().splitlines()[-1])
    doc["process_wall_s"] = time.perf_counter() - t0
    return doc


# --- 2. whole runs, 3. memory ------------------------------------------------------------------

def _versions(compare_with: Path | None) -> list[tuple[str, Path | None]]:
    """The code versions a timed part alternates: this checkout's, and ``--compare-with``'s."""
    return [("current", None)] + ([("compared", compare_with)] if compare_with is not None else [])


def run_benchmark(logs: list[tuple[str, float, Path]], work: Path, plots: bool,
                  compare_with: Path | None = None) -> list[dict[str, Any]]:
    """Part 2: timed and profiled ``scanloc run`` per log and preset (and code version), and the
    log read and decoded alone."""
    rows = []
    versions = _versions(compare_with)
    for size, duration, log in logs:
        read = _spawn("read", log, work, plots)
        for preset in ("default", "paper"):
            for phase in ("time", "profile"):  # the versions alternate: the same machine load
                for version, code in versions:
                    out = work / "runs" / f"{log.stem}_{preset}_{version}"
                    doc = _spawn(phase, log, out, plots, preset, code)
                    key = (size, duration, preset, version)
                    if phase == "time":
                        rows.append({"key": key, "timed": doc})
                    else:
                        next(r for r in rows if r["key"] == key)["profiled"] = doc["stages_s"]
        for r in rows:
            if r["key"][0] != size or "row" in r:
                continue
            timed, prof = r["timed"], r["profiled"]
            fractions = {k: v / prof["total"] for k, v in prof.items() if k != "total"}
            wall = timed["process_wall_s"]
            r["row"] = {
                "depth_size": size, "duration_s": duration, "preset": r["key"][2], "code": r["key"][3],
                "scans": timed["scans"], "map_points": timed["map_points"], "wall_s": wall,
                "in_process_s": timed["in_process_s"], "real_time_factor": duration / wall,
                "cpu_s": timed["cpu_s"], "real_time_factor_cpu": duration / timed["cpu_s"],
                "load_average_1min": os.getloadavg()[0],
                "real_time_factor_without_plots_est": duration / (wall - fractions["plots"] * timed["in_process_s"]),
                "ms_per_scan": wall / timed["scans"] * 1e3, "max_rss_mib": timed["max_rss_mib"],
                "worker_max_rss_mib": timed["worker_max_rss_mib"],
                "read_decode_alone_s": read["read_decode_s"],
                "read_decode_alone_fraction": read["read_decode_s"] / wall,
                "read_decode_ms_per_frame": read["read_decode_s"] / max(read["frames"], 1) * 1e3,
                "profiled_s": prof, "fractions": fractions}
    return [r["row"] for r in rows]


def steady_benchmark(logs: list[tuple[str, Path, float, Path, float]], work: Path, plots: bool,
                     compare_with: Path | None = None, repeats: int = 2) -> list[dict[str, Any]]:
    """Part 2b: a run's fixed cost and its steady rate. Default runs on a short and a long log of
    one size, alternating (and alternating with ``compare_with``'s code), ``repeats`` times each,
    the fastest kept; with ``wall = fixed + c · duration``, ``c`` is the wall time per log second
    once the run is going (the real-time factor of a long log, ``1 / c``) and ``fixed`` what every
    run pays once: the interpreter and its imports, the map, the figures and the files."""
    versions = _versions(compare_with)
    rows = []
    for size, short, d_short, long_, d_long in logs:
        walls = {(v, d): [] for v, _ in versions for d in (d_short, d_long)}
        scans: dict[float, int] = {}
        for _ in range(repeats):
            for d, log in ((d_short, short), (d_long, long_)):
                for version, code in versions:
                    doc = _spawn("time", log, work / "runs" / f"{log.stem}_steady_{version}", plots,
                                 code=code)
                    walls[(version, d)].append(doc["process_wall_s"])
                    scans[d] = doc["scans"]
        for version, _ in versions:
            w_s, w_l = min(walls[(version, d_short)]), min(walls[(version, d_long)])
            per_log_s = (w_l - w_s) / (d_long - d_short)
            rows.append({
                "depth_size": size, "code": version, "durations_s": [d_short, d_long],
                "scans": [scans[d_short], scans[d_long]], "wall_s": [w_s, w_l],
                "walls_s": [walls[(version, d_short)], walls[(version, d_long)]],
                "real_time_factor": [d_short / w_s, d_long / w_l],
                "fixed_s": w_s - per_log_s * d_short,
                "steady_ms_per_scan": (w_l - w_s) / max(scans[d_long] - scans[d_short], 1) * 1e3,
                "steady_real_time_factor": 1.0 / per_log_s if per_log_s > 0 else float("inf"),
                "load_average_1min": os.getloadavg()[0]})
    return rows


def memory_benchmark(logs: list[tuple[float, Path]], work: Path, plots: bool) -> dict[str, Any]:
    """Part 3: peak RSS and tracemalloc peak of a default run per log length."""
    rows = []
    for duration, log in logs:
        out = work / "runs" / f"{log.stem}_memory"
        timed, traced = _spawn("time", log, out, plots), _spawn("trace", log, out, plots)
        rows.append({"duration_s": duration, "scans": timed["scans"], "max_rss_mib": timed["max_rss_mib"],
                     "rss_end_mib": timed["rss_end_mib"],
                     "tracemalloc_peak_mib": traced["tracemalloc_peak_mib"],
                     "tracemalloc_end_mib": traced["tracemalloc_end_mib"],
                     "real_time_factor": duration / timed["process_wall_s"]})
    short, long_ = rows[0], rows[-1]
    d_scans = long_["scans"] - short["scans"]
    return {"rows": rows,
            "rss_growth_kib_per_scan": (long_["max_rss_mib"] - short["max_rss_mib"]) * 1024 / d_scans,
            "tracemalloc_growth_kib_per_scan":
                (long_["tracemalloc_peak_mib"] - short["tracemalloc_peak_mib"]) * 1024 / d_scans}


# --- report ----------------------------------------------------------------------------------


def _report_kernels(doc: dict[str, Any]) -> None:
    k = doc["kernels"]
    print("0. numba kernels in a fresh interpreter: " + "; ".join(
        f"{label} cache {v['registration_s'] + v['preparation_s']:.1f} s "
        f"(registration {v['registration_s']:.1f} s in the run, preparation {v['preparation_s']:.1f} s "
        "in the scan worker)" for label, v in k.items()) + "\n")


def _report_core(doc: dict[str, Any]) -> None:
    c = doc["core"]
    print(f"1. per-scan ICP, {c['pairs_sampled']} pairs, {c['scans']} scans of {c['log']}, map "
          f"{c['map_points']} points; paper: {c['iterations']} fixed iterations; stop: the same "
          f"with the convergence stop ({c['stop_rotation_rad']:g} rad, {c['stop_translation_m']:g} m)")
    names = [("ours", "ours"), ("reference", "ours, NumPy reference"), ("open3d", "open3d"),
             ("small_gicp", "small_gicp")]
    rows = []
    for key, label in names:
        cells = [label]
        for setting in ("paper", "stop"):
            name = f"{key}_{setting}"
            if name in c["ms"]:
                cells += [f"{c['ms'][name]['median']:.1f}", f"{c['ms'][name]['p95']:.1f}",
                          f"{c['iterations_median'].get(name, float('nan')):.0f}"]
            else:
                cells += ["-", "-", "-"]
        err = c["error_mm_deg_max"].get(f"{key}_paper")
        cells += [f"{err[0]:.1f}" if err else "-", f"{err[1]:.2f}" if err else "-"]
        rows.append(tuple(cells))
    table(("", "paper ms", "p95", "its", "stop ms", "p95", "its", "max err mm", "max err deg"), rows)
    ratios = [f"ours/reference {c['ratio_ours_over_reference_median']['paper']:.2f} (paper), "
              f"{c['ratio_ours_over_reference_median']['stop']:.2f} (stop)",
              f"ours/open3d {c['ratio_ours_over_open3d_median']:.2f} (paper)"]
    if "ratio_ours_over_small_gicp_median" in c:
        ratios.append(f"ours/small_gicp {c['ratio_ours_over_small_gicp_median']['paper']:.2f} (paper), "
                      f"{c['ratio_ours_over_small_gicp_median']['stop']:.2f} (stop)")
    else:
        ratios.append(c["small_gicp"])
    print("medians: " + "; ".join(ratios))
    print(f"k-d trees: ours {c['map_tree_build_ms']:.0f} ms once per map version (SciPy's "
          f"{c['scipy_tree_build_ms']:.0f} ms), open3d {c['open3d_tree_build_ms']:.0f} ms inside every call"
          + (f", small_gicp {c['small_gicp_tree_build_ms']:.0f} ms once" if "small_gicp_tree_build_ms" in c else ""))
    print(f"per iteration without Open3D's tree build: ours {c['ours_per_iteration_ms']:.2f} ms, open3d "
          f"{c['open3d_per_iteration_ms']:.2f} ms (25- minus 1-iteration call, / 24)")
    print(f"scan preparation (depth image to sampled points) median {c['preprocess_ms']['median']:.1f} ms, "
          f"NumPy reference {c['preprocess_reference_ms']['median']:.1f} ms\n")


def _report_runs(doc: dict[str, Any]) -> None:
    print("2. whole `scanloc run` (process wall time; stage shares from a profiled run; "
          f"load average {doc['load_average_1min']:.1f} on {os.cpu_count()} cores)")
    stages = (*STAGES, "other")
    table(("depth", "log s", "preset", "code", "scans", "wall s", "RTF", "RTF cpu", "RTF no plots",
           "ms/scan", "%read alone", *(f"%{s}" for s in stages)),
          [(r["depth_size"], f"{r['duration_s']:g}", r["preset"], r["code"], r["scans"],
            f"{r['wall_s']:.1f}", f"{r['real_time_factor']:.2f}", f"{r['real_time_factor_cpu']:.2f}",
            f"{r['real_time_factor_without_plots_est']:.2f}", f"{r['ms_per_scan']:.0f}",
            f"{100 * r['read_decode_alone_fraction']:.0f}",
            *(f"{100 * r['fractions'][s]:.0f}" for s in stages)) for r in doc["runs"]])


def _report_steady(doc: dict[str, Any]) -> None:
    print("2b. fixed cost and steady rate of a default run (fastest of the repeats; "
          "wall = fixed + duration / steady RTF)")
    table(("depth", "code", "log s", "scans", "wall s", "RTF", "fixed s", "steady ms/scan", "steady RTF"),
          [(r["depth_size"], r["code"], "/".join(f"{d:g}" for d in r["durations_s"]), "/".join(map(str, r["scans"])),
            "/".join(f"{w:.2f}" for w in r["wall_s"]), "/".join(f"{x:.2f}" for x in r["real_time_factor"]),
            f"{r['fixed_s']:.2f}", f"{r['steady_ms_per_scan']:.1f}", f"{r['steady_real_time_factor']:.2f}")
           for r in doc["steady"]])


def _report_memory(doc: dict[str, Any]) -> None:
    m = doc["memory"]
    print(f"3. memory of a default run, {doc['plan']['memory_size']}")
    table(("log s", "scans", "max RSS MiB", "end RSS MiB", "tracemalloc peak MiB", "end MiB", "RTF"),
           [(f"{r['duration_s']:g}", r["scans"], f"{r['max_rss_mib']:.0f}", f"{r['rss_end_mib'] or float('nan'):.0f}",
             f"{r['tracemalloc_peak_mib']:.1f}",
             f"{r['tracemalloc_end_mib']:.1f}", f"{r['real_time_factor']:.2f}") for r in m["rows"]])
    print(f"growth per scan: RSS {m['rss_growth_kib_per_scan']:.1f} KiB, "
          f"tracemalloc peak {m['tracemalloc_growth_kib_per_scan']:.1f} KiB")


def report(doc: dict[str, Any]) -> None:
    """Print every part the benchmark ran (``--parts``)."""
    reports = {"kernels": _report_kernels, "core": _report_core, "runs": _report_runs,
               "steady": _report_steady, "memory": _report_memory}
    for name in PARTS:
        if name in doc:
            reports[name](doc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes: a smoke check (< 1 min)")
    ap.add_argument("--out", type=Path, default=Path("bench_out/icp.json"), help="JSON output file")
    ap.add_argument("--work", type=Path, default=Path("bench_out/icp_logs"),
                    help="folder of the simulated logs (reused) and run outputs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--parts", default=",".join(PARTS),
                    help=f"comma-separated parts to run (default all: {','.join(PARTS)})")
    ap.add_argument("--compare-with", type=Path, default=None, metavar="DIR",
                    help="also time whole runs with the packages in DIR (an earlier version's "
                         "formats/, pipelines/, scanloc_cli/), alternating with this checkout's")
    ap.add_argument("--child", choices=("time", "profile", "trace", "kernels", "read"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--log", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--run-out", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--preset", default="default", help=argparse.SUPPRESS)
    ap.add_argument("--no-plots", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child == "kernels":
        print(json.dumps(kernels_child()))
        return
    if args.child == "read":
        print(json.dumps(read_child(args.log)))
        return
    if args.child is not None:
        print(json.dumps(child(args.child, args.log, args.run_out, args.preset, not args.no_plots)))
        return
    plan = QUICK if args.quick else FULL
    t_start = time.perf_counter()
    compare_with = args.compare_with.resolve() if args.compare_with is not None else None

    def log(size: str, duration: float) -> Path:
        return simulated_log(args.work, size, duration, plan.map_density_per_m2, args.seed)

    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    if unknown := sorted(set(parts) - set(PARTS)):
        ap.error(f"--parts: unknown {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    doc: dict[str, Any] = {"benchmark": "icp", "mode": "quick" if args.quick else "full",
                           "plan": asdict(plan), "scenario": SCENARIO, "seed": args.seed,
                           "python": sys.version.split()[0],
                           "compare_with": str(compare_with) if compare_with else None}
    if "kernels" in parts:
        doc["kernels"] = kernels_benchmark(plan.cold_compile)
    if "core" in parts:
        doc["core"] = core_benchmark(log(plan.core_size, plan.core_duration_s), plan.core_scans,
                                     args.seed)
    if "runs" in parts:
        doc["runs"] = run_benchmark([(s, d, log(s, d)) for s, d in plan.run_logs], args.work,
                                    plan.plots, compare_with)
    if "steady" in parts:
        doc["steady"] = steady_benchmark(
            [(s, log(s, a), a, log(s, b), b) for s, a, b in plan.steady_logs], args.work, plan.plots,
            compare_with)
    if "memory" in parts:
        doc["memory"] = memory_benchmark(
            [(d, log(plan.memory_size, d)) for d in plan.memory_durations_s], args.work, plan.plots)
    write_result(doc, args.out, t_start, report)


if __name__ == "__main__":
    main()
