"""The TF frame tree of a log: static (``/tf_static``) and dynamic (``/tf``) transforms, looked up
at a time.

Conventions:
- ``T_target_source`` ``(4, 4)`` maps points in ``source`` coordinates to ``target`` coordinates:
  ``x_target = T_target_source @ x_source``.
- A ``TFMessage`` transform (``header.frame_id`` = parent, ``child_frame_id`` = child) is the pose
  of the child in the parent, ``T_parent_child``. A child has one parent, so the frames form a
  forest; a lookup composes both frames' chains up to their nearest common ancestor and evaluates
  only those edges. The order in which edges arrive does not matter.
- A static edge is timeless; republishing it replaces it (latest wins). A dynamic edge is a time
  series sorted by stamp (int ns). At time ``t`` it gives its sample stamped ``t``; between the
  samples ``(t0, R0, p0)``, ``(t1, R1, p1)`` around ``t``, with ``s = (t - t0) / (t1 - t0)``,
  ``p = p0 + s (p1 - p0)`` and ``R = R0 exp(s log(R0ᵀ R1))`` (SLERP: geodesic, shortest path;
  working on rotation matrices, ``q`` and ``-q`` are the same rotation). Outside its
  ``[first, last]`` stamps an edge has no value (no extrapolation, as tf2). ``t = None`` means each
  edge's newest sample (tf2's "time 0 = latest").
- A dynamic edge keeps ``cache_s`` seconds of history before its newest stamp, plus the one sample
  just before that window so all of it interpolates; older samples are dropped, so memory is
  bounded in log length. A repeated stamp keeps the first sample; a late stamp still inside the
  window is inserted in order, one before it is dropped.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass, field

import numpy as np

from formats import records as r
from formats.errors import DataError
from pipelines import lie

STATIC_UNTIL_NS = 2**63 - 1
""":meth:`FrameTree.available_until` of a chain of static edges only (int64 max)."""

_QUAT_NORM_TOL = 1e-3  # |‖q‖ - 1| up to this is rounding (e.g. 4-decimal quaternions): normalised


@dataclass
class _Series:
    """One dynamic edge ``T_parent_child(t)``: ascending stamps, rotations, translations."""

    parent: str
    t: list[int] = field(default_factory=list)
    R: list[np.ndarray] = field(default_factory=list)
    p: list[np.ndarray] = field(default_factory=list)

    def insert(self, t_ns: int, R: np.ndarray, p: np.ndarray, cache_ns: int) -> bool:
        """Store a sample (``False``: repeated stamp, or older than the window), then prune."""
        if self.t and t_ns < self.t[-1] - cache_ns:
            return False
        i = bisect_left(self.t, t_ns)
        if i < len(self.t) and self.t[i] == t_ns:
            return False
        self.t.insert(i, t_ns)
        self.R.insert(i, R)
        self.p.insert(i, p)
        k = bisect_right(self.t, self.t[-1] - cache_ns) - 1  # keep the last sample <= cutoff
        if k > 0:
            del self.t[:k], self.R[:k], self.p[:k]
        return True

    def at(self, t_ns: int | None) -> np.ndarray | None:
        """``T_parent_child`` at ``t_ns`` (``None``: newest sample); ``None`` outside the stamps."""
        if t_ns is None:
            return lie.pose(self.R[-1], self.p[-1])
        i = bisect_left(self.t, t_ns)
        if i < len(self.t) and self.t[i] == t_ns:
            return lie.pose(self.R[i], self.p[i])
        if i == 0 or i == len(self.t):
            return None
        s = (t_ns - self.t[i - 1]) / (self.t[i] - self.t[i - 1])  # exact int differences
        R0, p0 = self.R[i - 1], self.p[i - 1]
        R = R0 @ lie.so3_exp(s * lie.so3_log(R0.T @ self.R[i]))
        return lie.pose(R, p0 + s * (self.p[i] - p0))


def frame_name(frame: str) -> str:
    """A frame id as tf2 reads it: without leading ``/`` (ROS 1 logs often write ``/base_link``,
    ``/openni_depth_optical_frame``; tf2 dropped the prefix, and so do the lookups here)."""
    return frame.lstrip("/")


def same_frame(a: str, b: str) -> bool:
    """Whether two frame ids name one frame (:func:`frame_name`: ``/base_link`` is ``base_link``)."""
    return frame_name(a) == frame_name(b)


def _checked(tf: r.Transform) -> tuple[str, str, np.ndarray, np.ndarray]:
    """``(parent, child, R, p)`` of a transform, or :class:`DataError` naming the bad value."""
    parent, child = frame_name(tf.header.frame_id), frame_name(tf.child_frame_id)
    name = f"transform {parent!r} -> {child!r}"
    if not child or not parent:
        raise DataError(f"{name}: empty {'child' if not child else 'parent'} frame id")
    if child == parent:
        raise DataError(f"{name}: frame {child!r} is its own parent")
    p = np.array(tf.translation, dtype=np.float64)
    q = np.array(tf.quat_xyzw, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise DataError(f"{name}: translation must be 3 finite numbers, got {p.tolist()}")
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise DataError(f"{name}: quaternion must be 4 finite numbers, got {q.tolist()}")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > _QUAT_NORM_TOL:
        raise DataError(f"{name}: quaternion norm {norm:.6g} is not 1 (±{_QUAT_NORM_TOL:g}): "
                        f"{q.tolist()}")
    return parent, child, lie.quat_to_matrix(q), p


UPWARD_OPTICAL_Z = math.cos(math.radians(30.0))  # a camera frame's z this close to up


def optical_frame_mismatch(T_body_camera: np.ndarray, camera_frame: str, body_frame: str) -> str | None:
    """Why a camera's images seem stamped in the camera's body frame (REP 103: x forward, z up)
    rather than its optical frame (z forward, x right, y down), or ``None``: TF puts the frame's
    z axis within 30° of ``body_frame``'s up and its name does not say ``optical``. Depth and
    pixels are given along an optical frame's z, so the camera would look at the ceiling."""
    if T_body_camera[2, 2] <= UPWARD_OPTICAL_Z or "optical" in camera_frame.lower():
        return None
    return (f"the images' frame {camera_frame} has its z axis up in {body_frame} (TF), but images "
            "and depth look along z (an optical frame, REP 103): they are probably stamped in the "
            "camera's body frame; stamp them in its optical frame")


