"""``scanloc run``: localize a robot on a log and write trajectories, covariances and diagnostics.

Output folder (``--out DIR``), every file written atomically; NAME is ``iekf`` / ``mekf``:

==================================== ============================================================
``trajectory_NAME.tum``              posterior pose at every scan, TUM (evo reads it)
``covariance_NAME.npz``              per-pose 6×6 covariance, body frame, order roll pitch yaw x y z
``gains_NAME.npz``                   per update: ``t_ns``, ``K`` (M,6,6), ``innovation``,
                                     ``correction`` (M,6), ``P`` (M,6,6, the filter's own
                                     convention), ``meta_json``
``icp_diagnostics.csv``              per scan (and pre-alignment): pairs kept / rejected, residual,
                                     iterations, eigenvalues of A, ICP 1σ, degeneracy
``icp_diagnostics.npz``              the same with full ICP covariances, unobservable directions and
                                     the ICP-measured body poses
``ground_truth.tum``                 the log's ground truth, when it has one
``result.mcap``                      PoseWithCovarianceStamped + Path per filter (Foxglove, ROS 2)
``config.toml``                      the resolved configuration (``--config`` reads it back)
``manifest.json``                    input checksum, configuration, versions, timing, topic counts
``plots/*.png``                      overhead view, x/y/z and roll/pitch/yaw vs time, gains, ICP
                                     (``--plot-pdf``: PDF too)
==================================== ============================================================

If the log turns out bad part-way (or on Ctrl-C), what was computed until then is written with
``"status": "partial"`` in the manifest before the error is reported.
"""

from __future__ import annotations

import contextlib
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import click
import numpy as np

from formats.errors import DataError, LogFormatError, PipelineError, TopicError, UsageError
from scanloc_cli.config import resolve_config
from scanloc_cli.options import log_options, open_log_kwargs
from scanloc_cli.progress import progress

RUN_ROLES = ("depth_points", "depth_image", "camera_info", "wheel_encoders", "odom", "imu",
             "ground_truth", "tf_static")


def _load_map(map_path: Path | None, from_first_scan: bool, log_path: Path, cfg: Any) -> tuple[Any, dict]:
    """The prior map (or None for --map-from-first-scan) and a manifest note about it."""
    from formats.pointcloud_io import read_map
    from pipelines.icp.map import IcpMap
    from pipelines.icp.preprocess import estimate_normals
    from scanloc_cli.simulate import side_file_path

    if map_path is not None and from_first_scan:
        raise UsageError("--map and --map-from-first-scan exclude each other")
    if from_first_scan:
        return None, {"source": "first scan"}
    if map_path is None:
        beside = side_file_path(log_path, ".map.ply")
        if not beside.exists():
            raise UsageError(f"{log_path}: no map given: pass --map MAP.ply|MAP.pcd or "
                             f"--map-from-first-scan (looked for {beside.name} beside the log)")
        map_path = beside
    points, normals = read_map(map_path)
    if normals is None:
        normals = estimate_normals(points, radius_m=4 * cfg.icp.map_voxel_m)
    m = IcpMap.from_points(points, normals, cfg.icp.map_voxel_m)
    return m, {"source": str(map_path), "points_in_file": int(points.shape[0]), "points_used": len(m)}


def _prepass(log_path: Path, kwargs: dict, roles: dict[str, str]) -> tuple[Any, Any, dict]:
    """Static transforms and the first ground-truth pose, read before the run."""
    from formats.logreader import open_log
    from pipelines.icp.runner import StaticTransforms, pose_matrix

    tf = StaticTransforms()
    initial = None
    stats: dict = {}
    with open_log(log_path, **kwargs) as log:
        # a damaged log is reported by the main pass, after what precedes the damage was used
        with contextlib.suppress(DataError):
            if "tf_static" in roles:
                for m in log.messages({"tf_static": roles["tf_static"]}):
                    tf.add(m.record)
        if "tf_static" in roles:
            stats[roles["tf_static"]] = log.stats[roles["tf_static"]].as_dict()
        with contextlib.suppress(DataError):
            if "ground_truth" in roles:
                for m in log.messages({"ground_truth": roles["ground_truth"]}):
                    initial = (m.t_ns, pose_matrix(m.record), m.record.header.frame_id)
                    break
    return tf, initial, stats


