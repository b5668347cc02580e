"""The gps-slam pipeline's own output files and figures, beside the run driver's shared ones.

==================================== ============================================================
``track_ekfi.csv``                   per output pose: time, latitude, longitude, ellipsoidal
                                     height, ENU x/y/z, σ east/north/up, speed, heading
                                     (``formats/track_io.py``)
``track_ekfi.geojson``               RFC 7946 WGS-84: the EKF-I path as a LineString, the fixes
                                     used as Points (QGIS, geojson.io, Foxglove's map panel)
``gps_dropped.tum``                  the fixes dropped in ``--gps-outage`` windows (ENU), a
                                     reference for ``scanloc eval`` (only when there are some)
``plots/path_enu``                   the path over the ENU plane, fixes, outages, ground truth
``plots/position_errors``            east/north/up error with ±2σ, GPS alone and EKF-I (with
                                     ground truth)
``plots/biases``                     gyro, accelerometer and GPS biases with ±2σ
==================================== ============================================================

The driver also writes, from the run's trajectories: ``trajectory_ekfi.tum`` /
``covariance_ekfi.npz`` (the filter, frame ``enu``), ``trajectory_gps.tum`` /
``covariance_gps.npz`` (the fixes, orientation not measured) and ``result.mcap``, which carries
the fused solution as a ``sensor_msgs/NavSatFix`` stream too.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from formats import records as r
from formats.track_io import GeoTrack, heading_deg_from_yaw, write_track_csv, write_track_geojson
from formats.tum import write_tum
from pipelines import lie
from pipelines.geodesy import LocalTangentPlane
from pipelines.registry import RunResult


def geo_track(res: Any, name: str = "ekfi") -> GeoTrack:
    """The EKF-I track in WGS-84 (``res``: ``pipelines.gps_slam.runner.GpsSlamResult``)."""
    tr = res.track
    ltp = LocalTangentPlane(*res.origin)
    lat, lon, h = ltp.enu_to_geodetic(np.asarray(tr.xyz))
    yaw = np.array([np.arctan2(R[1, 0], R[0, 0]) for R in
                    (lie.quat_to_matrix(q) for q in np.asarray(tr.quat_xyzw))])
    return GeoTrack(t_ns=np.asarray(tr.t_ns), lat_deg=np.asarray(lat), lon_deg=np.asarray(lon),
                    height_m=np.asarray(h), enu=np.asarray(tr.xyz),
                    sigma_enu=np.asarray(tr.sigma_enu),
                    speed_mps=np.linalg.norm(np.asarray(tr.v_enu), axis=1),
                    heading_deg=heading_deg_from_yaw(yaw), origin_geodetic=tuple(res.origin),
                    name=name)


def _errors(traj_t: np.ndarray, traj_xyz: np.ndarray, gt: r.Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Position errors against the ground truth interpolated at the estimate's stamps (inside
    the truth's span): ``(mask, (M, 3) error)``."""
    t_gt = np.asarray(gt.t_ns)
    inside = (traj_t >= t_gt[0]) & (traj_t <= t_gt[-1])
    x = np.column_stack([np.interp(traj_t[inside], t_gt, np.asarray(gt.xyz)[:, k])
                         for k in range(3)])
    return inside, traj_xyz[inside] - x


def write_gps_slam_outputs(out_dir: Path, result: RunResult, plot_formats: tuple[str, ...],
                           ground_truth: r.Trajectory | None = None,
                           ) -> tuple[list[str], list[Callable[[], list[Path]]]]:
    """Write the track files (and the dropped fixes); return their names and the figure jobs."""
    res = result.data
    track = geo_track(res)
    fixes = res.fixes
    written = ["track_ekfi.csv", "track_ekfi.geojson"]
    write_track_csv(out_dir / "track_ekfi.csv", track)
    lla = np.asarray(fixes.lla)
    write_track_geojson(out_dir / "track_ekfi.geojson", [track],
                        points={"GPS fixes": (lla[:, 0], lla[:, 1], lla[:, 2],
                                              np.asarray(fixes.t_ns))} if len(fixes) else None)
    if len(res.dropped):
        d = res.dropped
        write_tum(out_dir / "gps_dropped.tum", r.Trajectory(
            t_ns=d.t_ns, xyz=d.enu, quat_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (len(d), 1)),
            frame_id="enu", meta={"estimate": "GPS fixes dropped in --gps-outage windows"}))
        written.append("gps_dropped.tum")
    if not plot_formats or not len(res.track):
        return written, []
    plot_dir = out_dir / "plots"
    t0 = int(res.track.t_ns[0])
    outages_s = [((a - t0) * 1e-9, (b - t0) * 1e-9) for a, b in res.outages_ns]

    def path_figure() -> list[Path]:
        from formats.plots.gps_plots import plot_enu_path

        truth = None if ground_truth is None else np.asarray(ground_truth.xyz)[:, :2]
        dropped = np.asarray(res.dropped.enu)[:, :2] if len(res.dropped) else np.zeros((0, 2))
        return plot_enu_path(plot_dir, {"EKF-I": np.asarray(res.track.xyz)[:, :2]},
                             np.asarray(fixes.enu)[:, :2] if len(fixes) else np.zeros((0, 2)),
                             dropped, truth, plot_formats)

    def error_and_bias_figures() -> list[Path]:
        from formats.plots.gps_plots import plot_biases, plot_position_errors

        tr = res.track
        t = np.asarray(tr.t_ns)
        written: list[Path] = []
        if ground_truth is not None and len(ground_truth) > 1:
            series = {}
            if len(fixes):
                m, e = _errors(np.asarray(fixes.t_ns), np.asarray(fixes.enu), ground_truth)
                sig = np.sqrt(np.diagonal(np.asarray(fixes.cov), axis1=1, axis2=2))[m]
                series["GPS"] = ((np.asarray(fixes.t_ns)[m] - t0) * 1e-9, e, sig)
            m, e = _errors(t, np.asarray(tr.xyz), ground_truth)
            series["EKF-I"] = ((t[m] - t0) * 1e-9, e, np.asarray(tr.sigma_enu)[m])
            written += plot_position_errors(plot_dir, series, outages_s, plot_formats)
        sb = np.asarray(tr.sigma_b)
        written += plot_biases(plot_dir, (t - t0) * 1e-9, {
            "gyro bias": (np.asarray(tr.b_g) * 180 / np.pi, sb[:, 0:3] * 180 / np.pi, "deg/s"),
            "accel bias": (np.asarray(tr.b_a), sb[:, 3:6], "m/s²"),
            "GPS bias": (np.asarray(tr.b_gps), sb[:, 6:9], "m")}, outages_s, plot_formats)
        return written

    return written, [path_figure, error_and_bias_figures]
