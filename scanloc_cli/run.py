"""``scanloc run``: run one registered pipeline on a log and write its outputs.

This module is the one run loop every pipeline shares (``pipelines/registry.py`` declares the
pipelines): check the inputs, open the log once, resolve the pipeline's roles, stream the
messages in time order to its runner (``--skip-bad``, partial results, per-topic accounting),
and write what every run writes, each file atomically:

==================================== ============================================================
``trajectory_NAME.tum``              each estimate's poses, TUM (evo reads it)
``covariance_NAME.npz``              its per-pose covariances with their metadata
``ground_truth.tum``                 the log's ground truth, when it has one
``result.mcap``                      PoseWithCovarianceStamped + Path per estimate (Foxglove, ROS 2)
``config.toml``                      the resolved configuration (``--config`` reads it back)
``manifest.json``                    input checksum, pipeline, configuration, versions, timing,
                                     topic counts, status, notes, the outputs
``plots/*.png``                      overhead view, x/y/z and roll/pitch/yaw vs time
==================================== ============================================================

The pipeline's writer adds its own files and figures (``--pipeline icp``: the README).
If the log turns out bad part-way (or on Ctrl-C), what was computed until then is written with
``"status": "partial"`` in the manifest before the error is reported.
"""

from __future__ import annotations

import contextlib
import math
import shlex
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import click

from formats.errors import (
    DataError,
    LogFormatError,
    PipelineError,
    ScanlocError,
    TopicError,
    UsageError,
)
from pipelines import registry
from scanloc_cli import interrupts
from scanloc_cli.config import resolve_config
from scanloc_cli.options import PipelineChoice, log_options, open_log_kwargs
from scanloc_cli.progress import progress

# --- the command: its pipeline options and help come from the registry ------------------------


def _click_option(opt: registry.PipelineOption, owners: list[str]) -> click.Option:
    label = "[" + ", ".join(owners) + "] "
    default = f" [default: {opt.default}]" if opt.kind == "choice" and opt.default else ""
    kw: dict[str, Any] = {"help": label + opt.help + default, "metavar": opt.metavar}
    if opt.kind == "flag":
        kw.update(is_flag=True, default=False)
    elif opt.kind == "choice":
        kw.update(type=click.Choice(opt.choices))
    elif opt.kind == "path":
        kw.update(type=click.Path(exists=True, dir_okay=False, path_type=Path))
    elif opt.kind == "multiple":
        kw.update(multiple=True)
    return click.Option([opt.flag, opt.dest], **kw)


def pipeline_options() -> dict[str, tuple[registry.PipelineOption, list[str]]]:
    """dest -> (option, the pipelines that take it); one flag shared by pipelines must agree."""
    out: dict[str, tuple[registry.PipelineOption, list[str]]] = {}
    for spec in registry.specs():
        for opt in spec.options:
            if opt.dest in out:
                seen, owners = out[opt.dest]
                if (seen.flag, seen.kind, seen.choices) != (opt.flag, opt.kind, opt.choices):
                    raise TypeError(f"pipelines {owners} and {spec.name!r} declare {opt.dest!r} "
                                    "differently")
                owners.append(spec.name)
            else:
                out[opt.dest] = (opt, [spec.name])
    return out


class RunCommand(click.Command):
    """``scanloc run``: adds every registered pipeline's options and lists the pipelines."""

    def get_params(self, ctx: click.Context) -> list[click.Parameter]:
        params = super().get_params(ctx)
        extra = [_click_option(opt, owners) for opt, owners in pipeline_options().values()]
        return params[:-1] + extra + params[-1:]  # the help option stays last

    def format_epilog(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        formatter.write_paragraph()
        formatter.write_text("Pipelines (`scanloc pipelines` for the details):")
        with formatter.indentation():
            for spec in registry.specs():
                formatter.write_paragraph()
                formatter.write_text(f"{spec.name}: {spec.description}.")
                with formatter.indentation():
                    if spec.options:
                        formatter.write_text("options: " + ", ".join(o.flag for o in spec.options))
                    formatter.write_text("reads: " + spec.topics_help)


@click.command(cls=RunCommand)
@click.argument("log_path", type=click.Path(path_type=Path))  # checked by detect_format: one line
@click.option("--pipeline", type=PipelineChoice(), required=True,
              help="Estimator to run (listed below).")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="TOML/YAML/JSON file of parameters (see `scanloc config show PIPELINE`).")
