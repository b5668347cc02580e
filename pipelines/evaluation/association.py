"""Time association of an estimate with ground truth, and clock-offset estimation.

Ground truth is interpolated at each estimate stamp: linearly for position, by SLERP for
rotation. An estimate stamp is kept only when ground truth has a sample within ``max_dt_s``
of it on *both* sides (or exactly at it), so gaps in the ground truth (lost tracking) are
never bridged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import fftconvolve
from scipy.spatial.transform import Rotation

from formats.errors import DataError
from formats.records import Trajectory

NS_PER_S = 1_000_000_000


@dataclass(frozen=True, slots=True)
class Association:
    """Estimate poses paired with ground truth at the same instants.

    Attributes:
        est_index: ``(M,)`` indices into the estimate that were kept.
        t_ns: ``(M,)`` estimate stamps (estimate clock) of the pairs.
        est: the estimate restricted to the kept poses (covariances too).
        gt: ground truth interpolated at ``t_ns + offset_ns`` (stamps are ``t_ns``).
        offset_ns: clock offset used; ground-truth time = estimate time + offset.
    """

    est_index: np.ndarray
    t_ns: np.ndarray
    est: Trajectory
    gt: Trajectory
    offset_ns: int


def interpolate_poses(
    t_ns: np.ndarray, xyz: np.ndarray, quat_xyzw: np.ndarray, t_query_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate poses at query times inside ``[t_ns[0], t_ns[-1]]``.

    Args:
        t_ns: ``(N,)`` strictly increasing sample stamps, int ns.
        xyz: ``(N, 3)`` positions.
        quat_xyzw: ``(N, 4)`` orientations.
        t_query_ns: ``(M,)`` query stamps, each within the sample span.

    Returns:
        ``(M, 3)`` positions (linear) and ``(M, 4)`` quaternions (SLERP).
    """
    t_query_ns = np.asarray(t_query_ns, dtype=np.int64)
    hi = np.clip(np.searchsorted(t_ns, t_query_ns, side="right"), 1, len(t_ns) - 1)
    lo = hi - 1
    # fraction in float from int differences keeps ns precision for 1e18-scale stamps
    u = (t_query_ns - t_ns[lo]).astype(np.float64) / (t_ns[hi] - t_ns[lo]).astype(np.float64)
    pos = xyz[lo] + u[:, None] * (xyz[hi] - xyz[lo])
    r_lo = Rotation.from_quat(quat_xyzw[lo])
    r_hi = Rotation.from_quat(quat_xyzw[hi])
    # SLERP: R(u) = R_lo exp(u log(R_lo^-1 R_hi))
    delta = (r_lo.inv() * r_hi).as_rotvec()
    quat = (r_lo * Rotation.from_rotvec(u[:, None] * delta)).as_quat()
    return pos, quat


def _subset(traj: Trajectory, idx: np.ndarray) -> Trajectory:
    return Trajectory(
        t_ns=traj.t_ns[idx], xyz=traj.xyz[idx], quat_xyzw=traj.quat_xyzw[idx],
        frame_id=traj.frame_id, cov=None if traj.cov is None else traj.cov[idx],
        cov_order=traj.cov_order, cov_frame=traj.cov_frame, meta=dict(traj.meta),
    )


def associate(
    est: Trajectory, gt: Trajectory, *, max_dt_s: float = 0.02, offset_ns: int = 0,
    name: str = "estimate",
) -> Association:
    """Pair every estimate pose with ground truth interpolated at its stamp.

    Args:
        est: estimate, stamps strictly increasing.
        gt: ground truth, stamps strictly increasing, at least two poses.
        max_dt_s: largest distance, s, from the query stamp to the ground-truth samples
            on each side used for interpolation.
        offset_ns: constant clock offset; the ground-truth stamp of an estimate stamp
            ``t`` is ``t + offset_ns``.
        name: estimate name used in error messages.

    Returns:
        The association (possibly fewer poses than ``est``).

    Raises:
        DataError: fewer than two poses could be associated.
    """
    max_dt_ns = int(round(max_dt_s * NS_PER_S))
    tq = est.t_ns.astype(np.int64) + int(offset_ns)
    inside = (tq >= gt.t_ns[0]) & (tq <= gt.t_ns[-1])
    hi = np.clip(np.searchsorted(gt.t_ns, tq, side="left"), 0, len(gt.t_ns) - 1)
    exact = gt.t_ns[hi] == tq
    lo = np.clip(hi - 1, 0, None)
    close = (gt.t_ns[hi] - tq <= max_dt_ns) & (tq - gt.t_ns[lo] <= max_dt_ns)
    keep = np.flatnonzero(inside & (exact | close))
    if keep.size < 2:
        overlap = (
            f"estimate spans {est.t_ns[0] / NS_PER_S:.3f}..{est.t_ns[-1] / NS_PER_S:.3f} s, "
            f"ground truth {(gt.t_ns[0] - offset_ns) / NS_PER_S:.3f}.."
            f"{(gt.t_ns[-1] - offset_ns) / NS_PER_S:.3f} s in the estimate clock"
        )
        raise DataError(
            f"{name}: {keep.size} poses associated with ground truth within "
            f"max-dt {max_dt_s} s, need at least 2 ({overlap})"
        )
    pos, quat = interpolate_poses(gt.t_ns, gt.xyz, gt.quat_xyzw, tq[keep])
    est_kept = _subset(est, keep)
    gt_at = Trajectory(t_ns=est.t_ns[keep].copy(), xyz=pos, quat_xyzw=quat,
                       frame_id=gt.frame_id, meta=dict(gt.meta))
    return Association(est_index=keep, t_ns=est.t_ns[keep].copy(), est=est_kept, gt=gt_at,
                       offset_ns=int(offset_ns))