@click.command()
@click.argument("log_path", type=click.Path(path_type=Path))  # checked by detect_format: one line
@click.option("--pipeline", type=click.Choice(["icp"]), required=True,
              help="Estimator to run (icp: point-to-plane ICP + IEKF/MEKF).")
@click.option("--filter", "filter_name", type=click.Choice(["iekf", "mekf", "both"]), default="both",
              show_default=True, help="Which filter(s) to run side by side on the same ICP output.")
@click.option("--map", "map_path", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Prior map (PLY or PCD, world frame). Default: LOG-STEM.map.ply beside the log.")
@click.option("--map-from-first-scan", is_flag=True,
              help="Build the map from the first scan at the initial pose (then aggregate).")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="TOML/YAML/JSON file of parameters (see `scanloc config show icp`).")
@click.option("--preset", default="default", show_default=True,
              help="Parameter set to start from: default, or paper (the paper's ICP settings).")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Override one parameter, e.g. --set icp.delta_m=0.02 (repeatable).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder (created if missing).")
@click.option("--no-plots", is_flag=True, help="Skip the figures.")
@click.option("--plot-pdf", is_flag=True, help="Write each figure as PDF too (PNG only by default).")
@log_options
def run(log_path: Path, pipeline: str, filter_name: str, map_path: Path | None,
        map_from_first_scan: bool, config_file: Path | None, preset: str, sets: tuple[str, ...],
        out_dir: Path, no_plots: bool, plot_pdf: bool, **params: Any) -> None:
    """Localize the robot of LOG_PATH (MCAP, ROS 1 bag, ROS 2 bag folder) and write --out.

    Output files are listed in the README (section "scanloc run --pipeline icp").
    """
    from formats.logreader import detect_format, open_log
    from formats.spool import Spool
    from pipelines.icp.runner import DEPTH_ROLES, IcpRun

    detect_format(log_path)  # missing path / unknown format: a one-line usage error, first

    started = time.perf_counter()
    started_utc = datetime.now(timezone.utc).isoformat(timespec="seconds")
    cfg = resolve_config(pipeline, config_file, sets, preset)
    filters = ("iekf", "mekf") if filter_name == "both" else (filter_name,)
    prior_map, map_note = _load_map(map_path, map_from_first_scan, log_path, cfg)
    kwargs = open_log_kwargs(params)
    out_dir.mkdir(parents=True, exist_ok=True)
    with Spool(out_dir) as spool, contextlib.ExitStack() as cleanup:  # per-scan results go to disk
        with open_log(log_path, **kwargs) as log:
            roles = log.resolve_roles(required=[], optional=RUN_ROLES)
            if "depth_points" in roles and "depth_image" in roles and "depth_image" not in kwargs["topic_overrides"]:
                del roles["depth_image"]  # both present: the organized cloud is used
            if not any(r in roles for r in DEPTH_ROLES):
                raise TopicError(f"{log_path}: no depth topic: need an organized PointCloud2 or a "
                                 "16UC1/32FC1 Image (+ CameraInfo); use --topic depth_points=/name")
            if "depth_image" in roles and "camera_info" not in roles:
                raise TopicError(f"{log_path}: depth image {roles['depth_image']} has no CameraInfo topic; "
                                 "use --topic camera_info=/name")
            tf, initial, pre_stats = _prepass(log_path, kwargs, roles)
            world_frame = initial[2] if initial and initial[2] else "world"
            icp_run = IcpRun(cfg, roles=roles, prior_map=prior_map, filters=filters,
                             initial=None if initial is None else initial[:2], static_tf=tf,
                             world_frame=world_frame, rows=spool)
            cleanup.callback(icp_run.close)  # stops its scan worker on every way out
            main_roles = {k: v for k, v in roles.items() if k != "tf_static"
                          and not (k in ("wheel_encoders", "odom") and k != icp_run.odometry_source)
                          and not (k == "imu" and not cfg.use_imu_gyro)}
            status, error = "complete", None
            try:
                for m in progress(log.messages(main_roles), desc="scanloc run", unit="msg"):
                    try:
                        used = icp_run.feed(m.role, m.t_ns, m.record)
                    except DataError as err:
                        if isinstance(err, PipelineError) and not kwargs["skip_bad"]:
                            raise
                        if not kwargs["skip_bad"]:
                            raise LogFormatError(log_path, str(err), topic=m.topic, index=m.index) from err
                        log.reject(m, str(err))
                        continue
                    if not used:
                        log.reject(m, "not usable by the icp pipeline")
            except (DataError, KeyboardInterrupt) as err:
                status, error = "partial", err
            stats = {t: s.as_dict() for t, s in log.stats.items()}
            stats.update(pre_stats)
            read_error = getattr(log, "read_error", None)
        if icp_run.localizer is None:
            if error is not None:
                raise error
            raise PipelineError(f"{log_path}: no scans or odometry to localize with on {sorted(main_roles.values())}")
        result = icp_run.result()
        extra = {"status": status, "error": None if error is None else str(error) or type(error).__name__,
                 "read_error": None if read_error is None else str(read_error),
                 "filters": list(filters), "roles": roles,
                 "roles_read": sorted([*main_roles, *(["tf_static"] if "tf_static" in roles else [])]),
                 "odometry_source": result.odometry_source,
                 "notes": result.notes, "counts": result.counts, "map": map_note}
        created_by = "scanloc " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else None
        write_outputs(out_dir, result, cfg, log_path=log_path, stats=stats, extra=extra,
                      wall_time_s=time.perf_counter() - started, started_utc=started_utc,
                      created_by=created_by,
                      plots=() if no_plots else (("png", "pdf") if plot_pdf else ("png",)))
        if error is not None:
            raise error
        for name in filters:
            n = len(result.tracks[name].t_ns)
            click.echo(f"{name}: {n} poses -> {out_dir / f'trajectory_{name}.tum'}", err=True)
        for note in result.notes:
            click.echo(f"note: {note}", err=True)