@click.option("--preset", default="default", show_default=True,
              help="Parameter set to start from (each pipeline's presets: `scanloc pipelines`).")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Override one parameter, e.g. --set seed=3 (repeatable; keys: `scanloc config "
                   "show PIPELINE`).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder (created if missing).")
@click.option("--no-plots", is_flag=True, help="Skip the figures.")
@click.option("--plot-pdf", is_flag=True, help="Write each figure as PDF too (PNG only by default).")
@click.option("--force", is_flag=True,
              help="Replace a non-empty --out that is not an earlier scanloc run (an earlier "
                   "run's folder is always replaced as a whole).")
@log_options
def run(log_path: Path, pipeline: str, config_file: Path | None, preset: str,
        sets: tuple[str, ...], out_dir: Path, no_plots: bool, plot_pdf: bool, force: bool,
        **params: Any) -> None:
    """Run --pipeline on LOG_PATH (MCAP, ROS 1 bag, ROS 2 bag folder) and write --out.

    Output files are listed in the README (section "scanloc run").
    """
    from formats.logreader import detect_format

    detect_format(log_path)  # missing path / unknown format: a one-line usage error, first
    spec = registry.get(pipeline)
    options = _own_options(spec, params)
    started = time.perf_counter()
    started_utc = datetime.now(UTC).isoformat(timespec="seconds")
    cfg = resolve_config(pipeline, config_file, sets, preset)
    created_by = "scanloc " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else None
    inputs = tuple(v for v in (config_file, *options.values()) if isinstance(v, Path))
    outcome = run_pipeline(spec, log_path, cfg, options, open_log_kwargs(params), out_dir,
                           plots=() if no_plots else (("png", "pdf") if plot_pdf else ("png",)),
                           started=started, started_utc=started_utc, created_by=created_by,
                           force=force, inputs=inputs)
    root = click.get_current_context().find_root().obj or {}
    for name, n in [] if root.get("quiet") else outcome.items():
        click.echo(f"{name}: {n} poses -> {out_dir / f'trajectory_{name}.tum'}", err=True)


def _own_options(spec: registry.PipelineSpec, params: dict[str, Any]) -> dict[str, Any]:
    """The pipeline's option values (defaults filled in); another pipeline's option is an error."""
    own = {o.dest: o for o in spec.options}
    values: dict[str, Any] = {}
    for dest, (opt, owners) in pipeline_options().items():
        value = params.pop(dest, None)
        given = value not in (None, False, ())
        if dest in own:
            values[dest] = value if given else opt.default
        elif given:
            raise UsageError(f"{opt.flag} is an option of --pipeline {' / '.join(owners)}, "
                             f"not of {spec.name}")
    return values


# --- the run loop ---------------------------------------------------------------------------


