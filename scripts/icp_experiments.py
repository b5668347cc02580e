#!/usr/bin/env python3
"""Reproduce the ICP-pipeline figures quoted in the README (issue 4's acceptance checks).

Runs ``scanloc run`` and ``scanloc eval`` on the sample logs exactly as a user would and prints a
Markdown report; ``--json`` also writes every number. Experiments:

1. prior map, ``kinect-line`` and ``kinect-circle``: position / yaw RMS, final error, ANEES;
2. map built from the first scan, ``kinect-circle`` (compare with the paper's IEKF RMS
   10.6 cm, 14.2 cm, 5.7°);
3. ``kinect-corridor``: ICP covariance along vs across the corridor, degeneracy flags, errors;
4. robustness: final error against initial yaw error (0, 15, 45, 90, 135°) on ``kinect-circle``,
   each filter pre-aligning ICP with its own prediction, with and without the yaw search;
5. the convergence stop: the default configuration against the same with 25 fixed iterations;
6. consistency over ICP sampling seeds 0-7 (IEKF, prior map, ``kinect-line`` and
   ``kinect-circle``): one run's ANEES against the mean over seeds (docs/icp.md, "Consistency");
7. robustness over sampling seeds 0-7 with ICP pre-aligned with the prediction only (paper): how
   often each filter recovers (final position error < 5 cm and yaw error < 2°).

Usage: ``python scripts/icp_experiments.py [--out DIR] [--json FILE] [--only 1,2,3,4,5,6,7]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
LOGS = {"line": ROOT / "sample_logs/kinect-line.mcap", "circle": ROOT / "sample_logs/kinect-circle",
        "corridor": ROOT / "sample_logs/kinect-corridor.bag"}
SCANLOC = [sys.executable, "-m", "scanloc_cli.main", "-q"]


def scanloc(*args: str) -> None:
    subprocess.run([*SCANLOC, *args], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)


def run_and_eval(log: Path, out: Path, *extra: str) -> dict:
    scanloc("run", str(log), "--pipeline", "icp", "--out", str(out), "--no-plots", *extra)
    scanloc("eval", str(out), "--gt", str(out / "ground_truth.tum"), "--json", str(out / "eval.json"))
    doc = json.loads((out / "eval.json").read_text())
    return {e["name"]: e["metrics"] for e in doc["estimates"]}


def row(name: str, m: dict) -> str:
    return (f"| {name} | {m['rms_x_m'] * 100:.2f} | {m['rms_y_m'] * 100:.2f} | {m['rms_yaw_deg']:.2f} "
            f"| {abs(m['final_x_m']) * 100:.2f} | {abs(m['final_y_m']) * 100:.2f} "
            f"| {abs(m['final_yaw_deg']):.2f} | {m['anees']:.2f} [{m['anees_lo']:.2f}, {m['anees_hi']:.2f}] |")


HEADER = ("| run | RMS x [cm] | RMS y [cm] | RMS yaw [°] | final x [cm] | final y [cm] | final yaw [°] "
          "| ANEES [95 % interval] |\n|---|---|---|---|---|---|---|---|")


def accuracy(tmp: Path, report: list[str], numbers: dict) -> None:
    report += ["### Prior map", "", HEADER]
    for scen in ("line", "circle"):
        res = run_and_eval(LOGS[scen], tmp / f"prior_{scen}")
        numbers[f"prior_{scen}"] = res
        report += [row(f"kinect-{scen} {f.upper()}", m) for f, m in res.items()]
    report += ["", "### Map built from the first scan", "", HEADER]
    res = run_and_eval(LOGS["circle"], tmp / "first_scan_circle", "--map-from-first-scan")
    numbers["first_scan_circle"] = res
    report += [row(f"kinect-circle {f.upper()}", m) for f, m in res.items()]
    report += ["| paper, IEKF (real robot) | 10.6 | 14.2 | 5.7 | 14.3 | 1(0?).2 | 9.7 | — |",
               "| paper, MEKF (real robot) | 18.5 | 21.3 | 12.4 | 29.4 | 5.7 | 21.3 | — |", ""]


def corridor(tmp: Path, report: list[str], numbers: dict) -> None:
    out = tmp / "corridor"
    res = run_and_eval(LOGS["corridor"], out)
    d = np.load(out / "icp_diagnostics.npz")
    T = d["T_world_body_icp"]
    cov = d["cov_body"]
    ok = np.isfinite(cov).all(axis=(1, 2))
    # corridor axis = world x; body-frame translation covariance -> world frame
    R = T[ok, :3, :3]
    C = np.einsum("nij,njk,nlk->nil", R, cov[ok, 3:, 3:], R)
    ratio = C[:, 0, 0] / C[:, 1, 1]  # along (x) over across (lateral y)
    deg = d["degenerate"][ok]
    gains = np.load(out / "gains_iekf.npz")["K"]
    room = np.load(tmp / "prior_circle" / "gains_iekf.npz")["K"] if (tmp / "prior_circle").exists() else None
    numbers["corridor"] = {"eval": res, "var_along_over_across_median": float(np.median(ratio)),
                           "var_along_over_across_min": float(ratio.min()),
                           "degenerate_fraction": float(deg.mean()),
                           "iekf_gain_x_x_median": float(np.median(gains[:, 3, 3]))}
    report += ["### Degenerate corridor (`kinect-corridor`)", "",
               f"ICP covariance along / across the corridor (world x over lateral y), per scan: median "
               f"{np.median(ratio):.3g}, minimum {ratio.min():.3g}; degeneracy flag raised on "
               f"{deg.mean() * 100:.0f} % of scans; IEKF gain K[x, x] median "
               f"{np.median(gains[:, 3, 3]):.3g}"
               + (f" (room, `kinect-circle`: {np.median(room[:, 3, 3]):.3g})" if room is not None else "")
               + " — the filter leans on odometry along the corridor.", "", HEADER]
    report += [row(f"kinect-corridor {f.upper()}", m) for f, m in res.items()] + [""]


def robustness(tmp: Path, report: list[str], numbers: dict) -> None:
    numbers["robustness"] = {}
    for label, key, extra in (("with the yaw-hypothesis search (default)", "search", ()),
                              ("ICP pre-aligned with the prediction only (paper)", "prediction",
                               ("--set", "yaw_search_sigma_deg=none"))):
        report += [f"### Robustness to the initial yaw error (`kinect-circle`, prior map, "
                   f"per-filter ICP), {label}", "",
                   "| initial yaw error [°] | IEKF final pos [cm] | IEKF final yaw [°] | IEKF RMS yaw [°] "
                   "| MEKF final pos [cm] | MEKF final yaw [°] | MEKF RMS yaw [°] |",
                   "|---|---|---|---|---|---|---|"]
        numbers["robustness"][key] = {}
        for err in (0, 15, 45, 90, 135):
            sigma = max(np.deg2rad(err), 0.02)
            res = run_and_eval(LOGS["circle"], tmp / f"yaw{err}_{key}",
                               "--set", f"initial_yaw_error_deg={err}",
                               "--set", f"initial_sigma_yaw_rad={sigma:.6f}",
                               "--set", "prealign=per_filter", *extra)
            numbers["robustness"][key][str(err)] = res
            cells = []
            for f in ("iekf", "mekf"):
                m = res[f]
                cells += [f"{np.hypot(m['final_x_m'], m['final_y_m']) * 100:.1f}",
                          f"{abs(m['final_yaw_deg']):.1f}", f"{m['rms_yaw_deg']:.1f}"]
            report.append(f"| {err} | " + " | ".join(cells) + " |")
        report.append("")


def convergence_stop(tmp: Path, report: list[str], numbers: dict) -> None:
    report += ["### Convergence stop (default) against 25 fixed iterations, all else default", "",
               HEADER]
    numbers["stop"] = {}
    fixed = ("--set", "icp.stop_rotation_rad=none", "--set", "icp.stop_translation_m=none")
    for scen in ("line", "circle"):
        for label, extra in (("convergence stop", ()), ("25 fixed iterations", fixed)):
            out = tmp / f"stop_{scen}_{'fixed' if extra else 'stop'}"
            res = run_and_eval(LOGS[scen], out, "--filter", "iekf", *extra)
            iters = np.loadtxt(out / "icp_diagnostics.csv", delimiter=",", skiprows=1,
                               usecols=10, ndmin=1)
            numbers["stop"][f"{scen}_{'fixed' if extra else 'stop'}"] = dict(
                res, mean_iterations=float(iters.mean()))
            report.append(row(f"kinect-{scen} IEKF, {label} (mean {iters.mean():.1f} iterations)",
                              res["iekf"]))
    report.append("")


SEEDS = range(8)


def seed_spread(tmp: Path, report: list[str], numbers: dict) -> None:
    report += ["### Consistency over ICP sampling seeds (IEKF, prior map, `--set seed=K`)", "",
               "| log | ANEES, seed 0 | mean over seeds 0-7 | min | max | seeds inside | 95 % interval "
               "| independent samples (mean) | seeds inside the correlated interval |",
               "|---|---|---|---|---|---|---|---|---|"]
    numbers["seeds"] = {}
    for scen in ("line", "circle"):
        runs = [run_and_eval(LOGS[scen], tmp / f"seed_{scen}_{k}", "--filter", "iekf",
                             "--set", f"seed={k}")["iekf"] for k in SEEDS]
        a = np.array([m["anees"] for m in runs])
        lo, hi = runs[0]["anees_lo"], runs[0]["anees_hi"]
        n_eff = np.array([m["anees_n_eff"] for m in runs])
        inside_corr = sum(m["nees_consistent_corr"] for m in runs)
        numbers["seeds"][scen] = {"anees": a.tolist(), "mean": float(a.mean()), "lo": lo, "hi": hi,
                                  "n_eff": n_eff.tolist(), "inside_corr": int(inside_corr)}
        report.append(f"| kinect-{scen} | {a[0]:.2f} | {a.mean():.2f} | {a.min():.2f} | {a.max():.2f} "
                      f"| {int(((a >= lo) & (a <= hi)).sum())} of {len(a)} | [{lo:.2f}, {hi:.2f}] "
                      f"| {n_eff.mean():.0f} of {runs[0]['poses']} | {inside_corr} of {len(a)} |")
    report.append("")


RECOVERED_M, RECOVERED_DEG = 0.05, 2.0


def robustness_over_seeds(tmp: Path, report: list[str], numbers: dict) -> None:
    report += ["### Recovery from an initial yaw error over ICP sampling seeds 0-7 (`kinect-circle`, "
               "prior map, per-filter ICP pre-aligned with the prediction only)", "",
               f"A run recovers when its final position error is below {RECOVERED_M * 100:.0f} cm "
               f"and its final yaw error below {RECOVERED_DEG:.0f}°.", "",
               "| initial yaw error [°] | IEKF recovered | MEKF recovered |", "|---|---|---|"]
    numbers["recovery"] = {}
    for err in (45, 90, 135):
        sigma = np.deg2rad(err)
        ok = {"iekf": 0, "mekf": 0}
        for k in SEEDS:
            res = run_and_eval(LOGS["circle"], tmp / f"recover{err}_{k}",
                               "--set", f"initial_yaw_error_deg={err}",
                               "--set", f"initial_sigma_yaw_rad={sigma:.6f}",
                               "--set", "prealign=per_filter", "--set", "yaw_search_sigma_deg=none",
                               "--set", f"seed={k}")
            for f, m in res.items():
                ok[f] += int(np.hypot(m["final_x_m"], m["final_y_m"]) < RECOVERED_M
                             and abs(m["final_yaw_deg"]) < RECOVERED_DEG)
        numbers["recovery"][str(err)] = dict(ok, runs=len(SEEDS))
        report.append(f"| {err} | {ok['iekf']} of {len(SEEDS)} | {ok['mekf']} of {len(SEEDS)} |")
    report.append("")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="keep the run folders here (default: a temporary folder)")
    ap.add_argument("--json", type=Path, help="write every number to this JSON file")
    ap.add_argument("--only", default="1,2,3,4,5,6,7", help="experiments to run, e.g. 1,3")
    args = ap.parse_args()
    only = {int(x) for x in args.only.split(",")}
    report: list[str] = []
    numbers: dict = {}
    with tempfile.TemporaryDirectory() as td:
        tmp = args.out or Path(td)
        tmp.mkdir(parents=True, exist_ok=True)
        if only & {1, 2}:
            accuracy(tmp, report, numbers)
        if 3 in only:
            corridor(tmp, report, numbers)
        if 4 in only:
            robustness(tmp, report, numbers)
        if 5 in only:
            convergence_stop(tmp, report, numbers)
        if 6 in only:
            seed_spread(tmp, report, numbers)
        if 7 in only:
            robustness_over_seeds(tmp, report, numbers)
    print("\n".join(report))
    if args.json:
        args.json.write_text(json.dumps(numbers, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
