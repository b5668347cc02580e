"""Shared figure helpers: headless backend, atomic PNG/PDF saving, pose angle conversion."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from formats.records import Trajectory  # noqa: E402

GT_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.2, "label": "ground truth"}


def save_figure(fig: "plt.Figure", path: Path, formats: tuple[str, ...] = ("png", "pdf")) -> list[Path]:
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