def run_pipeline(spec: registry.PipelineSpec, log_path: Path, cfg: Any, options: dict[str, Any],
                 log_kwargs: dict[str, Any], out_dir: Path, *, plots: tuple[str, ...],
                 started: float, started_utc: str, created_by: str | None,
                 force: bool = False, inputs: tuple[Path, ...] = ()) -> dict[str, int]:
    """Open the log once, feed the pipeline, write every output; returns poses per estimate.

    The outputs are written into a staging folder that replaces ``out_dir`` as a whole at the
    end (``formats.outdir``). Raises the error that stopped the run, after writing a partial
    result when anything was computed.
    """
    from formats.logreader import open_log
    from formats.outdir import OutputFolder
    from formats.spool import Spool
    from pipelines.common.frames import FrameTree

    outdir = OutputFolder(out_dir, (log_path, *inputs), force=force)
    with open_log(log_path, **log_kwargs) as log:
        roles = log.resolve_roles(required=[], optional=spec.roles)
        for need in spec.requires:
            if not any(r in roles for r in need.roles) and not need.waived(cfg):
                raise TopicError(f"{log_path}: no {need.label} topic: need {need.what}; "
                                 f"use --topic {need.roles[0]}=/name"
                                 + (f", or --set {need.waiver} to run without it"
                                    if need.waiver else ""))
        count = {t.name: t.count for t in log.topics}
        frames = FrameTree()
        try:
            # per-input results go to disk in the staging folder (removed when the run ends)
            with Spool(outdir.staging) as spool, contextlib.ExitStack() as cleanup, \
                    interrupts.deferred() as stop:  # Ctrl-C / SIGTERM land between messages
                ctx = registry.RunContext(
                    log_path=log_path, cfg=cfg, roles=dict(roles),
                    overrides=dict(log_kwargs["topic_overrides"]),
                    role_counts={k: count.get(v, 0) for k, v in roles.items()},
                    options=options, frames=frames, rows=spool)
                runner = spec.make_runner(ctx)  # checks its inputs before anything is read
                cleanup.callback(runner.close)  # stops worker processes on every way out
                wanted = set(runner.roles_read) | set(registry.FRAME_ROLES) | {"ground_truth"}
                read = {k: v for k, v in roles.items() if k in wanted}
                gt = GroundTruth(spool)
                status, error = "complete", None
                try:
                    for m in progress(log.messages(read), desc=f"scanloc run {spec.name}",
                                      unit="msg"):
                        try:
                            used = _feed(m, runner, frames, gt)
                        except DataError as err:  # bad values (or a message the pipeline cannot take)
                            held = _held_elsewhere(err, m)
                            if not log_kwargs["skip_bad"]:
                                if held:  # an earlier message the runner held (start, or a scan awaiting odometry)
                                    raise LogFormatError(
                                        log_path, f"the message stamped {held[1]} ns (held "
                                        f"by the pipeline, processed later): {err}",
                                        topic=read.get(held[0], held[0])) from err
                                raise LogFormatError(log_path, str(err), topic=m.topic,
                                                     index=m.index) from err
                            if held:
                                log.reject_held(read.get(held[0], held[0]), str(err))
                            else:
                                log.reject(m, str(err))
                            continue
                        if not used:
                            log.reject(m, f"not usable by the {spec.name} pipeline")
                        stop.raise_if_pending()
                except (DataError, KeyboardInterrupt) as err:
                    status, error = "partial", err
                stats = {t: s.as_dict() for t, s in log.stats.items()}
                read_error = getattr(log, "read_error", None)
                skipped = list(getattr(log, "skipped_regions", []))
                try:
                    result = runner.result()
                except PipelineError as err:
                    if error is not None:
                        raise error from None
                    raise PipelineError(f"{log_path}: {err}") from None
                if not any(len(t) for t in result.trajectories.values()):
                    raise error or PipelineError(  # nothing to write
                        f"{log_path}: {result.failed or f'{spec.name}: no poses were estimated'}")
                degraded = list(result.degraded)
                if read_error is not None:
                    # --skip-bad stopped at an unreadable region: the result is the part before it
                    degraded.append(f"reading stopped at an unreadable part of the log "
                                    f"({read_error}); the result covers what came before it")
                if skipped:
                    degraded.append(f"{len(skipped)} unreadable part(s) of the log skipped "
                                    f"(first: {skipped[0]}); the result lacks their messages")
                if error is None and (result.failed or degraded):
                    status = "degraded"
                    if result.failed:
                        error = PipelineError(f"{log_path}: {result.failed}")
                manifest = {
                    "status": status,
                    "error": None if error is None else str(error) or type(error).__name__,
                    "read_error": None if read_error is None else str(read_error),
                    "skipped_regions": skipped,
                    "degraded": degraded,
                    "roles": roles, "roles_read": sorted(read),
                    "notes": result.notes, "counts": result.counts, **result.manifest}
                try:
                    write_outputs(outdir.staging, spec, result, cfg,
                                  gt.trajectory(result.world_frame), log_path=log_path,
                                  stats=stats, extra=manifest,
                                  wall_time_s=time.perf_counter() - started,
                                  started_utc=started_utc, created_by=created_by, plots=plots)
                except ScanlocError as exc:  # name the file as the user will look for it
                    _at_final_path(exc, outdir.staging, Path(out_dir))
                    raise
            outdir.commit()
            if error is None and stop.pending:  # arrived while the results were written
                error = stop.exception()
        finally:
            outdir.discard()  # nothing written (or a failure while writing): --out as it was
    ctx = click.get_current_context(silent=True)
    quiet = bool(ctx and ctx.find_root().obj and ctx.find_root().obj.get("quiet"))
    for warning in [] if quiet else degraded:
        click.echo(f"warning: {warning}", err=True)
    if error is not None:
        raise error
    for note in [] if quiet else result.notes:
        click.echo(f"note: {note}", err=True)
    return {name: len(t) for name, t in result.trajectories.items()}


