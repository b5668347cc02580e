"""The lines pipeline's own output files and figures, beside the run driver's shared ones.

==================================== ============================================================
``tracks.parquet``                   one row per feature per scan (:data:`TRACK_COLUMNS_DOC`)
``tracks.csv``                       the same rows as CSV (``--csv``)
``events.csv``                       every track operation: add, delete, grow, erode, split, merge
``segments_world.csv``               the line map: each ever-confirmed feature's last confirmed
                                     estimate in the odometry frame
``segments_world.geojson``           the same as LineStrings plus the driven path, in the local
                                     metric odometry frame (x, y in m; not WGS-84)
``scans.csv``                        per scan: times, V_R, θ̇_R, odometry (and true) pose, counts
``lines_score.json``                 per true segment: coverage, ρ/φ errors, 2σ fractions, NEES,
                                     fragments (when true segments and ground truth exist)
``result.mcap``                      (the driver's) with ``--export-mcap`` also the scans, TF and
                                     MarkerArray line strips (:func:`scan_stream`,
                                     :func:`marker_stream`)
``plots/lines_scan_NNNN``            chosen scans: ranges, gates r̂ ± g√S, matches, segments
``plots/lines_tracks``               ρ and φ against time per track with ±2σ (and the truth)
``plots/lines_events``               the event timeline
``plots/lines_map``                  the line map over the driven path (and the true segments)
==================================== ============================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from formats import records as r
from formats.jsonio import write_json
from formats.lines_io import write_csv_chunked, write_line_map_geojson, write_parquet
from pipelines.lines.tracker import OPS, STATES
from pipelines.registry import RunResult

TRACK_COLUMNS_DOC = (
    "scan_index", "t_ns", "time_s", "feature_id", "state", "rho_m", "phi_rad", "cov_rho_rho",
    "cov_rho_phi", "cov_phi_phi", "sigma_rho_m", "sigma_phi_rad", "start_ray_rho_m",
    "start_ray_phi_rad", "end_ray_rho_m", "end_ray_phi_rad", "start_x_m", "start_y_m",
    "end_x_m", "end_y_m", "start_x_world_m", "start_y_world_m", "end_x_world_m",
    "end_y_world_m", "rho_world_m", "phi_world_rad", "cov_rho_rho_world", "cov_rho_phi_world",
    "cov_phi_phi_world", "length_m", "age_scans",
    "samples_matched", "updates", "true_segment", "rho_error_m", "phi_error_rad", "nees")
EVENT_COLUMNS_DOC = ("scan_index", "sample_index", "t_ns", "time_s", "op", "feature_ids",
                     "feature_a", "feature_b", "reason")
MARKER_TOPIC = "/scanloc/lines/markers"
SCAN_TOPIC = "/scanloc/lines/scan"
MAX_TRACKS_PLOTTED = 8
MAX_PATH_POINTS = 10_000


def _t0(res: Any) -> int:
    return int(res.scans.t0_ns[0]) if len(res.scans) else 0


def track_chunk(res: Any, a: int, b: int) -> dict[str, np.ndarray]:
    """Rows ``a:b`` of ``tracks.parquet`` (columns :data:`TRACK_COLUMNS_DOC`)."""
    tr = res.tracks
    sl = slice(a, b)
    cov, cw = np.asarray(tr.cov[sl]), np.asarray(tr.cov_world[sl])
    rr, rp = np.asarray(tr.ray_rho[sl]), np.asarray(tr.ray_phi[sl])
    e, ew = np.asarray(tr.ends[sl]), np.asarray(tr.ends_world[sl])
    seg = np.asarray(tr.segment[sl])
    names = np.array(list(res.truth.names) if res.truth is not None else [], dtype=object)
    true_seg = np.where(seg >= 0, names[np.maximum(seg, 0)] if names.size else "", "") \
        if seg.size else np.zeros(0, dtype=object)
    t_ns = np.asarray(tr.t_ns[sl])
    return {
        "scan_index": np.asarray(tr.scan[sl]), "t_ns": t_ns,
        "time_s": (t_ns - _t0(res)) * 1e-9, "feature_id": np.asarray(tr.feature_id[sl]),
        "state": np.array(STATES, dtype=object)[np.asarray(tr.state[sl]).astype(np.int64)],
        "rho_m": np.asarray(tr.rho[sl]), "phi_rad": np.asarray(tr.phi[sl]),
        "cov_rho_rho": cov[:, 0, 0], "cov_rho_phi": cov[:, 0, 1], "cov_phi_phi": cov[:, 1, 1],
        "sigma_rho_m": np.sqrt(np.maximum(cov[:, 0, 0], 0)),
        "sigma_phi_rad": np.sqrt(np.maximum(cov[:, 1, 1], 0)),
        "start_ray_rho_m": rr[:, 0], "start_ray_phi_rad": rp[:, 0],
        "end_ray_rho_m": rr[:, 1], "end_ray_phi_rad": rp[:, 1],
        "start_x_m": e[:, 0, 0], "start_y_m": e[:, 0, 1], "end_x_m": e[:, 1, 0],
        "end_y_m": e[:, 1, 1], "start_x_world_m": ew[:, 0, 0], "start_y_world_m": ew[:, 0, 1],
        "end_x_world_m": ew[:, 1, 0], "end_y_world_m": ew[:, 1, 1],
        "rho_world_m": np.asarray(tr.rho_world[sl]), "phi_world_rad": np.asarray(tr.phi_world[sl]),
        "cov_rho_rho_world": cw[:, 0, 0], "cov_rho_phi_world": cw[:, 0, 1],
        "cov_phi_phi_world": cw[:, 1, 1],
        "length_m": np.asarray(tr.length[sl]), "age_scans": np.asarray(tr.age[sl]),
        "samples_matched": np.asarray(tr.n_matched[sl]), "updates": np.asarray(tr.n_updates[sl]),
        "true_segment": true_seg.astype(str) if true_seg.size else np.zeros(0, dtype=str),
        "rho_error_m": np.asarray(tr.rho_error[sl]), "phi_error_rad": np.asarray(tr.phi_error[sl]),
        "nees": np.asarray(tr.nees[sl]),
    }


def event_chunk(res: Any, a: int, b: int) -> dict[str, np.ndarray]:
    """Rows ``a:b`` of ``events.csv`` (columns :data:`EVENT_COLUMNS_DOC`)."""
    ev = res.events
    sl = slice(a, b)
    ida, idb = np.asarray(ev.id_a[sl]), np.asarray(ev.id_b[sl])
    t_ns = np.asarray(ev.t_ns[sl])
    reasons = np.array(res.reasons or [""], dtype=object)
    return {
        "scan_index": np.asarray(ev.scan[sl]), "sample_index": np.asarray(ev.sample[sl]),
        "t_ns": t_ns, "time_s": (t_ns - _t0(res)) * 1e-9,
        "op": np.array(OPS, dtype=object)[np.asarray(ev.op[sl]).astype(np.int64)],
        "feature_ids": np.array([f"{x}" if y < 0 else f"{x} {y}" for x, y in
                                 zip(ida.tolist(), idb.tolist())], dtype=object),
        "feature_a": ida, "feature_b": idb,
        "reason": reasons[np.asarray(ev.reason[sl]).astype(np.int64)] if len(ida)
        else np.zeros(0, dtype=object),
    }


def scan_chunk(res: Any, a: int, b: int) -> dict[str, np.ndarray]:
    s = res.scans
    sl = slice(a, b)
    odom, gt, oc = np.asarray(s.odom[sl]), np.asarray(s.gt[sl]), np.asarray(s.odom_cov[sl])
    nis_n = np.asarray(s.nis_n[sl])
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_nis = np.where(nis_n > 0, np.asarray(s.nis_sum[sl]) / np.maximum(nis_n, 1), np.nan)
    return {
        "scan_index": np.asarray(s.scan[sl]), "t0_ns": np.asarray(s.t0_ns[sl]),
        "t_ns": np.asarray(s.t_ns[sl]), "time_s": (np.asarray(s.t_ns[sl]) - _t0(res)) * 1e-9,
        "samples": np.asarray(s.n_samples[sl]), "v_mps": np.asarray(s.v[sl]),
        "omega_radps": np.asarray(s.w[sl]), "odom_x_m": odom[:, 0], "odom_y_m": odom[:, 1],
        "odom_yaw_rad": odom[:, 2], "odom_cov_xx": oc[:, 0, 0], "odom_cov_xy": oc[:, 0, 1],
        "odom_cov_xyaw": oc[:, 0, 2], "odom_cov_yy": oc[:, 1, 1], "odom_cov_yyaw": oc[:, 1, 2],
        "odom_cov_yawyaw": oc[:, 2, 2], "true_x_m": gt[:, 0], "true_y_m": gt[:, 1],
        "true_yaw_rad": gt[:, 2], "features_live": np.asarray(s.n_live[sl]),
        "features_confirmed": np.asarray(s.n_confirmed[sl]),
        "samples_invalid": np.asarray(s.samples_invalid[sl]),
        "samples_matched": np.asarray(s.samples_matched[sl]), "mean_nis": mean_nis,
        "tracker_ms": np.asarray(s.step_s[sl]) * 1e3,
        "motion_covered": np.asarray(s.motion_covered[sl]),
    }


def line_map(res: Any) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Each ever-confirmed feature's last confirmed estimate in the odometry frame:
    ``(M, 2, 2)`` end points and one property row each (``segments_world.csv``)."""
    tr = res.tracks
    state = np.asarray(tr.state)
    conf = np.flatnonzero(state == STATES.index("confirmed"))
    if conf.size == 0:
        return np.zeros((0, 2, 2)), []
    ids = np.asarray(tr.feature_id)[conf]
    uniq, first = np.unique(ids, return_index=True)
    _, last_rev, n = np.unique(ids[::-1], return_index=True, return_counts=True)
    last = conf[ids.size - 1 - last_rev]
    first = conf[first]
    scans, t_ns = np.asarray(tr.scan), np.asarray(tr.t_ns)
    ends = np.asarray(tr.ends_world)[last]
    cov_w = np.asarray(tr.cov_world)[last]
    rho_w, phi_w = np.asarray(tr.rho_world)[last], np.asarray(tr.phi_world)[last]
    segs = np.asarray(tr.segment)
    names = list(res.truth.names) if res.truth is not None else []
    props = []
    t0 = _t0(res)
    for k in range(uniq.size):
        j = int(last[k])
        cw = cov_w[k]  # the line's and the dead-reckoned pose's (runner: line_to_world)
        on = segs[conf][ids == uniq[k]]
        on = on[on >= 0]
        true_name = names[int(np.bincount(on).argmax())] if on.size and names else ""
        props.append({
            "feature_id": int(uniq[k]), "first_scan": int(scans[first[k]]),
            "last_scan": int(scans[j]), "first_time_s": (int(t_ns[first[k]]) - t0) * 1e-9,
            "last_time_s": (int(t_ns[j]) - t0) * 1e-9, "scans_confirmed": int(n[k]),
            "rho_world_m": float(rho_w[k]), "phi_world_rad": float(phi_w[k]),
            "sigma_rho_world_m": float(math.sqrt(max(cw[0, 0], 0.0))),
            "sigma_phi_rad": float(math.sqrt(max(cw[1, 1], 0.0))),
            "start_x_m": float(ends[k, 0, 0]), "start_y_m": float(ends[k, 0, 1]),
            "end_x_m": float(ends[k, 1, 0]), "end_y_m": float(ends[k, 1, 1]),
            "length_m": float(np.linalg.norm(ends[k, 1] - ends[k, 0])),
            "true_segment": true_name})
    return ends, props


