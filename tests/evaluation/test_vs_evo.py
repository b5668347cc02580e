"""APE and RPE agree with evo's own API, every statistic, to 1e-9."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D
from scipy.spatial.transform import Rotation

from formats.records import Trajectory
from pipelines.evaluation import EvalConfig, evaluate
from tests.evaluation.conftest import make_traj, perturb, transform

STATS = ("rmse", "mean", "median", "std", "min", "max", "sse")


def to_evo(traj: Trajectory) -> PoseTrajectory3D:
    return PoseTrajectory3D(positions_xyz=traj.xyz.copy(),
                            orientations_quat_wxyz=traj.quat_xyzw[:, [3, 0, 1, 2]].copy(),
                            timestamps=traj.t_ns * 1e-9)


def evo_aligned(ref: PoseTrajectory3D, est: PoseTrajectory3D, align: str) -> PoseTrajectory3D:
    est = copy.deepcopy(est)
    if align == "origin":
        est.align_origin(ref)
    elif align in ("se3", "sim3"):
        est.align(ref, correct_scale=align == "sim3")
    return est


def inputs(seed: int) -> tuple[Trajectory, Trajectory]:
    gt = make_traj(n=300)
    est = transform(perturb(gt, seed), Rotation.from_euler("zyx", [0.7, 0.1, -0.05]),
                    np.array([1.0, -2.0, 0.5]), scale=1.0)
    return gt, est


@pytest.mark.parametrize("align", ["none", "origin", "se3", "sim3"])
def test_ape_matches_evo(align: str) -> None:
    gt, est = inputs(seed=1)
    ref_e, est_e = evo_sync.associate_trajectories(to_evo(gt), to_evo(est), max_diff=0.001)
    est_e = evo_aligned(ref_e, est_e, align)
    ours = evaluate(est, gt, EvalConfig(align=align)).metrics()
    for part, rel in (("trans", evo_metrics.PoseRelation.translation_part),
                      ("rot", evo_metrics.PoseRelation.rotation_angle_deg)):
        m = evo_metrics.APE(rel)
        m.process_data((ref_e, est_e))
        ref_stats = m.get_all_statistics()
        for s in STATS:
            assert ours[f"ape_{part}_{s}"] == pytest.approx(ref_stats[s], abs=1e-9, rel=1e-9), s


@pytest.mark.parametrize("align", ["none", "origin", "se3", "sim3"])
@pytest.mark.parametrize(("delta", "unit", "evo_unit"), [
    (1, "frames", evo_metrics.Unit.frames), (7, "frames", evo_metrics.Unit.frames),
    (0.5, "m", evo_metrics.Unit.meters),
])
def test_rpe_matches_evo(align: str, delta: float, unit: str, evo_unit: evo_metrics.Unit) -> None:
    gt, est = inputs(seed=2)
    if align == "sim3":  # make scale matter
        est = transform(est, Rotation.identity(), np.zeros(3), scale=1.3)
    ref_e, est_e = evo_sync.associate_trajectories(to_evo(gt), to_evo(est), max_diff=0.001)
    est_e = evo_aligned(ref_e, est_e, align)
    ours = evaluate(est, gt, EvalConfig(align=align, delta=delta, delta_unit=unit)).metrics()
    for part, rel in (("trans", evo_metrics.PoseRelation.translation_part),
                      ("rot", evo_metrics.PoseRelation.rotation_angle_deg)):
        m = evo_metrics.RPE(rel, delta=delta, delta_unit=evo_unit, all_pairs=False,
                            pairs_from_reference=True)
        m.process_data((ref_e, est_e))
        ref_stats = m.get_all_statistics()
        assert ours["rpe_pairs"] == len(m.error)
        for s in STATS:
            assert ours[f"rpe_{part}_{s}"] == pytest.approx(ref_stats[s], abs=1e-9, rel=1e-9), s


def test_association_matches_evo_on_subsampled_estimate() -> None:
    """An estimate at a subset of ground-truth stamps (plus jitter) pairs like evo's sync."""
    gt = make_traj(n=500, rate_hz=100.0)
    keep = np.arange(0, 500, 3)
    est = perturb(Trajectory(t_ns=gt.t_ns[keep] + 200_000, xyz=gt.xyz[keep],
                             quat_xyzw=gt.quat_xyzw[keep]), seed=3)
    ref_e, est_e = evo_sync.associate_trajectories(to_evo(gt), to_evo(est), max_diff=0.001)
    res = evaluate(est, gt, EvalConfig(align="se3", max_dt_s=0.011))
    assert len(res.est_aligned) == est_e.num_poses
    est_e.align(ref_e)
    m = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    m.process_data((ref_e, est_e))
    # ours interpolates to the exact stamp, evo takes the nearest sample 0.2 ms away
    assert res.metrics()["ape_trans_rmse"] == pytest.approx(m.get_statistic(
        evo_metrics.StatisticsType.rmse), rel=2e-2)