def _at_final_path(exc: BaseException, staging: Path, final: Path) -> None:
    """Rewrite a writer error's staging-folder paths (``<out>/.<name>.scanloc-XXXX/...``, gone
    once the run ends) as the ``--out`` paths they stand for."""
    old, new = str(staging), str(final)
    exc.args = tuple(a.replace(old, new) if isinstance(a, str) else a for a in exc.args)
    if isinstance(getattr(exc, "path", None), str):
        exc.path = exc.path.replace(old, new)  # type: ignore[attr-defined]


def _held_elsewhere(err: Exception, m: Any) -> tuple[str, int] | None:
    """``(role, t_ns)`` of the held input a runner was replaying when ``err`` came
    (``pipelines.common.startup.replaying``), when that is another message than ``m``."""
    held = getattr(err, "held", None)
    return held if held is not None and tuple(held) != (m.role, m.t_ns) else None


def _feed(m: Any, runner: registry.Runner, frames: Any, gt: GroundTruth) -> bool:
    """One message to whoever uses it: the frame tree, the ground truth, the runner."""
    if m.role in registry.FRAME_ROLES:
        frames.add(m.record, static=m.role == "tf_static")
        return True
    if m.role == "ground_truth":
        gt.add(m.t_ns, m.record)
        if "ground_truth" not in runner.roles_read:
            return True
    return runner.feed(m.role, m.t_ns, m.record)


QUAT_NORM_TOL = 1e-3  # ground-truth quaternions this close to unit norm are normalised


class GroundTruth:
    """The log's ground-truth poses, kept (in the run's row stores) for ``ground_truth.tum``."""

    def __init__(self, rows: Callable[..., Any]) -> None:
        self._rows = rows
        self._cols: Any = None
        self._last_ns: int | None = None  # kept here: reading the stored column back flushes it
        self.frame_id = ""

    def add(self, t_ns: int, record: Any) -> None:
        if self._cols is None:
            from formats.poses import poses_of
            from pipelines.common.rows import POSE_COLUMNS, Columns

            self._cols = Columns(POSE_COLUMNS, self._rows)
            self._poses_of = poses_of
        for p in self._poses_of(record):  # a mocap stream at 100-200 Hz: scalar checks
            xyz, q = p.xyz.tolist(), p.quat_xyzw.tolist()
            norm = math.hypot(*q)
            if not (math.isfinite(sum(xyz)) and abs(norm - 1) <= QUAT_NORM_TOL):
                raise DataError(f"ground-truth pose {xyz} / quaternion {q} "
                                f"(norm {norm:.6g}) is not a pose")
            self.frame_id = self.frame_id or p.parent
            # a message holding one pose is stamped by the reader's time source
            stamp = t_ns if not hasattr(record, "poses") else p.stamp_ns
            if self._last_ns is not None and stamp <= self._last_ns:
                continue  # a republished Path: each pose once
            self._cols.append_row({"t_ns": stamp, "xyz": p.xyz, "quat_xyzw": p.quat_xyzw / norm})
            self._last_ns = stamp

    def trajectory(self, frame_id: str) -> Any:
        """The poses as a Trajectory in ``frame_id`` (the estimate's frame), or ``None``."""
        from formats.records import Trajectory

        if self._cols is None or not len(self._cols):
            return None
        return Trajectory(t_ns=self._cols.t_ns, xyz=self._cols.xyz,
                          quat_xyzw=self._cols.quat_xyzw, frame_id=frame_id)