class FrameTree:
    """Static (/tf_static) and dynamic (/tf) transforms of a log; ``T_target_source`` lookups.

    Args:
        cache_s: seconds of history each dynamic edge keeps before its newest stamp.
    """

    def __init__(self, *, cache_s: float = 30.0) -> None:
        if not (math.isfinite(cache_s) and cache_s > 0.0):
            raise ValueError(f"cache_s must be a positive number of seconds, got {cache_s!r}")
        self.cache_s = float(cache_s)
        self._cache_ns = round(cache_s * 1e9)
        self._static: dict[str, tuple[str, np.ndarray]] = {}  # child -> (parent, T_parent_child)
        self._dynamic: dict[str, _Series] = {}  # child -> its series

    def add(self, tf: r.TFMessage, *, static: bool = True) -> int:
        """Take every transform of a message; returns how many were stored.

        Repeated stamps and stamps older than a dynamic edge's window are not stored (not
        counted). Raises :class:`DataError` (naming the child frame and the bad value) for a
        non-finite translation or quaternion, a quaternion whose norm is not within 1e-3 of 1
        (closer ones are normalised), an empty frame id, a frame that is its own parent, a
        dynamic transform that re-parents a child, a child that is both static and dynamic, or a
        loop. A message with a bad transform changes nothing.
        """
        checked = [_checked(t) for t in tf.transforms]
        parents = {c: v[0] for c, v in self._static.items()}
        parents.update((c, s.parent) for c, s in self._dynamic.items())
        for parent, child, _, _ in checked:
            other = self._dynamic if static else self._static
            if child in other:
                raise DataError(f"frame {child!r} is the child of both a static and a dynamic "
                                f"transform (parents {parents[child]!r} and {parent!r})")
            if not static and parents.get(child, parent) != parent:
                raise DataError(f"dynamic transform re-parents frame {child!r}: parent "
                                f"{parents[child]!r}, then {parent!r}")
            parents[child] = parent
        for _, child, _, _ in checked:
            up, f = [child], parents.get(child)
            while f is not None:
                if f in up:
                    loop = " -> ".join(repr(x) for x in up[up.index(f):] + [f])
                    raise DataError(f"transforms form a loop (child -> parent): {loop}")
                up.append(f)
                f = parents.get(f)
        stored = 0
        for (parent, child, R, p), t in zip(checked, tf.transforms):
            if static:
                self._static[child] = (parent, lie.pose(R, p))
                stored += 1
            else:
                series = self._dynamic.setdefault(child, _Series(parent))
                stored += series.insert(int(t.header.stamp_ns), R, p, self._cache_ns)
        return stored

    def lookup(self, target: str, source: str, t_ns: int | None = None) -> np.ndarray | None:
        """``(4, 4)`` ``T_target_source`` at ``t_ns``, or ``None``.

        ``None`` when the frames are not connected, or ``t_ns`` lies outside the buffered stamps
        of a dynamic edge of the chain. ``t_ns = None``: static edges as they are, dynamic edges
        at their newest sample. A frame looked up against itself is the identity, known or not.
        Frame ids are compared without a leading ``/`` (:func:`frame_name`).
        """
        chains = self._chains(frame_name(target), frame_name(source))
        if chains is None:
            return None
        t = None if t_ns is None else int(t_ns)
        T_common_target, T_common_source = (self._up(c, t) for c in chains)
        if T_common_target is None or T_common_source is None:
            return None
        return lie.pose_inv(T_common_target) @ T_common_source

    def available_until(self, target: str, source: str) -> int | None:
        """Latest ``t`` for which ``lookup(target, source, t)`` can succeed.

        The oldest of the newest stamps of the chain's dynamic edges; :data:`STATIC_UNTIL_NS`
        for a chain of static edges only; ``None`` when the frames are not connected.
        """
        chains = self._chains(frame_name(target), frame_name(source))
        if chains is None:
            return None
        newest = [self._dynamic[c].t[-1] for c in chains[0] + chains[1] if c in self._dynamic]
        return min(newest, default=STATIC_UNTIL_NS)

    def frames(self) -> set[str]:
        """Every frame named by a transform (as parent or child)."""
        parents = {v[0] for v in self._static.values()} | {s.parent for s in self._dynamic.values()}
        return parents | set(self._static) | set(self._dynamic)

    def stamps(self, child: str) -> np.ndarray:
        """Buffered stamps (int64 ns, ascending) of ``child``'s dynamic edge; empty if none."""
        series = self._dynamic.get(frame_name(child))
        return np.array(series.t if series else [], dtype=np.int64)

    def describe(self, target: str, source: str, t_ns: int | None = None) -> str:
        """One line for an error message: why ``target <- source`` (at ``t_ns``) fails to look up.

        Names unknown frames (with the known ones), disconnected trees (with their roots), or the
        dynamic edge whose ``[first, last]`` stamps do not hold ``t_ns``.
        """
        head = f"cannot look up {target!r} <- {source!r}"
        target, source = frame_name(target), frame_name(source)
        known = self.frames()
        unknown = [f for f in dict.fromkeys((target, source)) if f not in known]
        if unknown and target != source:
            names = sorted(known)
            listing = ", ".join(names[:20]) + (", ..." if len(names) > 20 else "")
            return (f"{head}: unknown frame {' and '.join(map(repr, unknown))} "
                    f"(known frames: {listing or 'none'})")
        chains = self._chains(target, source)
        if chains is None:
            return (f"{head}: the frames are in disconnected trees (roots "
                    f"{self._path(target)[-1]!r} and {self._path(source)[-1]!r})")
        for c in chains[0] + chains[1]:
            s = self._dynamic.get(c)
            if t_ns is not None and s is not None and not s.t[0] <= t_ns <= s.t[-1]:
                off = (t_ns - (s.t[0] if t_ns < s.t[0] else s.t[-1])) / 1e9
                return (f"{head}: time {t_ns} ns is {abs(off):.3f} s "
                        f"{'before' if off < 0 else 'after'} the stamps [{s.t[0]}, {s.t[-1]}] ns "
                        f"of the dynamic transform {s.parent!r} -> {c!r}")
        at = "" if t_ns is None else f" at {t_ns} ns"
        return f"{target!r} <- {source!r} can be looked up{at}"

    @property
    def empty(self) -> bool:
        """No transform was stored yet."""
        return not self._static and not self._dynamic

    def _path(self, frame: str) -> list[str]:
        """``frame``, its parent, grandparent, ... up to its root (:meth:`add` refuses loops)."""
        path = [frame]
        while True:
            if path[-1] in self._static:
                path.append(self._static[path[-1]][0])
            elif path[-1] in self._dynamic:
                path.append(self._dynamic[path[-1]].parent)
            else:
                return path

    def _chains(self, target: str, source: str) -> tuple[list[str], list[str]] | None:
        """Children of the edges from the common ancestor down to ``target`` and to ``source``."""
        up_t, up_s = self._path(target), self._path(source)
        on_t = set(up_t)
        common = next((f for f in up_s if f in on_t), None)
        if common is None:
            return None
        return up_t[:up_t.index(common)], up_s[:up_s.index(common)]

    def _up(self, children: list[str], t_ns: int | None) -> np.ndarray | None:
        """``T_ancestor_first`` along ``children`` (lowest first); ``None`` off an edge's stamps."""
        T = np.eye(4)
        for c in children:
            edge = self._static[c][1] if c in self._static else self._dynamic[c].at(t_ns)
            if edge is None:
                return None
            T = edge @ T
        return T
