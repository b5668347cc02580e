"""Score extracted or tracked line segments against the true world of a simulated log.

The truth is a ``<log stem>.segments.json`` (world-frame segments, :func:`load_true_segments`).
Per scan the caller gives the ground-truth pose of ``base_link`` in the world, the segments
found in ``base_link`` (``(rho, phi)``, covariance, end points, optionally a tracker's feature
id) and the scan's beams (:class:`ScanDetections`). Lines follow :mod:`pipelines.lines`:
points ``p`` with ``p . (cos phi, sin phi) = rho``, ``rho >= 0``, ``phi`` in (-pi, pi].

Per scan:

- visibility: the beams are ray cast against the true segments; a segment is *visible* if at
  least ``min_beams`` beams hit it first (within the maximum range) and the part they hit, its
  *visible extent*, is at least ``min_visible_length_m`` long;
- association: each detection goes to the true segment whose line, taken to ``base_link``
  with the exact pose, is within ``rho_gate_m`` and ``phi_gate_rad`` of it and whose extent
  overlaps the detection's by at least ``min_overlap_m`` (the largest overlap wins);
- errors: ``(drho, dphi)`` of the detection minus the true line in ``base_link`` (so a
  heading error does not grow with the distance to the world origin), its NEES
  ``e^T C^-1 e`` and whether it lies within 2 sigma; the end-point error of a visible, tracked
  segment compares the outermost detected end points with the visible extent's.

A segment is *tracked* in a scan where it is visible and has a detection. Its *fragments* in
that scan are the distinct feature ids on it (the detections, without ids).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formats.errors import FileFormatError, PipelineError
from pipelines.common.checks import check_fields, integer, number
from pipelines.lines.baseline import line_difference
from pipelines.lines.raycast import cast_rays

CHI2_2DOF_2SIGMA = 6.180  # P(chi2_2 <= x) = 0.9545, the probability of 2 sigma in 1-D


@dataclass(frozen=True)
class TrueSegments:
    """Named true segments ``(S, 2, 2)`` [segment, start/end, xy] in the world frame, m."""

    names: tuple[str, ...]
    segments: np.ndarray

    def __post_init__(self) -> None:
        seg = np.asarray(self.segments, dtype=float)
        if seg.ndim != 3 or seg.shape[1:] != (2, 2) or seg.shape[0] != len(self.names):
            raise PipelineError(f"true segments: expected ({len(self.names)}, 2, 2), got {seg.shape}")
        object.__setattr__(self, "segments", seg)


def load_true_segments(path: str | Path) -> TrueSegments:
    """Read a ``.segments.json`` side file (``{"frame_id": "world", "segments": [{"name",
    "start_m", "end_m"}, ...]}``).

    Raises:
        FileFormatError: not JSON, not in the world frame, or a segment without a name or two
            finite 2-D end points, or of zero length.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise FileFormatError(p, f"cannot read segments: {err}") from err
    if not isinstance(data, dict) or not isinstance(data.get("segments"), list):
        raise FileFormatError(p, "expected an object with a 'segments' list")
    if data.get("frame_id", "world") != "world":
        raise FileFormatError(p, f"segments must be in frame 'world', got {data['frame_id']!r}")
    names, segs = [], []
    for i, item in enumerate(data["segments"]):
        try:
            name = item["name"]
            seg = np.array([item["start_m"], item["end_m"]], dtype=float)
        except (TypeError, KeyError, ValueError) as err:
            raise FileFormatError(p, f"segment #{i}: expected name, start_m, end_m") from err
        if not isinstance(name, str) or seg.shape != (2, 2) or not np.all(np.isfinite(seg)) \
                or np.array_equal(seg[0], seg[1]):
            raise FileFormatError(p, f"segment #{i}: expected a name and two distinct finite "
                                     "2-D end points")
        names.append(name)
        segs.append(seg)
    return TrueSegments(tuple(names), np.array(segs, dtype=float).reshape(-1, 2, 2))


# --- frames ----------------------------------------------------------------------------------

def _wrap(a: np.ndarray) -> np.ndarray:
    out = np.mod(a + math.pi, 2 * math.pi) - math.pi
    return np.where(out <= -math.pi, out + 2 * math.pi, out)


