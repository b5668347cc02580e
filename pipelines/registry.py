"""The pipelines ``scanloc run`` hosts, and the contract between a pipeline and the run driver.

A pipeline is declared once, by a :class:`PipelineSpec` in a small module of its own (light:
it imports nothing heavy, so ``scanloc run --help`` stays fast), and one line in
:data:`PIPELINES`. The run driver (``scanloc_cli/run.py``) opens the log once, resolves the
spec's roles, streams the messages in time order to the pipeline's :class:`Runner` and writes
what every pipeline shares; the spec's ``writer`` adds the pipeline's own files and figures.

How data flows::

    open_log -> Message(role, topic, index, t_ns, record) -> Runner.feed()
             -> Runner.result() -> RunResult -> shared writers + the pipeline's writer

The driver keeps, for every pipeline: the frame tree (``tf`` / ``tf_static`` roles go into
:attr:`RunContext.frames`, never to :meth:`Runner.feed`), the ground truth (``ground_truth.tum``;
the runner also gets the ``ground_truth`` messages when it lists that role in ``roles_read``),
per-topic accounting, ``--skip-bad`` and partial results. ``docs/pipelines.md`` shows how to add
a pipeline.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

from formats.errors import ConfigError
from formats.records import Trajectory

# pipeline name -> "module:attribute" of its PipelineSpec (imported only when needed), or the
# spec itself (see register)
PIPELINES: dict[str, str | PipelineSpec] = {
    "icp": "pipelines.icp.spec:SPEC",
    "gps-slam": "pipelines.gps_slam.spec:SPEC",
    "lines": "pipelines.lines.spec:SPEC",
}

FRAME_ROLES = ("tf_static", "tf")  # read by the driver into RunContext.frames


@dataclass(frozen=True)
class PipelineOption:
    """A command-line option of one pipeline (the CLI turns it into a ``scanloc run`` flag).

    ``kind``: ``flag`` (boolean), ``choice`` (one of ``choices``), ``path`` (an existing file),
    ``text`` or ``multiple`` (repeatable text). ``default`` applies when the flag is not given.
    """

    flag: str
    dest: str
    help: str
    kind: Literal["flag", "choice", "path", "text", "multiple"] = "text"
    choices: tuple[str, ...] = ()
    default: Any = None
    metavar: str | None = None


@dataclass(frozen=True)
class Needs:
    """One input a pipeline cannot run without: any of ``roles``; ``what`` says it in words.
    ``waiver``: a ``KEY=VALUE`` of the pipeline's configuration that lets it run without
    (``gnss=none``); the driver then skips the check and says so in its message."""

    label: str
    roles: tuple[str, ...]
    what: str
    waiver: str = ""

    def waived(self, cfg: object) -> bool:
        if not self.waiver:
            return False
        key, _, value = self.waiver.partition("=")
        return str(getattr(cfg, key, None)) == value


@dataclass(frozen=True)
class PipelineSpec:
    """Everything the driver needs to know about a pipeline.

    Attributes:
        name: the ``--pipeline`` value.
        description: one line for ``scanloc run --help`` and ``scanloc pipelines``.
        config: ``"module:Class"`` of its frozen configuration dataclass (``runner`` and
            ``writer`` likewise; each may also be the object itself).
        presets: preset name -> classmethod of ``config`` building it (``None``: the defaults).
        requires: what the log must have: at least one role of each :class:`Needs`.
        accepts: further roles read when the log has them (``tf``/``tf_static``/``ground_truth``
            included where they matter).
        runner: ``"module:function"``, ``(RunContext) -> Runner``; it raises ``TopicError`` /
            ``ConfigError`` / ``UsageError`` for inputs it cannot use, before anything is read.
        writer: ``"module:function"``, ``(out_dir, RunResult, plot_formats, *, ground_truth)
            -> (written, plot_jobs)``: writes the pipeline's own files (atomically) and returns their names
            relative to ``out_dir`` and the figure jobs (each ``() -> list[Path]``) for the
            driver to render beside the common ones.
        options: the pipeline's own command-line options.
        topics_help: what the pipeline reads, in words (``--help``, ``scanloc pipelines``).
    """

    name: str
    description: str
    config: str | type
    presets: Mapping[str, str | None]
    requires: tuple[Needs, ...]
    accepts: tuple[str, ...]
    runner: str | Callable[[RunContext], Runner]
    writer: str | Callable[..., Any] | None = None
    options: tuple[PipelineOption, ...] = ()
    topics_help: str = ""

    def config_class(self) -> type:
        return _load(self.config)

    def make_config(self, preset: str = "default") -> Any:
        """The preset's configuration (``ConfigError`` for an unknown preset)."""
        if preset not in self.presets:
            raise ConfigError(f"pipeline {self.name!r} has no preset {preset!r}; "
                              f"presets: {', '.join(self.presets)}")
        cls = self.config_class()
        factory = self.presets[preset]
        return getattr(cls, factory)() if factory else cls()

    def make_runner(self, ctx: RunContext) -> Runner:
        return _load(self.runner)(ctx)

    def write_extra(self, out_dir: Path, result: RunResult, plot_formats: tuple[str, ...],
                    ground_truth: Trajectory | None = None,
                    ) -> tuple[list[str], list[Callable[[], list[Path]]]]:
        if self.writer is None:
            return [], []
        return _load(self.writer)(out_dir, result, plot_formats, ground_truth=ground_truth)

    @property
    def roles(self) -> tuple[str, ...]:
        """Every role this pipeline may read, required ones first."""
        return tuple(dict.fromkeys([*(r for need in self.requires for r in need.roles),
                                    *self.accepts]))