def write_outputs(out_dir: Path, result: Any, cfg: Any, *, log_path: Path, stats: dict,
                  extra: dict, wall_time_s: float, started_utc: str, created_by: str | None,
                  plots: tuple[str, ...]) -> None:
    """Write every output file of a run into ``out_dir`` (each atomically); ``plots``: the
    figure formats (none: no figures)."""
    from formats.config_io import config_to_dict, dump_config
    from formats.atomic import atomic_write_text
    from formats.covariance_io import write_covariances
    from formats.jsonio import dumps_canonical
    from formats.manifest import build_manifest, write_manifest
    from formats.result_mcap import write_result_mcap
    from formats.table_io import write_arrays, write_csv
    from formats.tum import write_tum

    trajs = {name: result.trajectory(name) for name in result.tracks}
    written: list[str] = []
    for name, traj in trajs.items():
        write_tum(out_dir / f"trajectory_{name}.tum", traj)
        write_covariances(out_dir / f"covariance_{name}.npz", traj,
                          extra_meta={"filter": name, "odometry": result.odometry_source})
        tr = result.tracks[name]
        write_arrays(out_dir / f"gains_{name}.npz", {
            "t_ns": tr.update_t_ns, "K": tr.K, "innovation": tr.innovation,
            "correction": tr.correction, "P": tr.P,
            "meta_json": np.array(dumps_canonical({
                "filter": name, "state_order": ["roll", "pitch", "yaw", "x", "y", "z"],
                "K_rows": "state correction", "K_columns": "innovation (E_R, E_p)",
                "convention": ("IEKF: left-invariant errors, body frame" if name == "iekf" else
                               "MEKF: attitude body frame, position world frame")}))})
        written += [f"trajectory_{name}.tum", f"covariance_{name}.npz", f"gains_{name}.npz"]
    diag = result.diagnostics
    write_csv(out_dir / "icp_diagnostics.csv", diagnostics_columns(diag))
    write_arrays(out_dir / "icp_diagnostics.npz", {
        k: getattr(diag, k) for k in ("t_ns", "cov_body", "eigenvalues_A", "degenerate",
                                      "unobservable_body", "T_world_body_icp")})
    written += ["icp_diagnostics.csv", "icp_diagnostics.npz"]
    if result.ground_truth is not None:
        write_tum(out_dir / "ground_truth.tum", result.ground_truth)
        written.append("ground_truth.tum")
    write_result_mcap(out_dir / "result.mcap", trajs, frame_id=result.world_frame)
    atomic_write_text(out_dir / "config.toml", dump_config(cfg, "toml"))
    written += ["result.mcap", "config.toml"]
    if plots and any(len(t) for t in trajs.values()):
        written += [str(p.relative_to(out_dir))
                    for p in write_plots(out_dir / "plots", result, trajs, plots)]
    extra = dict(extra, outputs=sorted(written + ["manifest.json"]))
    manifest = build_manifest(input_path=log_path, pipeline="icp", config=config_to_dict(cfg),
                              topic_stats=stats, wall_time_s=wall_time_s, extra=extra,
                              created_by=created_by, started_utc=started_utc)
    write_manifest(out_dir / "manifest.json", manifest)