def _pose(pose_xyyaw: np.ndarray) -> tuple[float, float, float]:
    x, y, yaw = (float(v) for v in np.asarray(pose_xyyaw, dtype=float).reshape(3))
    return x, y, yaw


def _normalised(rho: np.ndarray, phi: np.ndarray, drho_dphi: np.ndarray, cov: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A moved line brought to rho >= 0, phi in (-pi, pi], and its covariance through
    ``J = [[s, s drho/dphi], [0, 1]]`` (``s = -1`` where rho flips to (-rho, phi + pi))."""
    s = np.where(rho < 0.0, -1.0, 1.0)
    rho_n, phi_n = rho * s, _wrap(phi + np.where(s < 0, math.pi, 0.0))
    if cov is None:
        return rho_n, phi_n, None
    J = np.zeros(rho.shape + (2, 2))
    J[..., 0, 0] = s
    J[..., 0, 1] = s * drho_dphi
    J[..., 1, 1] = 1.0
    return rho_n, phi_n, J @ np.asarray(cov, dtype=float) @ np.swapaxes(J, -1, -2)


def line_to_world(rho: np.ndarray, phi: np.ndarray, cov: np.ndarray | None,
                  pose_xyyaw: np.ndarray, pose_cov: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A ``base_link`` line in the world, ``base_link`` at ``pose_xyyaw``.

    ``phi_w = phi + yaw``, ``rho_w = rho + (cos phi_w, sin phi_w) . (x, y)`` (then normalised
    to ``rho_w >= 0``); ``cov_w = J cov J^T``, ``J = d(rho_w, phi_w) / d(rho, phi)`` =
    ``[[1, d], [0, 1]]`` with ``d = (-sin phi_w, cos phi_w) . (x, y)``; with ``pose_cov`` (the
    pose's (x, y, yaw) covariance, e.g. a dead-reckoned one) also ``+ J_p pose_cov J_p^T``,
    ``J_p = d(rho_w, phi_w) / d(x, y, yaw) = [[cos phi_w, sin phi_w, d], [0, 0, 1]]`` (the line
    measured from the vehicle and the vehicle's pose are independent); without it the pose is
    taken as exact.

    Args:
        rho, phi: ``(M,)`` (or scalars) in ``base_link``.
        cov: ``(M, 2, 2)`` or ``None``.
        pose_xyyaw: ``(x, y, yaw)`` of ``base_link`` in the world.
        pose_cov: ``(3, 3)`` or ``None``.
    """
    x, y, yaw = _pose(pose_xyyaw)
    phi_w = np.asarray(phi, dtype=float) + yaw
    c, s = np.cos(phi_w), np.sin(phi_w)
    rho_w = np.asarray(rho, dtype=float) + c * x + s * y
    d = -s * x + c * y
    rho_n, phi_n, cov_w = _normalised(rho_w, phi_w, d, cov)
    if pose_cov is not None and cov_w is not None:
        sg = np.where(rho_w < 0.0, -1.0, 1.0)
        Jp = np.zeros(rho_w.shape + (2, 3))
        Jp[..., 0, 0], Jp[..., 0, 1], Jp[..., 0, 2] = sg * c, sg * s, sg * d
        Jp[..., 1, 2] = 1.0
        cov_w = cov_w + Jp @ np.asarray(pose_cov, dtype=float) @ np.swapaxes(Jp, -1, -2)
    return rho_n, phi_n, cov_w


def line_to_base(rho_w: np.ndarray, phi_w: np.ndarray, cov_w: np.ndarray | None,
                 pose_xyyaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Inverse of :func:`line_to_world`: a world line in ``base_link``,
    ``rho = rho_w - (cos phi_w, sin phi_w) . (x, y)``, ``phi = phi_w - yaw``."""
    x, y, yaw = _pose(pose_xyyaw)
    phi_w = np.asarray(phi_w, dtype=float)
    c, s = np.cos(phi_w), np.sin(phi_w)
    return _normalised(np.asarray(rho_w, dtype=float) - c * x - s * y, phi_w - yaw,
                       s * x - c * y, cov_w)


def points_to_world(points_xy: np.ndarray, pose_xyyaw: np.ndarray) -> np.ndarray:
    """``base_link`` points ``(..., 2)`` in the world."""
    x, y, yaw = _pose(pose_xyyaw)
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(points_xy, dtype=float)
    return np.stack([x + c * p[..., 0] - s * p[..., 1], y + s * p[..., 0] + c * p[..., 1]], axis=-1)


def segment_lines(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rho, phi)`` ``(S,)`` of the lines through segments ``(S, 2, 2)``, in their frame."""
    seg = np.asarray(segments, dtype=float)
    e = seg[:, 1] - seg[:, 0]
    n = np.column_stack([-e[:, 1], e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
    rho = np.einsum("ij,ij->i", n, seg[:, 0])
    n = np.where(rho[:, None] < 0, -n, n)
    return np.abs(rho), _wrap(np.arctan2(n[:, 1], n[:, 0]))


# --- inputs and outputs ----------------------------------------------------------------------

@dataclass(frozen=True)
class ScoringConfig:
    """Thresholds of visibility and association (see the module docstring).

    Attributes:
        min_beams: k, fewest beams hitting a segment first for it to be visible (5).
        min_visible_length_m: shortest visible extent of a visible segment (0.3 m).
        rho_gate_m, phi_gate_rad: largest ``|drho|`` (0.15 m) and ``|dphi|`` (5 deg) of an
            associated detection.
        min_overlap_m: least overlap of a detection's extent with the true segment (0.05 m).
    """

    min_beams: int = 5
    min_visible_length_m: float = 0.3
    rho_gate_m: float = 0.15
    phi_gate_rad: float = math.radians(5.0)
    min_overlap_m: float = 0.05

    def __post_init__(self) -> None:
        check_fields(self, {
            "min_beams": integer(ge=1), "min_visible_length_m": number(ge=0.0),
            "rho_gate_m": number(gt=0.0), "phi_gate_rad": number(gt=0.0, le=math.pi),
            "min_overlap_m": number(ge=0.0),
        })


def _array(name: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise PipelineError(f"scoring: {name}: expected shape {shape}, got {arr.shape}")
    return arr


@dataclass(frozen=True)
class ScanDetections:
    """One scan to score.

    Attributes:
        pose_xyyaw: ``(3,)`` true pose of ``base_link`` in the world at the scan.
        rho, phi: ``(M,)`` detected lines in ``base_link``.
        cov: ``(M, 2, 2)`` their covariances.
        endpoints: ``(M, 2, 2)`` their end points in ``base_link``.
        beam_angles: ``(N,)`` beam directions in ``base_link``, rad.
        beam_origin_xy: ``(2,)`` or ``(N, 2)`` beam origins in ``base_link`` (the sensor).
        max_range_m: beams reach this far.
        feature_id: ``(M,)`` tracker feature ids, or ``None`` (each detection its own).
    """

    pose_xyyaw: np.ndarray
    rho: np.ndarray
    phi: np.ndarray
    cov: np.ndarray
    endpoints: np.ndarray
    beam_angles: np.ndarray
    beam_origin_xy: np.ndarray
    max_range_m: float
    feature_id: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = np.asarray(self.rho).reshape(-1).shape[0]
        set_ = object.__setattr__
        set_(self, "pose_xyyaw", _array("pose_xyyaw", self.pose_xyyaw, (3,)))
        set_(self, "rho", _array("rho", np.asarray(self.rho, dtype=float).reshape(-1), (m,)))
        set_(self, "phi", _array("phi", np.asarray(self.phi, dtype=float).reshape(-1), (m,)))
        for name in ("cov", "endpoints"):  # (2, 2) for one detection, (0, 2, 2) for none
            arr = np.asarray(getattr(self, name), dtype=float)
            set_(self, name, _array(name, arr.reshape(-1, 2, 2) if arr.size == 4 * m else arr,
                                    (m, 2, 2)))
        ang = _array("beam_angles", self.beam_angles, (None,))
        set_(self, "beam_angles", ang)
        org = np.asarray(self.beam_origin_xy, dtype=float)
        org = np.broadcast_to(org, (ang.shape[0], 2)) if org.shape == (2,) else org
        set_(self, "beam_origin_xy", _array("beam_origin_xy", org, (ang.shape[0], 2)))
        if self.feature_id is not None:
            ids = np.asarray(self.feature_id).reshape(-1)
            if ids.shape != (m,):
                raise PipelineError(f"scoring: feature_id: expected ({m},), got {ids.shape}")
            set_(self, "feature_id", ids.astype(np.int64))
        finite = [self.pose_xyyaw, self.rho, self.phi, self.cov, self.endpoints, ang,
                  self.beam_origin_xy]
        if not all(np.all(np.isfinite(a)) for a in finite) or not self.max_range_m > 0:
            raise PipelineError("scoring: a scan holds a non-finite value or max_range_m <= 0")


@dataclass(frozen=True)
class Visibility:
    """Which true segments one scan sees.

    Attributes:
        n_beams: ``(S,)`` beams that hit each segment first.
        visible: ``(S,)`` per the thresholds.
        extent: ``(S, 2, 2)`` world end points of the hit part, ordered along the segment
            (NaN where no beam hits).
    """

    n_beams: np.ndarray
    visible: np.ndarray
    extent: np.ndarray


def visible_extents(truth: TrueSegments, scan: ScanDetections,
                    config: ScoringConfig | None = None) -> Visibility:
    """Ray cast ``scan``'s beams (from its true pose) against the true segments."""
    cfg = config or ScoringConfig()
    _, _, yaw = _pose(scan.pose_xyyaw)
    origin = points_to_world(scan.beam_origin_xy, scan.pose_xyyaw)
    rng, seg = cast_rays(origin, scan.beam_angles + yaw, truth.segments)
    hit = (seg >= 0) & (rng <= scan.max_range_m)
    n_seg = truth.segments.shape[0]
    n_beams = np.bincount(seg[hit], minlength=n_seg)
    a = truth.segments[:, 0]
    e = truth.segments[:, 1] - a
    d = np.column_stack([np.cos(scan.beam_angles[hit] + yaw), np.sin(scan.beam_angles[hit] + yaw)])
    pts = origin[hit] + rng[hit, None] * d
    k = seg[hit]
    u = np.einsum("ij,ij->i", pts - a[k], e[k]) / np.einsum("ij,ij->i", e[k], e[k])
    lo = np.full(n_seg, np.inf)
    hi = np.full(n_seg, -np.inf)
    np.minimum.at(lo, k, u)
    np.maximum.at(hi, k, u)
    seen = n_beams > 0
    lo, hi = np.where(seen, np.clip(lo, 0, 1), np.nan), np.where(seen, np.clip(hi, 0, 1), np.nan)
    extent = np.stack([a + lo[:, None] * e, a + hi[:, None] * e], axis=1)
    length = np.where(seen, (hi - lo) * np.linalg.norm(e, axis=1), 0.0)
    visible = (n_beams >= cfg.min_beams) & (length >= cfg.min_visible_length_m)
    return Visibility(n_beams, visible, extent)


@dataclass(frozen=True)
class ScanScore:
    """One scan's visibility and association.

    Attributes:
        visibility: :class:`Visibility` of the true segments.
        segment: ``(M,)`` true segment of each detection (-1: unassociated).
        rho_error, phi_error: ``(M,)`` detection minus truth in ``base_link`` (NaN if none).
        nees: ``(M,)`` ``e^T C^-1 e`` (inf for a singular covariance, NaN if unassociated).
        endpoint_error: ``(S,)`` mean distance of the two outermost detected end points from
            the visible extent's, for the visible tracked segments (NaN elsewhere).
        endpoint_error_max: ``(S,)`` the larger of the two.
    """

    visibility: Visibility
    segment: np.ndarray
    rho_error: np.ndarray
    phi_error: np.ndarray
    nees: np.ndarray
    endpoint_error: np.ndarray
    endpoint_error_max: np.ndarray


def _nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    out = np.full(err.shape[0], np.inf)
    det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] * cov[:, 1, 0]
    ok = (det > 0) & (cov[:, 0, 0] > 0)
    if ok.any():
        inv = np.linalg.inv(cov[ok])
        out[ok] = np.einsum("mi,mij,mj->m", err[ok], inv, err[ok])
    return out


def score_scan(truth: TrueSegments, scan: ScanDetections,
               config: ScoringConfig | None = None) -> ScanScore:
    """Visibility, association and errors of one scan (module docstring)."""
    cfg = config or ScoringConfig()
    vis = visible_extents(truth, scan, cfg)
    m, n_seg = scan.rho.shape[0], truth.segments.shape[0]
    rho_t, phi_t = segment_lines(truth.segments)
    rho_tb, phi_tb, _ = line_to_base(rho_t, phi_t, None, scan.pose_xyyaw)
    segment = np.full(m, -1, dtype=np.int64)
    rho_err = np.full(m, np.nan)
    phi_err = np.full(m, np.nan)
    ends_w = points_to_world(scan.endpoints, scan.pose_xyyaw)  # (M, 2, 2)
    a = truth.segments[:, 0]
    e = truth.segments[:, 1] - a
    length = np.linalg.norm(e, axis=1)
    along = e / length[:, None]
    if m and n_seg:
        drho, dphi = line_difference(scan.rho[:, None], scan.phi[:, None], rho_tb[None],
                                     phi_tb[None])  # (M, S)
        t = np.einsum("mkj,sj->mks", ends_w, along) - np.einsum("sj,sj->s", a, along)[None, None]
        overlap = np.minimum(t.max(axis=1), length[None]) - np.maximum(t.min(axis=1), 0.0)
        ok = (np.abs(drho) <= cfg.rho_gate_m) & (np.abs(dphi) <= cfg.phi_gate_rad) & \
            (overlap >= cfg.min_overlap_m) & (overlap > 0)
        # largest overlap; ties to the smaller normalised line error
        key = np.where(ok, overlap - 1e-9 * (np.abs(drho) / cfg.rho_gate_m
                                             + np.abs(dphi) / cfg.phi_gate_rad), -np.inf)
        best = np.argmax(key, axis=1)
        has = ok[np.arange(m), best]
        segment = np.where(has, best, -1)
        rho_err = np.where(has, drho[np.arange(m), best], np.nan)
        phi_err = np.where(has, dphi[np.arange(m), best], np.nan)
    nees = np.full(m, np.nan)
    assoc = segment >= 0
    if assoc.any():
        nees[assoc] = _nees(np.column_stack([rho_err[assoc], phi_err[assoc]]), scan.cov[assoc])
    ep = np.full(n_seg, np.nan)
    ep_max = np.full(n_seg, np.nan)
    for s in np.unique(segment[assoc]):
        if not vis.visible[s]:
            continue
        pts = ends_w[segment == s].reshape(-1, 2)
        t = (pts - a[s]) @ along[s]
        d = np.array([np.linalg.norm(pts[np.argmin(t)] - vis.extent[s, 0]),
                      np.linalg.norm(pts[np.argmax(t)] - vis.extent[s, 1])])
        ep[s], ep_max[s] = d.mean(), d.max()
    return ScanScore(vis, segment, rho_err, phi_err, nees, ep, ep_max)


@dataclass(frozen=True)
class DetectionScores:
    """Every scored detection of a run, columnar (``D`` detections).

    Attributes:
        scan: ``(D,)`` scan number (order of :meth:`SegmentScorer.add_scan`).
        index: ``(D,)`` detection number within its scan.
        feature_id: ``(D,)`` tracker id (-1 without ids).
        segment: ``(D,)`` associated true segment (-1: none).
        visible: ``(D,)`` that segment was visible in that scan.
        rho_error, phi_error, nees: as in :class:`ScanScore`.
        sigma_rho, sigma_phi: ``(D,)`` square roots of the covariance's diagonal.
    """

    scan: np.ndarray
    index: np.ndarray
    feature_id: np.ndarray
    segment: np.ndarray
    visible: np.ndarray
    rho_error: np.ndarray
    phi_error: np.ndarray
    nees: np.ndarray
    sigma_rho: np.ndarray
    sigma_phi: np.ndarray

    @property
    def within_2sigma(self) -> np.ndarray:
        """``(D,)`` NEES within the 2-D region of 95.45 % (chi2_2 <= 6.18)."""
        return np.asarray(self.nees <= CHI2_2DOF_2SIGMA)

    @property
    def rho_within_2sigma(self) -> np.ndarray:
        return np.asarray(np.abs(self.rho_error) <= 2.0 * self.sigma_rho)

    @property
    def phi_within_2sigma(self) -> np.ndarray:
        return np.asarray(np.abs(self.phi_error) <= 2.0 * self.sigma_phi)


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if x.size else math.nan


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if x.size else math.nan


@dataclass(frozen=True)
class SegmentScore:
    """How one true segment was seen and found over a run.

    Attributes:
        name: its name in the segments file.
        visible_scans: scans in which it was visible.
        tracked_scans: of those, scans with an associated detection.
        fraction_tracked: tracked / visible (NaN if never visible).
        n_detections: associated detections (any scan, visible or not).
        rho_error_mean_m, rho_error_max_m: mean and largest ``|drho|`` of those.
        phi_error_mean_rad, phi_error_max_rad: mean and largest ``|dphi|``.
        endpoint_error_mean_m, endpoint_error_max_m: over the tracked scans.
        fragments_mean, fragments_max: distinct ids (detections) on it per tracked scan.
        distinct_ids: feature ids ever associated to it (``None`` without ids).
        nees_mean: mean NEES of its detections (2 for a consistent 2-D estimate).
        within_2sigma, rho_within_2sigma, phi_within_2sigma: fractions of its detections.
    """

    name: str
    visible_scans: int
    tracked_scans: int
    fraction_tracked: float
    n_detections: int
    rho_error_mean_m: float
    rho_error_max_m: float
    phi_error_mean_rad: float
    phi_error_max_rad: float
    endpoint_error_mean_m: float
    endpoint_error_max_m: float
    fragments_mean: float
    fragments_max: int
    distinct_ids: int | None
    nees_mean: float
    within_2sigma: float
    rho_within_2sigma: float
    phi_within_2sigma: float

    def to_row(self) -> dict[str, Any]:
        """The fields as a flat dict (column name -> value), for tables and JSON."""
        return {f: getattr(self, f) for f in self.__dataclass_fields__}


@dataclass(frozen=True)
class ScoreReport:
    """A run's scores: one :class:`SegmentScore` per true segment and every detection."""

    segments: tuple[SegmentScore, ...]
    detections: DetectionScores
    n_scans: int

    def to_rows(self, *, seen_only: bool = True) -> list[dict[str, Any]]:
        """One row per true segment (only the ever-visible or detected ones by default)."""
        return [s.to_row() for s in self.segments
                if not seen_only or s.visible_scans or s.n_detections]

    def segment(self, name: str) -> SegmentScore:
        for s in self.segments:
            if s.name == name:
                return s
        raise KeyError(f"no true segment {name!r}")

    def summary(self) -> dict[str, Any]:
        """Totals: detections, association, coverage, errors and consistency."""
        det = self.detections
        a = det.segment >= 0
        vis = sum(s.visible_scans for s in self.segments)
        trk = sum(s.tracked_scans for s in self.segments)
        frags = [s.fragments_mean * s.tracked_scans for s in self.segments if s.tracked_scans]
        return {
            "scans": self.n_scans, "detections": int(det.segment.size),
            "associated": int(a.sum()), "unassociated": int((~a).sum()),
            "visible_segment_scans": vis, "tracked_segment_scans": trk,
            "fraction_tracked": trk / vis if vis else math.nan,
            "rho_error_mean_m": _mean(np.abs(det.rho_error[a])),
            "phi_error_mean_rad": _mean(np.abs(det.phi_error[a])),
            "nees_mean": _mean(det.nees[a]),
            "within_2sigma": _mean(det.within_2sigma[a].astype(float)),
            "rho_within_2sigma": _mean(det.rho_within_2sigma[a].astype(float)),
            "phi_within_2sigma": _mean(det.phi_within_2sigma[a].astype(float)),
            "fragments_mean": sum(frags) / trk if trk else math.nan,
        }


@dataclass
class SegmentScorer:
    """Accumulates :func:`score_scan` over a run; :meth:`report` gives the totals."""

    truth: TrueSegments
    config: ScoringConfig = field(default_factory=ScoringConfig)
    _det: list[dict[str, np.ndarray]] = field(default_factory=list, init=False, repr=False)
    _visible: np.ndarray = field(init=False, repr=False)
    _tracked: np.ndarray = field(init=False, repr=False)
    _frag: list[list[int]] = field(init=False, repr=False)
    _ep: list[list[float]] = field(init=False, repr=False)
    _ep_max: list[list[float]] = field(init=False, repr=False)
    _ids: list[set[int]] = field(init=False, repr=False)
    _has_ids: bool = field(default=False, init=False, repr=False)
    _n_scans: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.truth.names)
        self._visible = np.zeros(n, dtype=np.int64)
        self._tracked = np.zeros(n, dtype=np.int64)
        self._frag = [[] for _ in range(n)]
        self._ep = [[] for _ in range(n)]
        self._ep_max = [[] for _ in range(n)]
        self._ids = [set() for _ in range(n)]

    def add_scan(self, scan: ScanDetections) -> ScanScore:
        """Score one scan and add it to the run."""
        res = score_scan(self.truth, scan, self.config)
        m = scan.rho.shape[0]
        ids = scan.feature_id if scan.feature_id is not None else np.full(m, -1, dtype=np.int64)
        self._has_ids |= scan.feature_id is not None
        vis = res.visibility.visible
        self._visible += vis
        seg = res.segment
        for s in np.unique(seg[seg >= 0]).tolist():
            on = seg == s
            if scan.feature_id is not None:
                self._ids[s].update(ids[on].tolist())
            if vis[s]:
                self._tracked[s] += 1
                frags = len(set(ids[on].tolist())) if scan.feature_id is not None else int(on.sum())
                self._frag[s].append(frags)
                self._ep[s].append(float(res.endpoint_error[s]))
                self._ep_max[s].append(float(res.endpoint_error_max[s]))
        self._det.append({
            "scan": np.full(m, self._n_scans, dtype=np.int64), "index": np.arange(m),
            "feature_id": ids, "segment": seg,
            "visible": np.where(seg >= 0, vis[np.maximum(seg, 0)], False) if vis.size
            else np.zeros(m, bool),
            "rho_error": res.rho_error, "phi_error": res.phi_error, "nees": res.nees,
            "sigma_rho": np.sqrt(np.maximum(scan.cov[:, 0, 0], 0.0)),
            "sigma_phi": np.sqrt(np.maximum(scan.cov[:, 1, 1], 0.0)),
        })
        self._n_scans += 1
        return res

    def report(self) -> ScoreReport:
        keys = ("scan", "index", "feature_id", "segment", "visible", "rho_error", "phi_error",
                "nees", "sigma_rho", "sigma_phi")
        empty = {"scan": np.zeros(0, np.int64), "index": np.zeros(0, np.int64),
                 "feature_id": np.zeros(0, np.int64), "segment": np.zeros(0, np.int64),
                 "visible": np.zeros(0, bool)}
        cols = {k: np.concatenate([d[k] for d in self._det]) if self._det
                else empty.get(k, np.zeros(0)) for k in keys}
        det = DetectionScores(**cols)
        rows = []
        for s, name in enumerate(self.truth.names):
            on = det.segment == s
            v, t = int(self._visible[s]), int(self._tracked[s])
            frag = np.asarray(self._frag[s], dtype=float)
            rows.append(SegmentScore(
                name=name, visible_scans=v, tracked_scans=t,
                fraction_tracked=t / v if v else math.nan, n_detections=int(on.sum()),
                rho_error_mean_m=_mean(np.abs(det.rho_error[on])),
                rho_error_max_m=_max(np.abs(det.rho_error[on])),
                phi_error_mean_rad=_mean(np.abs(det.phi_error[on])),
                phi_error_max_rad=_max(np.abs(det.phi_error[on])),
                endpoint_error_mean_m=_mean(np.asarray(self._ep[s])),
                endpoint_error_max_m=_max(np.asarray(self._ep_max[s])),
                fragments_mean=_mean(frag), fragments_max=int(frag.max()) if frag.size else 0,
                distinct_ids=len(self._ids[s]) if self._has_ids else None,
                nees_mean=_mean(det.nees[on]),
                within_2sigma=_mean(det.within_2sigma[on].astype(float)),
                rho_within_2sigma=_mean(det.rho_within_2sigma[on].astype(float)),
                phi_within_2sigma=_mean(det.phi_within_2sigma[on].astype(float)),
            ))
        return ScoreReport(tuple(rows), det, self._n_scans)


def score_scans(truth: TrueSegments, scans: Iterable[ScanDetections],
                config: ScoringConfig | None = None) -> ScoreReport:
    """Score a whole run (:class:`SegmentScorer` over ``scans``)."""
    scorer = SegmentScorer(truth, config or ScoringConfig())
    for scan in scans:
        scorer.add_scan(scan)
    return scorer.report()