@dataclass
class RunContext:
    """What a runner gets from the driver.

    Attributes:
        log_path: the log (for messages only: the driver reads it).
        cfg: the resolved configuration (an instance of the spec's config class).
        roles: role -> topic assigned for this log (every role of the spec the log has).
        overrides: the roles the user set with ``--topic`` (they win over any preference).
        role_counts: role -> number of messages its topic holds (from the log's index; a
            runner can tell "no ground truth yet" from "no ground truth in this log").
        options: the pipeline's own option values (``PipelineOption.dest`` -> value).
        frames: the log's transforms so far (``pipelines.common.frames.FrameTree``), filled by
            the driver as ``tf`` / ``tf_static`` messages arrive in time order.
        rows: the row-store factory for per-input results (``pipelines.common.rows``).
    """

    log_path: Path
    cfg: Any
    roles: dict[str, str]
    overrides: dict[str, str]
    role_counts: dict[str, int]
    options: dict[str, Any]
    frames: Any
    rows: Callable[..., Any]


@dataclass
class RunResult:
    """What a runner produced.

    Attributes:
        trajectories: name -> trajectory (with ``cov`` when the pipeline estimates one); the
            driver writes ``trajectory_NAME.tum``, ``covariance_NAME.npz`` (``meta`` goes into the
            file's metadata), the result MCAP and the common pose plots from them.
        world_frame: the frame of the trajectories.
        counts: the pipeline's own counters (manifest ``counts``).
        notes: what a user should know about the run (manifest ``notes`` and the terminal).
        manifest: further manifest keys of this pipeline.
        data: anything the pipeline's writer needs.
        geo_tracks: name -> ``formats.track_io.GeoTrack`` (WGS-84) of estimates that are
            geo-referenced; the result MCAP carries each as a ``NavSatFix`` stream too.
        degraded: why the result should not be trusted as it is, though the run finished (e.g.
            most scans unusable, a fallback used where the log had data): manifest ``status``
            ``degraded``, a warning on the terminal, exit 0.
        extra_streams: further message streams for ``result.mcap`` (each an iterable of
            ``(t_ns, topic, msgtype, fields)``, ``formats.result_mcap.write_result_mcap``), e.g.
            the lines pipeline's scans and MarkerArray line strips with ``--export-mcap``.
        failed: why the result is no result (e.g. no scan was usable): the outputs are written
            for inspection with ``status`` ``degraded``, then the run ends with this message and
            exit 3.
    """

    trajectories: dict[str, Trajectory]
    world_frame: str
    counts: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    manifest: dict[str, Any] = field(default_factory=dict)
    data: Any = None
    degraded: list[str] = field(default_factory=list)
    failed: str | None = None
    geo_tracks: dict[str, Any] = field(default_factory=dict)
    extra_streams: list[Any] = field(default_factory=list)


class Runner(Protocol):
    """A pipeline fed one message at a time, in time order.

    ``roles_read``: the roles it wants fed (a subset of ``RunContext.roles``; e.g. the ICP
    pipeline reads ``/odom`` only when it is the odometry source). ``feed`` returns False for a
    message it could not use (the driver counts it as rejected) and raises ``DataError`` for bad
    values (``--skip-bad`` skips and counts them). ``result`` may be called after an error part
    way: it returns what was computed until then (``PipelineError`` if nothing). ``close`` frees
    what the runner holds (worker processes) and is called on every way out.
    """

    roles_read: tuple[str, ...]

    def feed(self, role: str, t_ns: int, record: Any) -> bool: ...

    def result(self) -> RunResult: ...

    def close(self) -> None: ...


class RunnerAdapter:
    """A :class:`Runner` around a pipeline's own run object: ``feed`` and ``close`` pass through,
    ``roles_read`` is the run's; a subclass builds :meth:`result` from ``run.result()``."""

    def __init__(self, run: Any) -> None:
        self.run = run
        self.roles_read: tuple[str, ...] = tuple(run.roles_read)

    def feed(self, role: str, t_ns: int, record: Any) -> bool:
        return bool(self.run.feed(role, t_ns, record))

    def close(self) -> None:
        self.run.close()

    def result(self) -> RunResult:
        raise NotImplementedError


def _load(target: Any) -> Any:
    """``"module:attribute"`` imported, or the object itself (a class or function given directly)."""
    if not isinstance(target, str):
        return target
    module, attr = target.split(":")
    return getattr(importlib.import_module(module), attr)


def names() -> list[str]:
    """The registered pipeline names, in registry order."""
    return list(PIPELINES)


def register(spec: PipelineSpec) -> None:
    """Add (or replace) a pipeline at run time, e.g. a plug-in or a test's own pipeline."""
    PIPELINES[spec.name] = spec


def get(name: str) -> PipelineSpec:
    """The spec of pipeline ``name`` (``ConfigError`` naming the known ones otherwise)."""
    if name not in PIPELINES:
        raise ConfigError(f"unknown pipeline {name!r}; known: {', '.join(PIPELINES)}")
    entry = PIPELINES[name]
    spec = _load(entry) if isinstance(entry, str) else entry
    if not isinstance(spec, PipelineSpec) or spec.name != name:
        raise TypeError(f"{entry} is not the PipelineSpec of {name!r}")
    return spec


def specs() -> list[PipelineSpec]:
    return [get(n) for n in PIPELINES]
