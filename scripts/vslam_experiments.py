#!/usr/bin/env python3
"""Reproduce the gps-slam part-2 figures (EKF-I coupled with the visual EKF-SLAM, Berrabah et al. 2011).

Five runs of ``scanloc run LOG --pipeline gps-slam --origin 50.8466,4.3528,60 --no-plots``, exactly
as a user would start them (a fresh ``scanloc`` process each):

``sample``
    ``sample_logs/outdoor-gps.bag`` (seed 5, 5 Hz 320×240 camera, raw GNSS epochs, the
    simulator's own GPS outage 90–120 s);
``mems``
    the same drive with the paper's class of sensors, simulated into ``--work``
    (``--set sensor_grade=mems``: MEMS IMU, skid-steer wheels with slip);
``sample_outage60``
    ``sample`` with ``--gps-outage 60:30``: the outage made 60–120 s long with the log's own.
``sample_nogps``, ``mems_nogps``
    the same logs with ``--set gnss=none``: no GPS at all (the camera, the IMU and the wheels),
    started at the truth's first pose (``initial_enu_m``, ``initial_yaw_deg``, from the GPS run's
    ``ground_truth.tum``), so they are scored in the truth's frame like the others.

Each solution of each run (GPS alone, EKF-I, EKF-I coupled, fused) is scored against the run's
``ground_truth.tum``: horizontal RMS; through each outage the growth of the horizontal error (at the
outage's end minus at its start, the last estimate before each instant, as
``scripts/gps_slam_experiments.py``'s ``scores()``) and the drift (the norm of the change of the
horizontal error vector over the same instants); per lap (the boundary where the truth's travelled
distance reaches one loop, 300 m) the horizontal RMS and the mean 2σ, ``2·sqrt(σe² + σn²)`` of the
estimate's own covariance turned into ENU; the 3-DoF position ANEES with its correlation-aware
95 % interval from ``scanloc eval --json`` (``anees_pos``, ``anees_pos_lo_corr``/``_hi_corr``). Per
run: the loop closures (``loop_closures.csv``) and the landmark map (``landmarks.csv``) against the
simulator's billboards (``<log>.landmarks.json``): for each landmark with a 3-D σ
(``sqrt(cov_ee + cov_nn + cov_uu)``) below 3.5 m (a landmark's covariance in G holds its map's
base's, and so the receiver's height bias, σ 3 m), the distance to the nearest billboard rectangle
(the patch spanned by its corners) and to the nearest billboard centre; their medians and count;
also, to tell the map's height error from its horizontal one, the median horizontal distance to
the nearest billboard's footprint (the segment under it) and the median height above the
nearest centre.

Printed: three Markdown tables (solutions, maps, the issue's targets as pass/fail), the paper's
values beside ours where it gives them. ``--json`` writes every number.

``--seeds A-B`` adds held-out drives: the sample log's settings with simulation seeds A…B
(one realisation of the receiver's bias, the noise and the billboards each), the default run on
each, and a table of the horizontal RMS and position ANEES of EKF-I and the fused solution per
seed: how often the fused solution beats EKF-I, beside the one realisation of the sample log.

Usage: ``python scripts/vslam_experiments.py [--work DIR] [--json FILE] [--reuse] [--seeds A-B]``. ``--work``
keeps the simulated log and the run folders (default: a temporary folder, removed at the end);
``--reuse`` takes the log and every run folder already in ``--work`` made by the same command.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCANLOC = [sys.executable, "-m", "scanloc_cli.main", "-q"]
ORIGIN = "50.8466,4.3528,60"  # the simulator's origin: the truth's ENU frame
SAMPLE_LOG = ROOT / "sample_logs" / "outdoor-gps.bag"
# the sample log's settings (scripts/make_sample_logs.py); the mems log is the same drive
SIMULATE_SAMPLE = ("outdoor-gps", "--format", "ros1", "--seed", "5", "--set", "camera_rate_hz=5",
                   "--set", "jpeg_quality=70", "--set", "gnss_raw=true")
SIMULATE_MEMS = (*SIMULATE_SAMPLE, "--set", "sensor_grade=mems")
LAP_M = 300.0  # the loop's length (the simulator's loop_length_m)
LANDMARK_SIGMA_MAX_M = 3.5  # the base's σ (≈ 0.9, 0.9, 1.7 m) is in every landmark's
SOLUTIONS = (("gps", "GPS alone"), ("ekfi", "EKF-I"), ("ekfi_coupled", "EKF-I coupled"),
             ("fused", "fused"))
# Berrabah et al. 2011 where they give a figure (the fused solution's laps: fig. of the two laps)
PAPER = {"gps": "RMS 3.6 m",
         "ekfi": "RMS < 1 m, growing through a 30 s outage",
         "fused": "lap 1: error > 5 m, uncertainty 6.2 m; lap 2: error ≤ 1 m, uncertainty ≤ 2 m"}


@dataclass(frozen=True)
class Run:
    name: str
    log: str  # "sample" or "mems"
    extra: tuple[str, ...]
    outages: tuple[tuple[float, float], ...]  # (start s, duration s) from the log's start
    what: str
    # gnss=none: the run that gives the truth's first pose (initial_enu_m, initial_yaw_deg)
    start_from: str | None = None


RUNS = (
    Run("sample", "sample", (), ((90.0, 30.0),), "sample log, default"),
    Run("mems", "mems", (), ((90.0, 30.0),), "sensor_grade=mems, default"),
    Run("sample_outage60", "sample", ("--gps-outage", "60:30"), ((60.0, 60.0),),
        "sample log, --gps-outage 60:30 (60–120 s)"),
    Run("sample_nogps", "sample", ("--set", "gnss=none"), (),
        "sample log, no GPS at all (gnss=none), started at the truth's first pose", "sample"),
    Run("mems_nogps", "mems", ("--set", "gnss=none"), (),
        "mems log, no GPS at all (gnss=none), started at the truth's first pose", "mems"),
)


def start_args(work: Path, run_name: str) -> tuple[str, ...]:
    """``--set initial_enu_m=… --set initial_yaw_deg=…`` at the first pose of the truth the run
    ``run_name`` wrote (a GPS-free run starts where the robot is; here the truth says where)."""
    from formats.tum import read_tum

    gt = read_tum(work / "runs" / run_name / "ground_truth.tum", frame_id="enu")
    x, y, z, w = gt.quat_xyzw[0]
    yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    p = gt.xyz[0]
    return ("--set", f"initial_enu_m=[{p[0]:.4f},{p[1]:.4f},{p[2]:.4f}]",
            "--set", f"initial_yaw_deg={yaw:.4f}")


# --- running -----------------------------------------------------------------------------------

def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def mems_log(work: Path, reuse: bool) -> tuple[Path, float]:
    """The ``sensor_grade=mems`` log in ``work`` (simulated unless reused); its wall seconds."""
    log = work / "mems.bag"
    if reuse and log.exists() and log.with_suffix(".landmarks.json").exists():
        return log, 0.0
    t0 = time.perf_counter()
    subprocess.run([*SCANLOC, "simulate", SIMULATE_MEMS[0], "--out", str(log), *SIMULATE_MEMS[1:],
                    "--force"], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return log, time.perf_counter() - t0


def run_cli(log: Path, out: Path, extra: tuple[str, ...], reuse: bool) -> dict[str, Any]:
    """``scanloc -q run LOG --pipeline gps-slam ...`` (or the folder of an identical earlier run
    with ``reuse``); then ``scanloc eval`` of the folder. Wall seconds of both."""
    args = ["run", str(log), "--pipeline", "gps-slam", "--origin", ORIGIN, "--no-plots",
            "--force", "--out", str(out), *extra]
    stamp = out.parent / f"{out.name}.args.json"
    key = {"args": args, "log_sha256": _sha256(log)}
    info: dict[str, Any] = {"command": "scanloc -q " + " ".join(args), "reused": False}
    earlier = json.loads(stamp.read_text()) if stamp.exists() else {}
    if (reuse and (out / "manifest.json").exists()
            and {k: earlier.get(k) for k in key} == key):
        info["reused"] = True
        info["wall_s"] = earlier.get("wall_s")
    else:
        stamp.unlink(missing_ok=True)
        t0 = time.perf_counter()
        subprocess.run([*SCANLOC, *args], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        info["wall_s"] = time.perf_counter() - t0
    stamp.write_text(json.dumps({**key, "wall_s": info["wall_s"]}) + "\n")
    ev = out.parent / f"{out.name}.eval.json"
    t0 = time.perf_counter()
    subprocess.run([*SCANLOC, "eval", str(out), "--gt", str(out / "ground_truth.tum"),
                    "--json", str(ev)], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    info["eval_wall_s"] = time.perf_counter() - t0
    info["eval"] = json.loads(ev.read_text())
    return info


# --- scoring -----------------------------------------------------------------------------------

def _load(run_dir: Path, name: str):
    from formats.covariance_io import read_covariances
    from formats.tum import read_tum

    traj = read_tum(run_dir / f"trajectory_{name}.tum", frame_id="enu")
    _, cov, meta = read_covariances(run_dir / f"covariance_{name}.npz")
    return traj, cov, tuple(meta["state_order"]), meta["frame"]


def _truth_at(gt, t_ns: np.ndarray) -> np.ndarray:
    t = (gt.t_ns - gt.t_ns[0]) * 1e-9
    q = (t_ns - gt.t_ns[0]) * 1e-9
    return np.column_stack([np.interp(q, t, gt.xyz[:, k]) for k in range(3)])


def lap_boundary_s(gt) -> float:
    """Seconds from the truth's start at which its travelled distance reaches ``LAP_M``."""
    step = np.linalg.norm(np.diff(gt.xyz, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(step)])
    if s[-1] < LAP_M:
        return math.inf
    t = (gt.t_ns - gt.t_ns[0]) * 1e-9
    return float(np.interp(LAP_M, s, t))


