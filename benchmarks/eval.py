"""Evaluation speed: scanloc eval vs evo_ape on the same 10 000-pose TUM files.

Usage: ``python benchmarks/eval.py [--poses N] [--out FILE.json]``. Prints the timings and
writes them as JSON. Needs evo (a test dependency) for the comparison.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from formats.records import Trajectory
from formats.tum import write_tum


def make_files(folder: Path, n: int) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    t = np.arange(n) / 100.0
    xyz = np.stack([3 * np.cos(0.05 * t), 2 * np.sin(0.07 * t), 0.2 * np.sin(0.3 * t)], axis=1)
    rot = Rotation.from_euler("xyz", np.stack([0.05 * np.sin(t), 0.05 * np.cos(t), 0.1 * t], 1))
    t_ns = 1_700_000_000_000_000_000 + np.round(t * 1e9).astype(np.int64)
    gt = Trajectory(t_ns=t_ns, xyz=xyz, quat_xyzw=rot.as_quat())
    est = Trajectory(t_ns=t_ns, xyz=xyz + rng.normal(0, 0.03, xyz.shape),
                     quat_xyzw=(rot * Rotation.from_rotvec(rng.normal(0, 0.01, xyz.shape))).as_quat())
    write_tum(folder / "gt.tum", gt)
    write_tum(folder / "est.tum", est)
    return folder / "gt.tum", folder / "est.tum"


def _tool(name: str) -> str | None:
    """A console script of the running interpreter's environment, else on PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.is_file() else shutil.which(name)


def time_call(fn: object, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--poses", type=int, default=10_000)
    ap.add_argument("--out", type=Path, default=Path("bench_out/eval.json"))
    args = ap.parse_args()
    from formats.groundtruth import read_ground_truth
    from formats.plots.eval_plots import plot_evaluation
    from pipelines.evaluation import EvalConfig, evaluate
    from scanloc_cli.evaluate import _series

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        gt_path, est_path = make_files(folder, args.poses)
        results: dict[str, float | int | str] = {"poses": args.poses}
        results["read_s"] = time_call(lambda: (read_ground_truth(gt_path),
                                               read_ground_truth(est_path)))
        gt, est = read_ground_truth(gt_path), read_ground_truth(est_path)
        cfg = EvalConfig(align="se3", delta=1, delta_unit="frames")
        results["evaluate_s"] = time_call(lambda: evaluate(est, gt, cfg))
        res = evaluate(est, gt, cfg)
        results["plots_s"] = time_call(
            lambda: plot_evaluation(folder / "plots", gt, [_series(res)], "1 frame"), repeat=1)
        scanloc = _tool("scanloc")
        cmd = [scanloc] if scanloc else [sys.executable, "-m", "scanloc_cli.main"]
        results["scanloc_eval_cli_s"] = time_call(lambda: subprocess.run(
            [*cmd, "eval", str(est_path), "--gt", str(gt_path), "--align", "se3"],
            check=True, capture_output=True), repeat=1)
        try:
            from evo.core import metrics, sync
            from evo.tools import file_interface
        except ImportError:
            results["evo"] = "not installed"
        else:
            def evo_api() -> None:
                ref = file_interface.read_tum_trajectory_file(str(gt_path))
                e = file_interface.read_tum_trajectory_file(str(est_path))
                ref, e = sync.associate_trajectories(ref, e, max_diff=0.01)
                e.align(ref)
                for rel in (metrics.PoseRelation.translation_part,
                            metrics.PoseRelation.rotation_angle_deg):
                    m = metrics.APE(rel)
                    m.process_data((ref, e))
                    m.get_all_statistics()
            results["evo_api_ape_s"] = time_call(evo_api)
            evo_ape = _tool("evo_ape")
            if evo_ape:
                results["evo_ape_cli_s"] = time_call(lambda: subprocess.run(
                    [evo_ape, "tum", str(gt_path), str(est_path), "--align"],
                    check=True, capture_output=True), repeat=1)
    for k, v in results.items():
        print(f"{k:22s} {v:.4f}" if isinstance(v, float) else f"{k:22s} {v}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