CSV_COLUMNS = ("t_ns", "filter", "used", "map_version", "map_points", "n_candidates", "n_kept",
               "n_rejected_distance", "n_rejected_normal", "residual_rms_m", "iterations")


def diagnostics_columns(diag: Any) -> dict[str, Any]:
    """The columns of ``icp_diagnostics.csv`` (see the README) from a diagnostics table."""
    cols: dict[str, Any] = {k: getattr(diag, k) for k in CSV_COLUMNS}
    cols["filter"] = diag.filter_names()
    cols.update({f"eig_A_{k}": diag.eigenvalues_A[:, k] for k in range(6)})
    sig = np.sqrt(np.diagonal(diag.cov_body, axis1=1, axis2=2))
    cols.update({f"sigma_{n}": sig[:, k] for k, n in enumerate(("roll", "pitch", "yaw", "x", "y", "z"))})
    cols.update(degenerate=diag.degenerate, n_unobservable=diag.n_unobservable, n_weak=diag.n_weak)
    return cols


def write_plots(plot_dir: Path, result: Any, trajs: dict, formats: tuple[str, ...]) -> list[Path]:
    """Every figure of a run, rendered on two cores (``scanloc_cli.parallel``)."""
    from formats.plots.common import plot_poses
    from formats.plots.icp_plots import plot_gains, plot_icp_diagnostics

    from scanloc_cli.parallel import run_jobs

    plot_dir.mkdir(parents=True, exist_ok=True)
    firsts = [int(t.t_ns[0]) for t in trajs.values() if len(t)]
    t0 = min(firsts)

    named = [(n.upper(), t) for n, t in trajs.items()]

    def overhead_and_diagnostics() -> list[Path]:
        written = plot_poses(plot_dir, result.ground_truth, named, formats,
                             views=("trajectories_xy",))
        d = result.diagnostics
        if len(d):
            sel = (d.n_kept > 0) & (d.filter == d.filter[0])  # the first pre-alignment's scans
            if sel.any():
                written += plot_icp_diagnostics(
                    plot_dir, (d.t_ns[sel] - t0) * 1e-9, d.n_kept[sel], d.residual_rms_m[sel],
                    np.sqrt(np.diagonal(d.cov_body[sel], axis1=1, axis2=2)), d.degenerate[sel],
                    formats)
        return written

    def gains_and_time_series() -> list[Path]:
        written = plot_gains(plot_dir, {n: ((tr.update_t_ns - t0) * 1e-9, tr.K)
                                        for n, tr in result.tracks.items()}, formats)
        return written + plot_poses(plot_dir, result.ground_truth, named, formats,
                                    views=("xyz_time", "rpy_time"))

    # two halves of about equal rendering time (measured), one in a forked child
    return run_jobs([overhead_and_diagnostics, gains_and_time_series])