# --- shared outputs -------------------------------------------------------------------------


def write_outputs(out_dir: Path, spec: registry.PipelineSpec, result: registry.RunResult,
                  cfg: Any, ground_truth: Any, *, log_path: Path, stats: dict, extra: dict,
                  wall_time_s: float, started_utc: str, created_by: str | None,
                  plots: tuple[str, ...]) -> None:
    """Write every output file of a run into ``out_dir`` (each atomically); ``plots``: the
    figure formats (none: no figures)."""
    from formats.atomic import atomic_write_text
    from formats.config_io import config_to_dict, dump_config
    from formats.covariance_io import write_covariances
    from formats.manifest import build_manifest, write_manifest
    from formats.result_mcap import write_result_mcap
    from formats.tum import write_tum

    trajs = result.trajectories
    written: list[str] = []
    for name, traj in trajs.items():
        write_tum(out_dir / f"trajectory_{name}.tum", traj)
        written.append(f"trajectory_{name}.tum")
        if traj.cov is not None:
            write_covariances(out_dir / f"covariance_{name}.npz", traj, extra_meta=traj.meta)
            written.append(f"covariance_{name}.npz")
    own, own_plot_jobs = spec.write_extra(out_dir, result, plots, ground_truth)
    written += own

    def common_files() -> None:  # written while the first figures render in another process
        if ground_truth is not None:
            write_tum(out_dir / "ground_truth.tum", ground_truth)
            written.append("ground_truth.tum")
        write_result_mcap(out_dir / "result.mcap", trajs, frame_id=result.world_frame,
                          geo_tracks=result.geo_tracks or None,
                          extra_streams=result.extra_streams or None)
        atomic_write_text(out_dir / "config.toml", dump_config(cfg, "toml"))
        written.extend(["result.mcap", "config.toml"])

    if plots and any(len(t) for t in trajs.values()):
        written += [str(p.relative_to(out_dir)) for p in
                    write_plots(out_dir / "plots", ground_truth, trajs, plots, own_plot_jobs,
                                alongside=common_files)]
    else:
        common_files()
    extra = dict(extra, outputs=sorted(written + ["manifest.json"]))
    manifest = build_manifest(input_path=log_path, pipeline=spec.name, config=config_to_dict(cfg),
                              topic_stats=stats, wall_time_s=wall_time_s, extra=extra,
                              created_by=created_by, started_utc=started_utc)
    write_manifest(out_dir / "manifest.json", manifest)


def write_plots(plot_dir: Path, ground_truth: Any, trajs: dict, formats: tuple[str, ...],
                own_jobs: list[Callable[[], list[Path]]],
                alongside: Callable[[], None] | None = None) -> list[Path]:
    """The common pose figures and the pipeline's own, rendered on two cores
    (``scanloc_cli.parallel``): the overhead view, the pipeline's first figure and x/y/z against
    time in one process; ``alongside`` (the other outputs), the pipeline's other figures and
    roll/pitch/yaw in this one (measured on ICP runs: the two take about as long)."""
    from formats.plots.common import plot_poses
    from scanloc_cli.parallel import run_jobs

    plot_dir.mkdir(parents=True, exist_ok=True)
    named = [(n.upper(), t) for n, t in trajs.items()]

    def first_half() -> list[Path]:
        written = plot_poses(plot_dir, ground_truth, named, formats, views=("trajectories_xy",))
        written += [p for job in own_jobs[:1] for p in job()]
        return written + plot_poses(plot_dir, ground_truth, named, formats, views=("xyz_time",))

    def second_half() -> list[Path]:
        written = [p for job in own_jobs[1:] for p in job()]
        return written + plot_poses(plot_dir, ground_truth, named, formats, views=("rpy_time",))

    return run_jobs([first_half, second_half], alongside=alongside)