def _finite(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def score_summary(res: Any) -> dict[str, Any]:
    """Totals of the run's score and a one-line text for the terminal (JSON-safe: NaN -> null)."""
    rep = res.score
    s = rep.summary()
    rows = rep.to_rows()
    seen = [x for x in rows if x["visible_scans"] > 0]
    tracked = [x for x in seen if x["tracked_scans"] > 0]
    s["segments_visible"] = len(seen)
    s["segments_tracked"] = len(tracked)
    text = (f"lines: {len(tracked)} of {len(seen)} visible true segments tracked "
            f"({100 * s['fraction_tracked']:.1f} % of visible segment-scans); "
            f"{100 * (s['within_2sigma'] if s['within_2sigma'] == s['within_2sigma'] else 0):.1f} % "
            f"of confirmed track-scans within 2σ (NEES mean {s['nees_mean']:.2f}); "
            f"{s['fragments_mean']:.2f} fragments per tracked segment-scan")
    return _finite({**s, "text": text})


def write_score(path: Path, res: Any) -> None:
    from dataclasses import asdict

    rep = res.score
    write_json(path, _finite({
        "segments_file": res.truth_path,
        "scoring": asdict(__import__("pipelines.lines.scoring", fromlist=["ScoringConfig"])
                          .ScoringConfig()),
        "scored_scans": rep.n_scans, "score_every": res.config.score_every,
        "summary": {k: v for k, v in score_summary(res).items() if k != "text"},
        "segments": rep.to_rows(seen_only=False),
    }))


def write_lines_outputs(out_dir: Path, result: RunResult, plot_formats: tuple[str, ...],
                        ground_truth: r.Trajectory | None = None,
                        ) -> tuple[list[str], list[Callable[[], list[Path]]]]:
    """Write the tables (and the MCAP export); return their names and the figure jobs."""
    res = result.data
    written = ["tracks.parquet", "events.csv", "segments_world.csv", "segments_world.geojson",
               "scans.csv"]
    n_tracks = len(res.tracks)
    write_parquet(out_dir / "tracks.parquet", n_tracks, lambda a, b: track_chunk(res, a, b),
                  metadata={"frame_vehicle": res.body_frame, "frame_world": res.world_frame,
                            "states": " ".join(STATES)})
    if res.options.get("csv"):
        write_csv_chunked(out_dir / "tracks.csv", n_tracks, lambda a, b: track_chunk(res, a, b))
        written.append("tracks.csv")
    write_csv_chunked(out_dir / "events.csv", len(res.events), lambda a, b: event_chunk(res, a, b),
                      EVENT_COLUMNS_DOC)
    write_csv_chunked(out_dir / "scans.csv", len(res.scans), lambda a, b: scan_chunk(res, a, b))
    ends, props = line_map(res)
    cols = list(props[0]) if props else ["feature_id"]
    write_csv_chunked(out_dir / "segments_world.csv", len(props),
                      lambda a, b: {k: np.array([p[k] for p in props[a:b]]) for k in cols}, cols)
    odom = np.asarray(res.scans.odom)
    step = max(1, len(odom) // MAX_PATH_POINTS)
    write_line_map_geojson(out_dir / "segments_world.geojson", res.world_frame, ends, props,
                           {"odometry path": np.vstack([odom[::step, :2], odom[-1:, :2]])})
    if res.score is not None:
        write_score(out_dir / "lines_score.json", res)
        written.append("lines_score.json")
    if not plot_formats or not len(res.scans):
        return written, []
    return written, figure_jobs(out_dir / "plots", res, ground_truth, plot_formats)


# --- the MCAP export ---------------------------------------------------------------------------

def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


def _quat_z(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw), "w": math.cos(0.5 * yaw)}


def _quat_z_upside_down(yaw: float) -> dict[str, float]:
    """Rz(yaw) Rx(π): a scanner mounted upside down, yaw the direction of its x axis."""
    return {"x": math.cos(0.5 * yaw), "y": math.sin(0.5 * yaw), "z": 0.0, "w": 0.0}


def marker_stream(res: Any) -> Iterator[tuple[int, str, str, dict[str, Any]]]:
    """Per scan, one MarkerArray: the confirmed and tentative features as LINE_LIST strips in
    the odometry frame (namespaces ``confirmed`` / ``tentative``, replaced every scan)."""
    tr = res.tracks
    scan = np.asarray(tr.scan)
    bounds = np.flatnonzero(np.diff(scan)) + 1
    starts = np.concatenate([[0], bounds]) if scan.size else np.zeros(0, dtype=np.int64)
    stops = np.concatenate([bounds, [scan.size]]) if scan.size else np.zeros(0, dtype=np.int64)
    colours = {"confirmed": {"r": 0.1, "g": 0.8, "b": 0.2, "a": 1.0},
               "tentative": {"r": 1.0, "g": 0.6, "b": 0.0, "a": 0.8}}
    for a, b in zip(starts.tolist(), stops.tolist()):
        t = int(tr.t_ns[a])
        state = np.asarray(tr.state[a:b])
        ends = np.asarray(tr.ends_world[a:b])
        markers = []
        for k, name in enumerate(("confirmed", "tentative")):
            sel = (state == STATES.index(name)) & np.all(np.isfinite(ends.reshape(-1, 4)), axis=1)
            pts = [{"x": float(x), "y": float(y), "z": 0.0} for x, y in ends[sel].reshape(-1, 2)]
            markers.append({
                "header": {"stamp": _stamp(t), "frame_id": res.world_frame}, "ns": name, "id": k,
                "type": 5, "action": 0, "pose": {"orientation": {"w": 1.0}},
                "scale": {"x": 0.02 if name == "confirmed" else 0.01}, "color": colours[name],
                "points": pts})
        yield t, MARKER_TOPIC, "visualization_msgs/msg/MarkerArray", {"markers": markers}


def scan_stream(res: Any) -> Iterator[tuple[int, str, str, dict[str, Any]]]:
    """The scans (as read) and TF ``odom -> body -> laser``, all stamped at each scan's last
    sample (the odometry pose there; the laser where the scan's first sample left it)."""
    if res.ranges is None or not len(res.ranges):
        return
    s = res.scans
    row = {int(k): i for i, k in enumerate(np.asarray(s.scan).tolist())}
    rg = res.ranges
    frame = res.laser_frame or "laser"
    laser_rotation = _quat_z_upside_down if res.geometry.get("upside_down") else _quat_z
    for j in range(len(rg)):
        i = row.get(int(rg.scan[j]))
        if i is None:
            continue
        t = int(s.t_ns[i])
        odom, laser = np.asarray(s.odom[i]), np.asarray(s.laser[i])
        tfs = [
            {"header": {"stamp": _stamp(t), "frame_id": res.world_frame},
             "child_frame_id": res.body_frame,
             "transform": {"translation": {"x": float(odom[0]), "y": float(odom[1]), "z": 0.0},
                           "rotation": _quat_z(float(odom[2]))}},
            {"header": {"stamp": _stamp(t), "frame_id": res.body_frame},
             "child_frame_id": frame,
             "transform": {"translation": {"x": float(laser[0]), "y": float(laser[1]), "z": 0.0},
                           "rotation": laser_rotation(float(laser[2]))}},
        ]
        yield t, "/tf", "tf2_msgs/msg/TFMessage", {"transforms": tfs}
        h = np.asarray(rg.header[j])
        yield t, SCAN_TOPIC, "sensor_msgs/msg/LaserScan", {
            "header": {"stamp": _stamp(t), "frame_id": frame},
            "angle_min": float(h[0]), "angle_max": float(h[1]), "angle_increment": float(h[2]),
            "time_increment": float(h[3]), "scan_time": 0.0, "range_min": float(h[4]),
            "range_max": float(h[5]), "ranges": np.asarray(rg.ranges[j], dtype=np.float32),
            "intensities": np.asarray(rg.intensities[j], dtype=np.float32)}


# --- figures -----------------------------------------------------------------------------------

def figure_jobs(plot_dir: Path, res: Any, ground_truth: r.Trajectory | None,
                formats: tuple[str, ...]) -> list[Callable[[], list[Path]]]:
    """The map and scans (first job: beside the overhead view), tracks and events (second)."""
    t0 = _t0(res)
    truth = None if res.truth is None else np.asarray(res.truth.segments)

    def to_odom(xy: np.ndarray) -> np.ndarray:
        """World points in the odometry frame (the frame map of the first scored scan)."""
        x, y, yaw = res.T_world_odom
        c, s = math.cos(yaw), math.sin(yaw)
        d = np.asarray(xy, dtype=float) - [x, y]
        return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)

    def map_and_scans() -> list[Path]:
        from formats.plots.lines_plots import plot_line_map, plot_scan

        ends, props = line_map(res)
        odom = np.asarray(res.scans.odom)[:, :2]
        gt_path = true_segs = None
        if res.T_world_odom is not None:
            gt = np.asarray(res.scans.gt)[:, :2]
            gt_path = to_odom(gt[np.all(np.isfinite(gt), axis=1)])
            true_segs = None if truth is None else to_odom(truth)
        out = plot_line_map(plot_dir, ends, odom, gt_path, true_segs, res.world_frame, formats)
        for ps in res.plot_scans:
            true_base = None
            if truth is not None and ps.gt is not None:
                x, y, yaw = ps.gt
                c, s = math.cos(yaw), math.sin(yaw)
                d = truth - [x, y]
                true_base = np.stack([c * d[..., 0] + s * d[..., 1],
                                      -s * d[..., 0] + c * d[..., 1]], axis=-1)
            out += plot_scan(plot_dir, ps, (ps.t_ns - t0) * 1e-9, true_base, res.body_frame,
                             formats)
        return out

    def tracks_and_events() -> list[Path]:
        from formats.plots.lines_plots import plot_events, plot_tracks

        tr = res.tracks
        state = np.asarray(tr.state)
        ids = np.asarray(tr.feature_id)
        conf = state == STATES.index("confirmed")
        uniq, n = np.unique(ids[conf], return_counts=True)
        chosen = uniq[np.argsort(-n, kind="stable")][:MAX_TRACKS_PLOTTED]
        series = {}
        t = (np.asarray(tr.t_ns) - t0) * 1e-9
        cov = np.asarray(tr.cov)
        rho, phi = np.asarray(tr.rho), np.asarray(tr.phi)
        drho, dphi = np.asarray(tr.rho_error), np.asarray(tr.phi_error)
        for fid in sorted(chosen.tolist()):
            sel = (ids == fid) & (state != STATES.index("deleted"))
            series[int(fid)] = (t[sel], rho[sel], phi[sel], np.sqrt(np.maximum(cov[sel, 0, 0], 0)),
                                np.sqrt(np.maximum(cov[sel, 1, 1], 0)), rho[sel] - drho[sel],
                                phi[sel] - dphi[sel])
        out = plot_tracks(plot_dir, series, res.body_frame, formats)
        ev = res.events
        out += plot_events(plot_dir, (np.asarray(ev.t_ns) - t0) * 1e-9, np.asarray(ev.op), OPS,
                           formats)
        return out

    return [map_and_scans, tracks_and_events]