def _angular_speed(traj: Trajectory, t_grid_ns: np.ndarray, step_s: float) -> np.ndarray:
    """Angular speed, rad/s, between consecutive grid stamps, ``(len(t_grid_ns) - 1,)``.

    Angular speed is invariant to any frame alignment and to scale, so it can fix the
    clock offset before an alignment is known.
    """
    _, quat = interpolate_poses(traj.t_ns, traj.xyz, traj.quat_xyzw, t_grid_ns)
    rot = Rotation.from_quat(quat)
    return (rot[:-1].inv() * rot[1:]).magnitude() / step_s


def _grid(traj: Trajectory, step_ns: int) -> np.ndarray:
    return traj.t_ns[0] + step_ns * np.arange((traj.t_ns[-1] - traj.t_ns[0]) // step_ns + 1)


def estimate_time_offset(
    est: Trajectory, gt: Trajectory, *, step_s: float | None = None, min_overlap: float = 0.3
) -> int:
    """Estimate the constant clock offset (gt time = est time + offset) from motion.

    Both angular speeds are resampled on a uniform grid; the discrete shift minimising
    their mean squared difference over the overlap (FFT cross-correlation) gives a coarse
    offset, refined to sub-grid precision by a bounded scalar search on the exactly
    interpolated cost.

    Args:
        est: estimate trajectory.
        gt: ground-truth trajectory (any clock: the spans need not overlap).
        step_s: grid step, s; default: the estimate's median sample period.
        min_overlap: least overlap accepted, as a share of the shorter trajectory.

    Returns:
        The offset in int ns.

    Raises:
        DataError: the estimate does not rotate, or no shift gives enough overlap.
    """
    if step_s is None:
        step_s = max(float(np.median(np.diff(est.t_ns))) / NS_PER_S, 1e-3)
    step_ns = int(round(step_s * NS_PER_S))
    step_s = step_ns / NS_PER_S
    t_e, t_g = _grid(est, step_ns), _grid(gt, step_ns)
    if len(t_e) < 10 or len(t_g) < 10:
        raise DataError("cannot estimate the time offset: fewer than 10 grid samples")
    a = _angular_speed(est, t_e, step_s)
    b = _angular_speed(gt, t_g, step_s)
    if float(np.std(a)) < 1e-6:
        raise DataError("cannot estimate the time offset: the estimate does not rotate")
    # shift k pairs a[i] with b[i + k]; offset = gt.t0 - est.t0 + k * step
    ab = fftconvolve(b, a[::-1])  # index m -> k = m - (len(a) - 1)
    k = np.arange(-(len(a) - 1), len(b))
    ca2 = np.concatenate([[0.0], np.cumsum(a**2)])
    cb2 = np.concatenate([[0.0], np.cumsum(b**2)])
    i0 = np.maximum(0, -k)
    i1 = np.minimum(len(a), len(b) - k)
    n = i1 - i0
    ok = n >= max(8, min_overlap * min(len(a), len(b)))
    if not ok.any():
        raise DataError("cannot estimate the time offset: the trajectories never overlap enough")
    sa2 = ca2[i1] - ca2[i0]
    sb2 = cb2[i1 + k] - cb2[i0 + k]
    mse = np.where(ok, (sa2 + sb2 - 2.0 * ab) / np.maximum(n, 1), np.inf)
    k_best = int(k[int(np.argmin(mse))])
    coarse_ns = int(gt.t_ns[0] - est.t_ns[0]) + k_best * step_ns

    def cost(delta_s: float) -> float:
        tq = t_e + coarse_ns + int(round(delta_s * NS_PER_S))
        inside = (tq >= gt.t_ns[0]) & (tq <= gt.t_ns[-1])
        run = np.flatnonzero(inside)
        if run.size < 8:
            return np.inf
        w = _angular_speed(gt, tq[run], step_s)
        return float(np.mean((a[run[:-1]] - w) ** 2))

    res = minimize_scalar(cost, bounds=(-step_s, step_s), method="bounded",
                          options={"xatol": 1e-6})
    fine_s = float(res.x) if np.isfinite(res.fun) and res.fun <= cost(0.0) else 0.0
    return coarse_ns + int(round(fine_s * NS_PER_S))
