"""The end test (ours): after each scan, a feature whose first or last matched samples turn its
line gives up that part of its extent.

Why. A feature's bounding rays are set by its matches, and a sample of the next face past a
convex corner lies inside the feature's gate for a few samples (up to g σ_r from the line).
Once a ray sits past the corner, those samples are inside the extent, matched every scan
without the growth test (which only sees samples beyond the end point), and turn the line a
little each scan: on the ``laser-building`` tour 33 % of the updated track-scans held samples
of another, non-collinear face, nearly all of an adjacent one at the ends of the run, and
those track-scans were 34 % outside 2σ against 7 % for the others.

The test. The matched samples of a feature in one scan, in scan order, are brought into the
frame of the scan's last sample (the vehicle moves during a scan, eq. 2–4). For the last q
samples, q = 1 … m, the growth test's statistic (:func:`pipelines.lines.kernel.kink_statistic`,
"a line that turns at E", χ²(1) on the line) is taken with E the feature line's point on the
beam of the sample before them; the largest T over q is compared with the χ²(1) quantile at
``1 − (1 − p) / m`` (p = ``end_test_prob``; Bonferroni over the m trials). Above it, the end ray
moves back to that sample's beam (an ``erode``): the next scan's samples past it are growth,
held and tested. The start is tested the same way with the first q samples. As in the growth
test, the valid sample that ended the run (the one before it, at the start) joins the test as
its last when it failed the feature's gate by less than ``grow_test_turn_sigma`` (a turn, not
a jump to another surface): past a convex corner one to three samples of the next face pass
the gate and the one after fails it by a little, and only with it do they show the turn. It
is evidence, not a match: it is never applied, and never the sample whose ray is kept. The
samples were already applied in this scan; the test keeps them out of the following ones
(taking their information back out of the line, an update with −R, did worse on the
``laser-building`` tour: a false alarm then costs information the line needed).

The neighbour. Where the next face already has a feature, the test has a better witness: of
two runs of matched samples that follow each other in the scan (feature A, then feature B), the
last samples of A that lie nearer B's line than A's, inside B's gate, are B's — A's end ray moves
to the sample before them and B's start ray to the first of them; the first samples of B nearer
A's line likewise. Next scan both features see that stretch and the smallest innovation assigns
it. (B's start could not reach back there by itself: a start only erodes inward, and A, visible
there with its wide gate, took those samples before they could bootstrap B.)
"""

from __future__ import annotations

import math

import numpy as np

from pipelines.lines import kernel as K


def frames_to_last(dt: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``(N, 3)`` the pose (x, y, yaw) of each sample's vehicle frame in the frame of the last
    sample (the unicycle of eq. 2–4 over each ``dt``: sample k's frame is reached after
    ``dt[k]``)."""
    n = dt.shape[0]
    if n == 0:
        return np.zeros((0, 3))
    dth = w * dt
    small = np.abs(dth) < 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        dx = np.where(small, v * dt * (1.0 - dth * dth / 6.0), v * np.sin(dth) / w)
        dy = np.where(small, v * dt * 0.5 * dth, v * (1.0 - np.cos(dth)) / w)
    # pose of frame k in frame 0: the increment of k (k >= 1) in the axes of frame k - 1
    th = np.concatenate([[0.0], np.cumsum(dth[1:])])
    c0, s0 = np.cos(th[:-1]), np.sin(th[:-1])
    x = np.concatenate([[0.0], np.cumsum(c0 * dx[1:] - s0 * dy[1:])])
    y = np.concatenate([[0.0], np.cumsum(s0 * dx[1:] + c0 * dy[1:])])
    # into the last frame: R(θ_N)ᵀ (p − t_N)
    cN, sN = math.cos(th[-1]), math.sin(th[-1])
    qx, qy = x - x[-1], y - y[-1]
    return np.column_stack([cN * qx + sN * qy, -sN * qx + cN * qy, th - th[-1]])


def kinked_tail(rho: float, phi: float, P: np.ndarray, ox: np.ndarray, oy: np.ndarray,
                alpha: np.ndarray, r: np.ndarray, R: np.ndarray, m: int,
                t2_max: float) -> int:
    """How many of the last samples turn the line (0: none): the tail of 2 … m samples, the
    one before it kept, whose turn statistic is largest (:func:`pipelines.lines.kernel.best_turn`)
    if it exceeds ``t2_max``. Samples in scan order, in the line's frame: beam origins
    ``ox, oy``, directions ``alpha``, ranges ``r``, variances ``R``."""
    n = r.shape[0]
    q_max = min(m, n - 1)
    if q_max < 2:
        return 0
    t2, c = K.best_turn(rho, phi, P, np.ascontiguousarray(ox), np.ascontiguousarray(oy),
                        np.ascontiguousarray(alpha), np.ascontiguousarray(r),
                        np.ascontiguousarray(R), n, n - q_max, n - 1, _NO_POINT, np.zeros(2),
                        np.zeros(2))
    return n - c if t2 > t2_max else 0


_NO_POINT = np.full(2, np.nan)  # best_turn's end point: none (every tail keeps a sample)


def likelier_tail(nis_own: np.ndarray, nis_other: np.ndarray, other_ok: np.ndarray,
                  t2_min: float) -> int:
    """How many of the last samples (scan order) are the other feature's: the q whose log
    likelihood ratio ``Σ_{last q} (NIS_own − NIS_other)`` (each inside the other's gate,
    ``other_ok``) is largest, if it exceeds ``t2_min``; else 0."""
    n = nis_own.shape[0]
    bad = np.flatnonzero(~other_ok)
    span = n if bad.size == 0 else n - 1 - int(bad[-1])
    if span == 0:
        return 0
    llr = np.cumsum((nis_own - nis_other)[::-1][:span])
    q = int(np.argmax(llr))
    return q + 1 if llr[q] > t2_min else 0
