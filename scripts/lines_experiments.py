"""Reproduce every number of the line tracker's results (``docs/lines.md``, "Results"), printing
Markdown tables.

    python scripts/lines_experiments.py [--work DIR] [--building-duration S] [--json PATH]
                                        [--reuse-log] [--seeds A-B|none]

1. ``sample_logs/laser-lines.mcap`` (the paper's 40° triangulation laser on a rotating head)
   against ``laser-lines.segments.json``: per true segment coverage, ρ/φ errors, the fraction
   within 2σ and NEES of the confirmed track-scans; fragments per true segment against the
   distance travelled; the track operations per section of the drive.
1b. ``laser-lines`` logs simulated with held-out seeds (``--seeds``, default 20–31; the sample
   log is seed 4): the confirmed track-scans within 2σ over all of them, with the defaults and
   with only the odometry's derived white noise as process noise (docs/lines.md,
   "Consistency").
2. The same scans through the batch split-and-merge baseline (``pipelines/lines/baseline.py``):
   end-point error, ρ/φ error and fragments per true segment, for both.
3. A long ``laser-building`` log (a fixed 180° scanner, written into ``--work`` by ``scanloc
   simulate``; run with ``--preset planar --set odom_twist=interval``): the world-frame (ρ, φ) of each confirmed feature against the true wall, with
   the world frame from the ground-truth pose and from the drifting odometry.
4. The real-time factor of whole ``scanloc run`` calls on both logs (log duration / wall time,
   figures on and off, scoring on and off), and the tracker's own share.

Every run goes through the CLI (``python -m scanloc_cli.main``), as a user would run it.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SAMPLE = REPO / "sample_logs" / "laser-lines.mcap"
CHI2_2_95 = 6.180  # 2-D NEES bound of "within 2σ" (P = 0.9545)
# the laser-lines odometry's own white noise as a density: σ 5 mm/s (5 mrad/s) per 50 Hz message,
# N = σ √Δt (docs/lines.md, "Consistency")
ODOM_DENSITY = 0.005 * math.sqrt(1 / 50)
TARGET_WITHIN_2SIGMA = 0.95
DIST_BIN_M = 0.4
# laser-building's /odom twist is the mean over the interval since the previous message (the
# simulator's docstring: encoder differencing); the runner is told so (``odom_twist``)
BUILDING_RUN = ("--preset", "planar", "--set", "odom_twist=interval")


def scanloc(*args: Any) -> float:
    """Run a scanloc command; returns its wall time."""
    t = time.perf_counter()
    cmd = [sys.executable, "-m", "scanloc_cli.main", "-q", *map(str, args)]
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{res.stdout}{res.stderr}")
    return time.perf_counter() - t


def table(head: list[str], rows: list[list[Any]]) -> str:
    def cell(v: Any) -> str:
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return "–"
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
        return str(v)

    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def load(out: Path) -> tuple[Any, Any, Any, dict[str, Any]]:
    import pandas as pd

    return (pd.read_parquet(out / "tracks.parquet"), pd.read_csv(out / "scans.csv"),
            pd.read_csv(out / "events.csv"), json.loads((out / "manifest.json").read_text()))


def log_duration_s(scans: Any) -> float:
    return float((scans.t_ns.iloc[-1] - scans.t0_ns.iloc[0]) * 1e-9)


# --- 1. laser-lines ------------------------------------------------------------------------------

def segment_table(out: Path, truth: Any) -> tuple[str, dict[str, Any]]:
    score = json.loads((out / "lines_score.json").read_text())
    length = {n: float(np.linalg.norm(s[1] - s[0])) for n, s in zip(truth.names, truth.segments)}
    rows, res = [], {}
    for s in score["segments"]:
        if not s["visible_scans"] and not s["n_detections"]:
            continue
        rows.append([s["name"], length[s["name"]], s["visible_scans"], s["tracked_scans"],
                     s["fraction_tracked"], s["n_detections"], s["rho_error_mean_m"] and
                     1e3 * s["rho_error_mean_m"], s["phi_error_mean_rad"] and
                     math.degrees(s["phi_error_mean_rad"]), s["within_2sigma"],
                     s["rho_within_2sigma"], s["phi_within_2sigma"], s["nees_mean"],
                     s["fragments_mean"], s["fragments_max"], s["distinct_ids"]])
        res[s["name"]] = s
    head = ["true segment", "length m", "visible scans", "tracked scans", "tracked",
            "track-scans", "|Δρ| mm", "|Δφ| deg", "NEES ≤ χ²₂(95 %)", "ρ in 2σ", "φ in 2σ",
            "NEES mean", "fragments mean", "max", "ids"]
    return table(head, rows), {"segments": res, "summary": score["summary"]}


def fragments_by_distance(tracks: Any, scans: Any) -> str:
    gt = scans[["scan_index", "true_x_m", "true_y_m"]].dropna()
    step = np.hypot(np.diff(gt.true_x_m, prepend=gt.true_x_m.iloc[0]),
                    np.diff(gt.true_y_m, prepend=gt.true_y_m.iloc[0]))
    dist = dict(zip(gt.scan_index, np.cumsum(step)))
    c = tracks[(tracks.state == "confirmed") & (tracks.true_segment.fillna("") != "")].copy()
    c["bin"] = [int(dist.get(k, np.nan) // DIST_BIN_M) if k in dist else -1 for k in c.scan_index]
    frag = c.groupby(["true_segment", "bin", "scan_index"]).feature_id.nunique().reset_index()
    mean = frag.groupby(["true_segment", "bin"]).feature_id.mean().unstack()
    bins = [b for b in sorted(mean.columns) if b >= 0]
    head = ["true segment"] + [f"{b * DIST_BIN_M:.1f}–{(b + 1) * DIST_BIN_M:.1f} m" for b in bins]
    rows = [[name] + [mean.loc[name].get(b, np.nan) for b in bins] for name in mean.index]
    return table(head, rows)


def events_by_section(events: Any, sections: list[tuple[str, float, float]]) -> str:
    from pipelines.lines.tracker import OPS

    rows = []
    for name, a, b in sections:
        sel = events[(events.time_s >= a) & (events.time_s < b)]
        rows.append([name, f"{a:g}–{b:g}", *[int((sel.op == op).sum()) for op in OPS]])
    return table(["section", "time s", *OPS], rows)


def baseline_compare(log: Path, out: Path, truth: Any) -> tuple[str, dict[str, Any]]:
    """The batch split-and-merge baseline on the same scans, scored like the tracker."""
    from formats.logreader import open_log
    from pipelines.lines.baseline import extract_segments
    from pipelines.lines.motion import AngleHistory, PlanarPoses
    from pipelines.lines.scoring import ScanDetections, SegmentScorer
    from pipelines.lines.tracker import SensorGeometry

    m = json.loads((out / "manifest.json").read_text())
    g = m["sensor_geometry"]
    geom = SensorGeometry(g["l_m"], g["r0_m"], g["phi0_rad"], g["e_m"])
    head, gt = AngleHistory(), PlanarPoses()
    scans = []
    with open_log(log) as lg:
        roles = lg.resolve_roles(required=[], optional=["scan", "head_joints", "ground_truth"])
        for msg in lg.messages(roles):
            if msg.role == "scan":
                scans.append((msg.t_ns, msg.record))
            elif msg.role == "head_joints":
                head.add(msg.t_ns, float(msg.record.position[0]))
            else:
                q = np.asarray(msg.record.quat_xyzw)
                gt.add(msg.t_ns, float(msg.record.position[0]), float(msg.record.position[1]),
                       2 * math.atan2(q[2], q[3]))
    scorer = SegmentScorer(truth)
    for t0, sc in scans:
        rg = np.asarray(sc.ranges, dtype=float)
        n = rg.shape[0]
        t = t0 + np.round(np.arange(n) * sc.time_increment * 1e9).astype(np.int64)
        th = (head.at(t)[0] if len(head) else np.zeros(n)) + g["yaw_rad"]
        ang = th + sc.angle_min + sc.angle_increment * np.arange(n)
        org = geom.projection_centre(th)
        ok = np.isfinite(rg) & (rg >= sc.range_min) & (rg <= sc.range_max)
        pts = org[ok] + rg[ok, None] * np.column_stack([np.cos(ang[ok]), np.sin(ang[ok])])
        inten = np.asarray(sc.intensities, dtype=float)
        sig = (1.25 * rg ** 2 / np.where(inten > 0, inten, np.nan))[ok] if inten.size == n \
            else np.full(ok.sum(), 0.02)
        if m["config"]["tracker"]["range_sigma"] == "fixed":
            sig = np.full(ok.sum(), m["config"]["tracker"]["sigma_fixed_m"])
        sig = np.where(np.isfinite(sig), sig, 0.02)
        segs = extract_segments(pts, sig, origin_xy=org[n // 2]) if len(pts) >= 2 else None
        pose = gt.at(int(t[n // 2]))  # a batch of the whole scan: its middle pose
        if pose is None:
            continue
        if segs is None or not len(segs):
            det = ScanDetections(pose, [], [], np.zeros((0, 2, 2)), np.zeros((0, 2, 2)), ang, org,
                                 min(sc.range_max, 1e5))
        else:
            det = ScanDetections(pose, segs.rho, segs.phi, segs.cov, segs.endpoints, ang, org,
                                 min(sc.range_max, 1e5))
        scorer.add_scan(det)
    base = {s.name: s.to_row() for s in scorer.report().segments}
    ekf = json.loads((out / "lines_score.json").read_text())
    rows = []
    for s in ekf["segments"]:
        b = base[s["name"]]
        if not (s["visible_scans"] or b["visible_scans"]):
            continue

        def f(row: dict[str, Any], k: str, scale: float = 1.0) -> float | None:
            v = row.get(k)
            return None if v is None or (isinstance(v, float) and not math.isfinite(v)) \
                else v * scale
        rows.append([s["name"], f(s, "fraction_tracked"), f(b, "fraction_tracked"),
                     f(s, "endpoint_error_mean_m", 1e3), f(b, "endpoint_error_mean_m", 1e3),
                     f(s, "rho_error_mean_m", 1e3), f(b, "rho_error_mean_m", 1e3),
                     f(s, "phi_error_mean_rad", 180 / math.pi),
                     f(b, "phi_error_mean_rad", 180 / math.pi),
                     f(s, "fragments_mean"), f(b, "fragments_mean"), f(s, "within_2sigma"),
                     f(b, "within_2sigma")])
    head = ["true segment", "tracked EKF", "SM", "end pt mm EKF", "SM", "|Δρ| mm EKF", "SM",
            "|Δφ| deg EKF", "SM", "fragments EKF", "SM", "in 2σ EKF", "SM"]
    bsum = scorer.report().summary()
    return table(head, rows), {"baseline": base, "baseline_summary": bsum}


# --- 1b. laser-lines over held-out seeds ---------------------------------------------------------

def seed_consistency(work: Path, seeds: list[int], variants: dict[str, list[str]]
                     ) -> tuple[str, dict[str, Any]]:
    """``laser-lines`` simulated with each seed (not the sample log's 4), run with each variant's
    ``--set`` options: the confirmed track-scans within 2σ and the NEES mean over all seeds,
    and per true segment. One log is a single noise draw whose errors persist over many scans
    (a feature's estimate carries its start for its life), so consistency is measured here."""
    per: dict[str, dict[str, list[float]]] = {}
    for seed in seeds:
        log = work / "seeds" / f"laser-lines-{seed}.mcap"
        if not log.exists():
            scanloc("simulate", "laser-lines", "--seed", seed, "--out", log, "--force")
        for name, sets in variants.items():
            out = work / "seeds" / f"{name}-{seed}"
            scanloc("run", log, "--pipeline", "lines", "--no-plots", *sets, "--out", out)
            score = json.loads((out / "lines_score.json").read_text())
            acc = per.setdefault(name, {})
            for sg in score["segments"]:
                n = sg["n_detections"]
                if n:
                    a = acc.setdefault(sg["name"], [0.0, 0.0, 0.0])
                    a[0] += n * sg["within_2sigma"]
                    a[1] += n * sg["nees_mean"]
                    a[2] += n
    names = sorted({k for acc in per.values() for k in acc})
    head = ["variant", "track-scans", "in 2σ", "NEES mean"] + names
    rows, res = [], {}
    for name, acc in per.items():
        tot = np.sum([v for v in acc.values()], axis=0)
        res[name] = {"track_scans": int(tot[2]), "within_2sigma": tot[0] / tot[2],
                     "nees_mean": tot[1] / tot[2],
                     "segments": {k: v[0] / v[2] for k, v in acc.items()}}
        rows.append([name, int(tot[2]), tot[0] / tot[2], tot[1] / tot[2]]
                    + [acc[k][0] / acc[k][2] if k in acc else None for k in names])
    return table(head, rows), res


# --- 3. laser-building: the world-frame line map -------------------------------------------------

def world_consistency(out: Path, truth: Any) -> tuple[str, dict[str, Any]]:
    from pipelines.lines.scoring import line_to_base, segment_lines

    tracks, scans, _, _ = load(out)
    s0 = scans.dropna(subset=["true_x_m"]).iloc[0]
    # the odom frame in the world, from the first scan with a true pose
    dyaw = s0.true_yaw_rad - s0.odom_yaw_rad
    c, s = math.cos(dyaw), math.sin(dyaw)
    T_wo = np.array([s0.true_x_m - (c * s0.odom_x_m - s * s0.odom_y_m),
                     s0.true_y_m - (s * s0.odom_x_m + c * s0.odom_y_m), dyaw])
    rho_t, phi_t = segment_lines(truth.segments)
    index = {n: i for i, n in enumerate(truth.names)}
    conf = tracks[(tracks.state == "confirmed") & (tracks.true_segment.fillna("") != "")]
    k = np.array([index[n] for n in conf.true_segment])
    pose = scans.set_index("scan_index").loc[conf.scan_index]
    cov = np.stack([np.stack([conf.cov_rho_rho, conf.cov_rho_phi], -1),
                    np.stack([conf.cov_rho_phi, conf.cov_phi_phi], -1)], -2)
    out_rows, res = [], {}
    for name, (px, py, pyaw, truth_frame) in {
            "ground-truth pose": (pose.true_x_m.values, pose.true_y_m.values,
                                  pose.true_yaw_rad.values, None),
            "odometry pose": (pose.odom_x_m.values, pose.odom_y_m.values,
                              pose.odom_yaw_rad.values, T_wo)}.items():
        phi_w = conf.phi_rad.values + pyaw
        cw, sw = np.cos(phi_w), np.sin(phi_w)
        rho_w = conf.rho_m.values + cw * px + sw * py
        d = -sw * px + cw * py
        flip = rho_w < 0
        rho_w = np.abs(rho_w)
        phi_w = np.where(flip, phi_w + math.pi, phi_w)
        sg = np.where(flip, -1.0, 1.0)
        J = np.zeros((len(conf), 2, 2))
        J[:, 0, 0], J[:, 0, 1], J[:, 1, 1] = sg, sg * d, 1.0
        C = J @ cov @ np.swapaxes(J, 1, 2)
        if truth_frame is not None:  # the run's world covariance: line + dead-reckoned pose
            C = np.stack([np.stack([conf.cov_rho_rho_world, conf.cov_rho_phi_world], -1),
                          np.stack([conf.cov_rho_phi_world, conf.cov_phi_phi_world], -1)], -2)
        if truth_frame is None:
            tr, tp = rho_t[k], phi_t[k]
        else:  # the true walls in the odometry frame (as the run saw the start)
            tr, tp, _ = line_to_base(rho_t, phi_t, None, truth_frame)
            tr, tp = tr[k], tp[k]
        e = np.stack([rho_w - tr, np.mod(phi_w - tp + math.pi, 2 * math.pi) - math.pi], -1)
        nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(C), e)
        ok = nees <= CHI2_2_95
        per_feature = conf.assign(ok=ok).groupby("feature_id").ok.mean()
        res[name] = {"track_scans": int(len(ok)), "within_2sigma": float(ok.mean()),
                     "nees_median": float(np.median(nees)),
                     "features": int(per_feature.size),
                     "features_95": float((per_feature >= 0.95).mean()),
                     "rho_error_median_mm": float(1e3 * np.median(np.abs(e[:, 0]))),
                     "phi_error_median_deg": float(math.degrees(np.median(np.abs(e[:, 1]))))}
        r = res[name]
        out_rows.append([name, r["track_scans"], r["within_2sigma"], r["nees_median"],
                         r["features"], r["features_95"], r["rho_error_median_mm"],
                         r["phi_error_median_deg"]])
        # by what the vehicle was doing in that scan
        v, w = np.abs(pose.v_mps.values), np.abs(pose.omega_radps.values)
        for phase, sel in (("still", v < 0.01), ("straight", (v >= 0.01) & (w < 0.05)),
                           ("turning", (v >= 0.01) & (w >= 0.05))):
            if sel.any():
                res[name][f"within_2sigma_{phase}"] = float(ok[sel].mean())
                out_rows.append([f"  … {phase}", int(sel.sum()), float(ok[sel].mean()),
                                 float(np.median(nees[sel])), None, None,
                                 float(1e3 * np.median(np.abs(e[sel, 0]))),
                                 float(math.degrees(np.median(np.abs(e[sel, 1]))))])
    head = ["world frame from", "confirmed track-scans", "in 2σ (NEES ≤ 6.18)", "median NEES",
            "features", "features ≥ 95 % in 2σ", "median |Δρ_w| mm", "median |Δφ_w| deg"]
    return table(head, out_rows), res


# --- main -----------------------------------------------------------------------------------------

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, help="work folder (default: a temporary one)")
    ap.add_argument("--building-duration", type=float, default=None,
                    help="seconds of laser-building (default: the whole tour)")
    ap.add_argument("--json", type=Path, help="also write every number as JSON")
    ap.add_argument("--seeds", default="20-31",
                    help="held-out laser-lines seeds for the consistency table (a-b; 'none': skip)")
    ap.add_argument("--reuse-log", action="store_true",
                    help="keep a laser-building log already simulated into --work (same seed "
                         "and duration) instead of simulating it again")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="lines_experiments_"))
    work.mkdir(parents=True, exist_ok=True)
    from pipelines.lines.scoring import load_true_segments
    from pipelines.simulation.laser import LaserLinesConfig

    results: dict[str, Any] = {}
    # 1. laser-lines
    out = work / "laser-lines"
    wall = scanloc("run", SAMPLE, "--pipeline", "lines", "--out", out)
    truth = load_true_segments(SAMPLE.with_name("laser-lines.segments.json"))
    tracks, scans, events, man = load(out)
    print("## laser-lines: per true segment (confirmed track-scans)\n")
    text, res = segment_table(out, truth)
    print(text)
    s = res["summary"]
    nis = float((scans.mean_nis * scans.samples_matched).sum() / scans.samples_matched.sum())
    print(f"\nAll confirmed track-scans: {100 * s['within_2sigma']:.1f} % within 2σ (target "
          f"≥ {100 * TARGET_WITHIN_2SIGMA:.0f} %: {'met' if s['within_2sigma'] >= TARGET_WITHIN_2SIGMA else 'NOT met'}), "
          f"NEES mean {s['nees_mean']:.2f} (2 if consistent); per-sample NIS mean {nis:.3f} "
          f"(1 if consistent) over {int(scans.samples_matched.sum())} matched samples.")
    seen = [n for n, v in res["segments"].items() if v["visible_scans"]]
    missed = [n for n in seen if not res["segments"][n]["tracked_scans"]]
    print(f"True segments that entered the field of view (≥ 5 beams on ≥ 0.3 m of them): "
          f"{len(seen)}; tracked: {len(seen) - len(missed)}"
          + (f"; never tracked: {', '.join(missed)}" if missed else "") + ".\n")
    results["laser_lines"] = {**res, "nis_mean": nis}
    print("## laser-lines: fragments per true segment against distance travelled "
          "(mean distinct feature ids per tracked scan)\n")
    print(fragments_by_distance(tracks, scans) + "\n")
    t = 0.0
    sections = []
    for k, (dur, v, w) in enumerate(LaserLinesConfig().motion):
        kind = "straight" if w == 0 else ("left turn" if w > 0 else "right turn")
        sections.append((f"{k + 1}: {kind} (V {v:g} m/s, θ̇ {w:g} rad/s)", t, t + dur))
        t += dur
    print("## laser-lines: track operations per section of the drive\n")
    print(events_by_section(events, sections) + "\n")
    print("## laser-lines: EKF tracker against the batch split-and-merge baseline (SM), same "
          "scans\n")
    text, bres = baseline_compare(SAMPLE, out, truth)
    print(text + "\n")
    results["laser_lines"].update(bres)
    if args.seeds != "none":
        a, _, b = args.seeds.partition("-")
        seeds = list(range(int(a), int(b or a) + 1))
        derived = ["--set", f"tracker.v_noise_density_mps_sqrthz={ODOM_DENSITY:g}",
                   "--set", f"tracker.omega_noise_density_radps_sqrthz={ODOM_DENSITY:g}"]
        text, sres = seed_consistency(work, seeds, {"defaults": [], "odometry only": derived})
        print(f"## laser-lines over held-out seeds {seeds[0]}–{seeds[-1]} (confirmed track-scans "
              "of all seeds; per true segment: in 2σ)\n")
        print(text + "\n")
        results["laser_lines_seeds"] = sres
    dur_ll = log_duration_s(scans)
    rtf = {"laser-lines": {"log_s": dur_ll, "run_with_plots_s": wall,
                           "tracker_s": man["tracker_time_s"]}}
    rtf["laser-lines"]["run_no_plots_s"] = scanloc("run", SAMPLE, "--pipeline", "lines",
                                                   "--no-plots", "--out", work / "ll-np")
    # 3. laser-building
    blog = work / "laser-building.mcap"
    sim_args = ["simulate", "laser-building", "--out", blog, "--seed", "1", "--force"]
    if args.building_duration:
        sim_args += ["--duration", args.building_duration]
    if not (args.reuse_log and blog.exists()
            and blog.with_name("laser-building.segments.json").exists()):
        scanloc(*sim_args)
    bout = work / "laser-building"
    bwall = scanloc("run", blog, "--pipeline", "lines", *BUILDING_RUN, "--out", bout)
    btruth = load_true_segments(blog.with_name("laser-building.segments.json"))
    btracks, bscans, bevents, bman = load(bout)
    dur_b = log_duration_s(bscans)
    driven = float(np.nansum(np.hypot(np.diff(bscans.true_x_m), np.diff(bscans.true_y_m))))
    print(f"## laser-building ({dur_b:.0f} s, {driven:.0f} m driven, {len(bscans)} scans of "
          f"{int(bscans.samples.iloc[0])} beams): the world-frame line map\n")
    text, wres = world_consistency(bout, btruth)
    print(text + "\n")
    bs = json.loads((bout / "lines_score.json").read_text())["summary"]
    print(f"Vehicle frame against the truth: {bs['segments_tracked']} of "
          f"{bs['segments_visible']} visible true segments tracked, "
          f"{100 * bs['fraction_tracked']:.1f} % of visible segment-scans, "
          f"{100 * bs['within_2sigma']:.1f} % of confirmed track-scans within 2σ, "
          f"fragments {bs['fragments_mean']:.2f} per tracked segment-scan.\n")
    _, bb = baseline_compare(blog, bout, btruth)
    b2 = bb["baseline_summary"]
    # the baseline's segments are this scan's; the tracker's confirmed features include those
    # not seen in the scan (occluded, behind the vehicle), predicted by odometry alone
    seen = btracks[(btracks.state == "confirmed") & (btracks.samples_matched > 0)
                   & btracks.rho_error_m.notna()]
    ekf_seen = {"rho_error_mean_m": float(seen.rho_error_m.abs().mean()),
                "phi_error_mean_rad": float(seen.phi_error_rad.abs().mean()),
                "track_scans": int(len(seen))}
    print(f"Baseline (split-and-merge) on the same scans: {100 * b2['fraction_tracked']:.1f} % of "
          f"visible segment-scans, |Δρ| {1e3 * b2['rho_error_mean_m']:.1f} mm (EKF "
          f"{1e3 * bs['rho_error_mean_m']:.1f} over all confirmed track-scans, "
          f"{1e3 * ekf_seen['rho_error_mean_m']:.1f} over those matched in the scan), |Δφ| "
          f"{math.degrees(b2['phi_error_mean_rad']):.2f}° (EKF "
          f"{math.degrees(bs['phi_error_mean_rad']):.2f}°, "
          f"{math.degrees(ekf_seen['phi_error_mean_rad']):.2f}°), fragments "
          f"{b2['fragments_mean']:.2f}, {100 * b2['within_2sigma']:.1f} % within 2σ.\n")
    results["laser_building"] = {"world": wres, "summary": bs, "baseline_summary": b2,
                                 "ekf_matched_in_scan": ekf_seen,
                                 "driven_m": driven, "log_s": dur_b}
    rtf["laser-building"] = {"log_s": dur_b, "run_with_plots_s": bwall,
                             "tracker_s": bman["tracker_time_s"]}
    rtf["laser-building"]["run_no_plots_s"] = scanloc(
        "run", blog, "--pipeline", "lines", *BUILDING_RUN, "--no-plots", "--out", work / "lb-np")
    rtf["laser-building"]["run_no_plots_no_score_s"] = scanloc(
        "run", blog, "--pipeline", "lines", *BUILDING_RUN, "--no-plots", "--set",
        "score_every=1000000000", "--out", work / "lb-ns")
    rtf["laser-lines"]["run_no_plots_no_score_s"] = scanloc(
        "run", SAMPLE, "--pipeline", "lines", "--no-plots", "--set", "score_every=1000000000",
        "--out", work / "ll-ns")
    print("## Real-time factor of whole runs (log duration / wall time of `scanloc run`, "
          "process start to exit; > 1 is faster than real time)\n")
    rows = []
    for name, v in rtf.items():
        rows.append([name, v["log_s"], v["log_s"] / v["run_with_plots_s"],
                     v["log_s"] / v["run_no_plots_s"], v["log_s"] / v["run_no_plots_no_score_s"],
                     v["log_s"] / v["tracker_s"]])
    print(table(["log", "log s", "RTF: with figures", "no figures", "no figures, no scoring",
                 "tracker alone"], rows) + "\n")
    results["real_time"] = rtf
    if args.json:
        from formats.jsonio import write_json
        from pipelines.lines.outputs import _finite

        write_json(args.json, _finite(json.loads(json.dumps(results, default=float))))
    print(f"(work folder: {work})")


if __name__ == "__main__":
    main()