def _enu_position_cov(cov: np.ndarray, order: tuple[str, ...], frame: str,
                      quat_xyzw: np.ndarray) -> np.ndarray:
    """The (N, 3, 3) ENU position covariance: the x y z block, rotated by the pose's rotation
    when the file's perturbation is in the body frame (``p = p̂ + R̂ ρ``)."""
    from scipy.spatial.transform import Rotation

    k = [order.index(a) for a in ("x", "y", "z")]
    P = cov[:, k][:, :, k]
    if frame == "body":
        R = Rotation.from_quat(quat_xyzw).as_matrix()
        P = R @ P @ np.swapaxes(R, 1, 2)
    elif frame != "world":
        raise SystemExit(f"unknown covariance frame {frame!r}")
    return P


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x ** 2))) if x.size else None


def scores(run_dir: Path, name: str, outages: tuple[tuple[float, float], ...],
           lap_s: float) -> dict[str, Any]:
    from formats.tum import read_tum

    gt = read_tum(run_dir / "ground_truth.tum", frame_id="enu")
    est, cov, order, frame = _load(run_dir, name)
    inside = (est.t_ns >= gt.t_ns[0]) & (est.t_ns <= gt.t_ns[-1])
    t_ns, xyz = est.t_ns[inside], est.xyz[inside]
    err = xyz - _truth_at(gt, t_ns)
    h = np.hypot(err[:, 0], err[:, 1])
    t_s = (t_ns - gt.t_ns[0]) * 1e-9
    P = _enu_position_cov(cov[inside], order, frame, est.quat_xyzw[inside])
    two_sigma = 2.0 * np.sqrt(np.maximum(P[:, 0, 0] + P[:, 1, 1], 0.0))
    out: dict[str, Any] = {"horizontal_rms_m": _rms(h), "n": int(h.size),
                           "first_s": float(t_s[0]), "last_s": float(t_s[-1])}
    laps = []
    for lo, hi in ((-math.inf, lap_s), (lap_s, math.inf)):
        m = (t_s >= lo) & (t_s < hi)
        laps.append({"horizontal_rms_m": _rms(h[m]), "mean_2sigma_m":
                     float(two_sigma[m].mean()) if m.any() else None, "n": int(m.sum())})
    out["laps"] = laps
    windows = []
    for start, dur in outages:
        i0 = int(np.searchsorted(t_s, start))  # the last estimate before the window's first
        i1 = int(np.searchsorted(t_s, start + dur))
        if name == "gps" or i0 == 0 or i1 >= h.size:
            continue  # no fixes inside; or the solution does not span the window
        d = err[i1 - 1, :2] - err[i0 - 1, :2]
        windows.append({"start_s": start, "end_s": start + dur,
                        "error_start_m": float(h[i0 - 1]), "error_end_m": float(h[i1 - 1]),
                        "growth_m": float(h[i1 - 1] - h[i0 - 1]),
                        "drift_m": float(np.hypot(*d)),
                        "drift_3d_m": float(np.linalg.norm(err[i1 - 1] - err[i0 - 1])),
                        "two_sigma_end_m": float(two_sigma[i1 - 1])})
    out["outages"] = windows
    return out


