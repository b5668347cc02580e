"""Shared figure helpers: headless backend, atomic PNG/PDF saving, pose angle conversion."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from formats.records import Trajectory  # noqa: E402

GT_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.2, "label": "ground truth"}


def save_figure(fig: plt.Figure, path: Path, formats: tuple[str, ...] = ("png", "pdf")) -> list[Path]:
    """Write ``fig`` as ``path.with_suffix('.png')`` (and ``.pdf``) atomically; closes it."""
    from formats.atomic import atomic_write_bytes

    written = []
    for fmt in formats:
        buf = io.BytesIO()
        # metadata without creation dates keeps files byte-identical between runs
        meta = {"Software": None} if fmt == "png" else {"CreationDate": None, "Producer": None}
        fig.savefig(buf, format=fmt, dpi=120, bbox_inches="tight", metadata=meta)
        out = path.with_suffix("." + fmt)
        atomic_write_bytes(out, buf.getvalue())
        written.append(out)
    fig.clear()  # drops the artists (and their data) now, not when the cycle collector runs
    plt.close(fig)
    return written


def rpy_deg(traj: Trajectory) -> np.ndarray:
    """Roll, pitch, yaw in degrees (ZYX Tait–Bryan), yaw unwrapped for plotting, (N, 3)."""
    if len(traj) == 0:
        return np.zeros((0, 3))
    ypr = Rotation.from_quat(traj.quat_xyzw).as_euler("ZYX")
    rpy = ypr[:, ::-1].copy()
    rpy[:, 2] = np.unwrap(rpy[:, 2])
    return np.degrees(rpy)


def seconds(t_ns: np.ndarray, t0_ns: int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - t0_ns) * 1e-9


MAX_PLOT_POINTS = 20000


def thin(n: int, max_points: int = MAX_PLOT_POINTS) -> slice:
    """A stride slice keeping at most ``max_points`` of ``n`` evenly spaced samples."""
    step = max(1, -(-n // max_points))
    return slice(None, None, step) if n else slice(None)


def _thinned(traj: Trajectory) -> Trajectory:
    sl = thin(len(traj))
    if sl.step in (None, 1):
        return traj
    return Trajectory(np.asarray(traj.t_ns)[sl], np.asarray(traj.xyz)[sl],
                      np.asarray(traj.quat_xyzw)[sl], traj.frame_id)


POSE_VIEWS = ("trajectories_xy", "xyz_time", "rpy_time")


def plot_poses(out: Path, gt: Trajectory | None, named: Sequence[tuple[str, Trajectory]],
               formats: tuple[str, ...] = ("png", "pdf"),
               views: Sequence[str] = POSE_VIEWS) -> list[Path]:
    """Overhead XY view (``trajectories_xy``), x/y/z (``xyz_time``) and roll/pitch/yaw
    (``rpy_time``) against time, each estimate labelled, ground truth dashed when given;
    ``views`` picks some of them."""
    gt = _thinned(gt) if gt is not None else None  # long logs: a drawable number of points
    named = [(label, _thinned(traj)) for label, traj in named]
    firsts = [int(t.t_ns[0]) for _, t in named if len(t)] + ([int(gt.t_ns[0])] if gt is not None and len(gt) else [])
    t0 = min(firsts) if firsts else 0
    written: list[Path] = []
    if "trajectories_xy" in views:
        written += _plot_xy(out, gt, named, formats)
    for stem, labels, of in (
        ("xyz_time", ("x [m]", "y [m]", "z [m]"), lambda t: t.xyz),
        ("rpy_time", ("roll [deg]", "pitch [deg]", "yaw [deg]"), rpy_deg),
    ):
        if stem not in views:
            continue
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        gt_vals = of(gt) if gt is not None else None
        for k, axk in enumerate(axes):
            if gt is not None:
                axk.plot(seconds(gt.t_ns, t0), gt_vals[:, k], **GT_STYLE)
            for label, traj in named:
                axk.plot(seconds(traj.t_ns, t0), of(traj)[:, k], linewidth=1.0, label=label)
            axk.set_ylabel(labels[k])
            axk.grid(True, alpha=0.3)
        axes[0].legend(loc="best", fontsize="small")
        axes[-1].set_xlabel("time [s]")
        written += save_figure(fig, out / stem, formats)
    return written


def _plot_xy(out: Path, gt: Trajectory | None, named: Sequence[tuple[str, Trajectory]],
             formats: tuple[str, ...]) -> list[Path]:
    fig, ax = plt.subplots(figsize=(6.5, 6))
    if gt is not None:
        ax.plot(gt.xyz[:, 0], gt.xyz[:, 1], **GT_STYLE)
    for label, traj in named:
        ax.plot(traj.xyz[:, 0], traj.xyz[:, 1], linewidth=1.0, label=label)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Overhead view")
    ax.legend(loc="best", fontsize="small")
    ax.grid(True, alpha=0.3)
    return save_figure(fig, out / "trajectories_xy", formats)