def _point_rectangle_distance(p: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Distance of each point ``(N, 3)`` to the rectangle of 4 corners in order ``(4, 3)``."""
    c0 = corners[0]
    u, v = corners[1] - c0, corners[3] - c0
    if abs(float(u @ v)) > 1e-6 * float(np.linalg.norm(u) * np.linalg.norm(v)) or \
            np.linalg.norm(corners[2] - (c0 + u + v)) > 1e-6 * np.linalg.norm(u + v):
        raise SystemExit("a billboard's corners are not a rectangle in order")
    d = p - c0
    a = np.clip(d @ u / (u @ u), 0.0, 1.0)
    b = np.clip(d @ v / (v @ v), 0.0, 1.0)
    return np.linalg.norm(p - (c0 + a[:, None] * u + b[:, None] * v), axis=1)


def _point_segment_distance_2d(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Horizontal distance of points ``(N, 2)`` to the segment ``a``–``b`` (a billboard's
    footprint)."""
    ab = b - a
    t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def landmark_map(run_dir: Path, truth_json: Path) -> dict[str, Any]:
    """The landmarks with a 3-D σ below 2 m against the billboards (ENU, same origin)."""
    doc = json.loads(truth_json.read_text())
    origin = [float(x) for x in ORIGIN.split(",")]
    if not np.allclose(doc["origin_geodetic"], origin, atol=1e-9):
        raise SystemExit(f"{truth_json}: origin {doc['origin_geodetic']} is not the runs' {origin}")
    boards = doc["landmarks"]
    centres = np.array([b["centre_m"] for b in boards], float)
    data = np.genfromtxt(run_dir / "landmarks.csv", delimiter=",", names=True)
    data = np.atleast_1d(data)
    total = int(data.size)
    sigma = np.sqrt(data["cov_ee"] + data["cov_nn"] + data["cov_uu"]) if total else np.zeros(0)
    good = data[sigma < LANDMARK_SIGMA_MAX_M] if total else data
    out: dict[str, Any] = {"landmarks": total, "landmarks_sigma_lt_2m": int(good.size)}
    if good.size:
        p = np.column_stack([good["east_m"], good["north_m"], good["up_m"]])
        plane = np.min(np.stack([_point_rectangle_distance(p, np.asarray(b["corners_m"], float))
                                 for b in boards]), axis=0)
        dc = np.linalg.norm(p[:, None, :] - centres[None], axis=2)
        foot = np.min(np.stack([_point_segment_distance_2d(
            p[:, :2], np.asarray(b["corners_m"][0][:2], float),
            np.asarray(b["corners_m"][1][:2], float)) for b in boards]), axis=0)
        nearest = np.argmin(dc, axis=1)
        off = p - centres[nearest]
        out.update(median_to_patch_m=float(np.median(plane)),
                   median_to_centre_m=float(np.median(dc.min(axis=1))),
                   median_horizontal_to_patch_m=float(np.median(foot)),
                   median_horizontal_to_centre_m=float(np.median(np.hypot(off[:, 0], off[:, 1]))),
                   median_up_offset_to_centre_m=float(np.median(off[:, 2])),
                   p90_to_patch_m=float(np.percentile(plane, 90)),
                   median_sigma_3d_m=float(np.median(sigma[sigma < LANDMARK_SIGMA_MAX_M])))
    return out


def loop_closures(run_dir: Path) -> dict[str, Any]:
    rows = np.atleast_1d(np.genfromtxt(run_dir / "loop_closures.csv", delimiter=",", names=True))
    if rows.size == 0 or not np.isfinite(rows["time_s"]).all():
        return {"count": 0, "times_s": [], "landmarks_matched": []}
    return {"count": int(rows.size), "times_s": [float(x) for x in rows["time_s"]],
            "landmarks_matched": [int(x) for x in rows["landmarks_matched"]],
            "correction_m": [float(math.hypot(a, b)) for a, b in zip(rows["dx_m"], rows["dy_m"])]}


def _eval_metrics(ev: dict[str, Any], name: str) -> dict[str, Any]:
    est = next(e for e in ev["estimates"] if e["name"] == name)
    m = est["metrics"]
    keys = ("anees_pos", "anees_pos_lo", "anees_pos_hi", "anees_pos_lo_corr", "anees_pos_hi_corr",
            "anees_pos_n_eff", "nees_pos_consistent_corr", "ape_trans_rmse", "anees")
    return {k: m.get(k) for k in keys}


def seed_runs(work: Path, seeds: list[int], reuse: bool) -> list[dict[str, Any]]:
    """The default run on held-out drives (the sample log's settings, other seeds)."""
    out = []
    for seed in seeds:
        log = work / f"seed{seed}.bag"
        if not (reuse and log.exists()):
            args = list(SIMULATE_SAMPLE[1:])
            args[args.index("--seed") + 1] = str(seed)
            subprocess.run([*SCANLOC, "simulate", "outdoor-gps", "--out", str(log), *args,
                            "--force"], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        d = work / "runs" / f"seed{seed}"
        info = run_cli(log, d, (), reuse)
        row: dict[str, Any] = {"seed": seed, "wall_s": info["wall_s"]}
        for name in ("ekfi", "fused"):
            s_ = scores(d, name, (), math.inf)
            row[name] = {"horizontal_rms_m": s_["horizontal_rms_m"], **_eval_metrics(info["eval"], name)}
        out.append(row)
    return out


def table_seeds(rows: list[dict[str, Any]]) -> str:
    lines = ["| seed | EKF-I RMS [m] | fused RMS [m] | fused better | EKF-I ANEES [corr. 95 %] "
             "| fused ANEES [corr. 95 %] |", "|---|---|---|---|---|---|"]
    for r in rows:
        e, f = r["ekfi"], r["fused"]
        cell = lambda m: (f"{m['anees_pos']:.2f} [{m['anees_pos_lo_corr']:.2f}, "  # noqa: E731
                          f"{m['anees_pos_hi_corr']:.2f}]")
        lines.append(f"| {r['seed']} | {e['horizontal_rms_m']:.2f} | {f['horizontal_rms_m']:.2f} "
                     f"| {'yes' if f['horizontal_rms_m'] < e['horizontal_rms_m'] else 'no'} "
                     f"| {cell(e)} | {cell(f)} |")
    if rows:
        me = np.mean([r["ekfi"]["horizontal_rms_m"] for r in rows])
        mf = np.mean([r["fused"]["horizontal_rms_m"] for r in rows])
        n = sum(r["fused"]["horizontal_rms_m"] < r["ekfi"]["horizontal_rms_m"] for r in rows)
        lines.append(f"| mean | {me:.2f} | {mf:.2f} | {n} of {len(rows)} | | |")
    return "\n".join(lines)


def experiment(run: Run, log: Path, truth_json: Path, work: Path, reuse: bool) -> dict[str, Any]:
    out = work / "runs" / run.name
    out.parent.mkdir(parents=True, exist_ok=True)
    extra = run.extra + (start_args(work, run.start_from) if run.start_from else ())
    info = run_cli(log, out, extra, reuse)
    from formats.tum import read_tum

    manifest = json.loads((out / "manifest.json").read_text())
    lap_s = lap_boundary_s(read_tum(out / "ground_truth.tum", frame_id="enu"))
    sols = {}
    for name, _ in SOLUTIONS:
        if not (out / f"trajectory_{name}.tum").exists():
            continue
        s = scores(out, name, run.outages, lap_s)
        s["eval"] = _eval_metrics(info["eval"], name)
        sols[name] = s
    return {"name": run.name, "what": run.what, "log": str(log), "command": info["command"],
            "reused": info["reused"], "wall_s": info["wall_s"], "eval_wall_s": info["eval_wall_s"],
            "status": manifest["status"], "gnss": manifest.get("gnss"),
            "gps_outages_s": manifest.get("gps_outages_s"), "vslam": manifest.get("vslam"),
            "outages": [list(w) for w in run.outages], "lap_boundary_s": lap_s,
            "solutions": sols, "loop_closures": loop_closures(out),
            "landmark_map": landmark_map(out, truth_json),
            "targets": targets(sols, loop_closures(out)["count"])}


def targets(sols: dict[str, Any], loops: int | None = None) -> dict[str, Any]:
    """The issue's targets, each ``{"pass", "value"}`` (``pass`` None when not computable)."""
    f, e = sols.get("fused"), sols.get("ekfi")
    out: dict[str, Any] = {}
    if f is None or e is None:
        return out
    fo, eo = f["outages"], e["outages"]
    if fo and eo:
        g_f, g_e = fo[0]["growth_m"], eo[0]["growth_m"]
        out["outage_growth_half"] = {"pass": g_f <= 0.5 * g_e, "fused": g_f, "ekfi": g_e}
        d_f, d_e = fo[0]["drift_m"], eo[0]["drift_m"]
        out["outage_drift_half"] = {"pass": d_f <= 0.5 * d_e, "fused": d_f, "ekfi": d_e}
    out["rms_below_ekfi"] = {"pass": f["horizontal_rms_m"] < e["horizontal_rms_m"],
                             "fused": f["horizontal_rms_m"], "ekfi": e["horizontal_rms_m"]}
    l1, l2 = f["laps"]
    if l1["n"] and l2["n"]:
        out["lap2_rms_below_lap1"] = {"pass": l2["horizontal_rms_m"] < l1["horizontal_rms_m"],
                                      "lap1": l1["horizontal_rms_m"], "lap2": l2["horizontal_rms_m"]}
        out["lap2_2sigma_below_lap1"] = {"pass": l2["mean_2sigma_m"] < l1["mean_2sigma_m"],
                                         "lap1": l1["mean_2sigma_m"], "lap2": l2["mean_2sigma_m"]}
    if loops is not None:
        out["loop_closed"] = {"pass": loops >= 1, "count": loops}
    ev = f["eval"]
    if ev.get("anees_pos") is not None and ev.get("anees_pos_lo_corr") is not None:
        out["fused_anees_inside"] = {
            "pass": ev["anees_pos_lo_corr"] <= ev["anees_pos"] <= ev["anees_pos_hi_corr"],
            "anees": ev["anees_pos"], "interval": [ev["anees_pos_lo_corr"], ev["anees_pos_hi_corr"]]}
    return out


# --- report ------------------------------------------------------------------------------------

def _f(x: float | None, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def table_solutions(results: list[dict[str, Any]]) -> str:
    lines = ["| run | solution | horizontal RMS [m] | outage | growth [m] | drift ‖Δe‖ [m] "
             "| lap 1 RMS / mean 2σ [m] | lap 2 RMS / mean 2σ [m] "
             "| position ANEES (3 expected) [correlated 95 %] | paper (Berrabah et al. 2011) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for res in results:
        for name, label in SOLUTIONS:
            s = res["solutions"].get(name)
            if s is None:
                continue
            w = s["outages"][0] if s["outages"] else None
            win = "{:g}–{:g} s".format(*(res["outages"][0][0],
                                          res["outages"][0][0] + res["outages"][0][1])) \
                if res["outages"] else "no GPS"
            l1, l2 = s["laps"]
            ev = s["eval"]
            anees = "—"
            if ev.get("anees_pos") is not None:
                anees = (f"{ev['anees_pos']:.2f} [{_f(ev['anees_pos_lo_corr'])}, "
                         f"{_f(ev['anees_pos_hi_corr'])}]")
            lines.append(
                f"| {res['name']} | {label} | {_f(s['horizontal_rms_m'])} | {win} "
                f"| {_f(w['growth_m']) if w else '—'} | {_f(w['drift_m']) if w else '—'} "
                f"| {_f(l1['horizontal_rms_m'])} / {_f(l1['mean_2sigma_m'])} "
                f"| {_f(l2['horizontal_rms_m'])} / {_f(l2['mean_2sigma_m'])} | {anees} "
                f"| {PAPER.get(name, '') if res['name'] == 'sample' else ''} |")
    return "\n".join(lines)


def table_maps(results: list[dict[str, Any]]) -> str:
    lines = [f"| run | lap boundary [s] | loop closures | at [s] | landmarks (σ₃ < {LANDMARK_SIGMA_MAX_M:g} m / all) "
             "| median 3-D distance to the nearest billboard patch [m] | … to the nearest centre [m] "
             "| … horizontally to a billboard's footprint [m] | median up − the centre's up [m] "
             "| run wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for res in results:
        lc, lm = res["loop_closures"], res["landmark_map"]
        times = ", ".join(f"{t:.1f}" for t in lc["times_s"]) or "—"
        wall = _f(res["wall_s"], 0) + (" (reused)" if res["reused"] else "")
        lines.append(f"| {res['name']} | {res['lap_boundary_s']:.1f} | {lc['count']} | {times} "
                     f"| {lm['landmarks_sigma_lt_2m']} / {lm['landmarks']} "
                     f"| {_f(lm.get('median_to_patch_m'))} | {_f(lm.get('median_to_centre_m'))} "
                     f"| {_f(lm.get('median_horizontal_to_patch_m'))} "
                     f"| {_f(lm.get('median_up_offset_to_centre_m'))} | {wall} |")
    return "\n".join(lines)


TARGETS = (("outage_growth_half", "fused growth ≤ ½ EKF-I's through the outage"),
           ("outage_drift_half", "(the same with the drift ‖Δe‖, not in the issue)"),
           ("rms_below_ekfi", "fused horizontal RMS < EKF-I's"),
           ("lap2_rms_below_lap1", "fused lap-2 RMS < lap 1's"),
           ("lap2_2sigma_below_lap1", "fused lap-2 mean 2σ < lap 1's"),
           ("fused_anees_inside", "fused position ANEES inside its correlated 95 % interval"),
           ("loop_closed", "the loop is closed (loop closures ≥ 1)"))


def _target_cell(t: dict[str, Any] | None) -> str:
    if t is None:
        return "—"
    if "interval" in t:
        text = f"{t['anees']:.2f} in [{t['interval'][0]:.2f}, {t['interval'][1]:.2f}]"
    elif "count" in t:
        text = f"{t['count']} closures"
    elif "fused" in t:
        text = f"fused {t['fused']:.2f}, EKF-I {t['ekfi']:.2f}"
    else:
        text = f"lap 2 {t['lap2']:.2f}, lap 1 {t['lap1']:.2f}"
    return f"{'pass' if t['pass'] else 'FAIL'} ({text})"


def table_targets(results: list[dict[str, Any]]) -> str:
    head = " | ".join(f"{r['name']} ({r['outages'][0][0]:g}–{sum(r['outages'][0]):g} s outage)"
                      if r["outages"] else f"{r['name']} (no GPS)" for r in results)
    lines = [f"| target | {head} |", "|---|" + "---|" * len(results)]
    for key, label in TARGETS:
        lines.append(f"| {label} | "
                     + " | ".join(_target_cell(r["targets"].get(key)) for r in results) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, help="simulated log and run folders (default: a "
                    "temporary folder)")
    ap.add_argument("--json", type=Path, help="also write every number here")
    ap.add_argument("--reuse", action="store_true",
                    help="reuse the log and the run folders of an identical earlier run in --work")
    ap.add_argument("--seeds", help="held-out simulation seeds A-B (e.g. 11-18)")
    args = ap.parse_args()
    seeds: list[int] = []
    if args.seeds:
        a, _, b = args.seeds.partition("-")
        seeds = list(range(int(a), int(b or a) + 1))
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp_name:
        work = (args.work or Path(tmp_name)).resolve()
        work.mkdir(parents=True, exist_ok=True)
        mems, sim_s = mems_log(work, args.reuse)
        logs = {"sample": (SAMPLE_LOG, SAMPLE_LOG.with_suffix(".landmarks.json")),
                "mems": (mems, mems.with_suffix(".landmarks.json"))}
        same_boards = (json.loads(logs["sample"][1].read_text())
                       == json.loads(logs["mems"][1].read_text()))
        results = [experiment(run, logs[run.log][0], logs[run.log][1], work, args.reuse)
                   for run in RUNS]
        held_out = seed_runs(work, seeds, args.reuse)
    print(table_solutions(results), end="\n\n")
    print(table_maps(results), end="\n\n")
    print(table_targets(results))
    if held_out:
        print("\n" + table_seeds(held_out))
    total = time.perf_counter() - t_start
    print(f"\n(mems log simulated in {sim_s:.0f} s; its billboards "
          f"{'equal' if same_boards else 'DIFFER FROM'} the sample log's; total {total:.0f} s)")
    if args.json:
        doc = {"origin": ORIGIN, "lap_length_m": LAP_M, "simulate_mems": list(SIMULATE_MEMS),
               "mems_simulate_wall_s": sim_s, "billboards_equal": same_boards,
               "paper": PAPER, "total_wall_s": total, "runs": results, "seeds": held_out}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
