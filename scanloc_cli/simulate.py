"""``scanloc simulate``: write a synthetic log with exact ground truth, plus its side files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from formats.errors import UsageError
from formats.sidefiles import side_file_path
from pipelines.simulation.base import MAX_DURATION_S
from scanloc_cli.options import FiniteFloat

LOG_SUFFIXES = {".mcap": "mcap", ".bag": "ros1"}
FORMAT_SUFFIX = {fmt: suffix for suffix, fmt in LOG_SUFFIXES.items()}  # ros2: a folder


def write_side_file(path: Path, value: Any) -> None:
    """Serialise a scenario side file by its suffix (``.ply`` map, ``.json``, raw bytes)."""
    from formats.atomic import atomic_write_bytes
    from formats.jsonio import write_json
    from formats.pointcloud_io import write_ply
    from pipelines.simulation.base import PlyMap

    if path.suffix == ".ply" and isinstance(value, PlyMap):
        write_ply(path, value.points, value.normals)
    elif path.suffix == ".json":
        write_json(path, value)
    elif isinstance(value, bytes):
        atomic_write_bytes(path, value)
    else:
        raise TypeError(f"side file {path.name}: cannot write a {type(value).__name__}")


def _parse_sets(pairs: tuple[str, ...]) -> dict[str, str]:
    options: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--set {pair!r}: expected key=value")
        options[key.strip()] = value.strip()
    return options


def format_for(out: Path, fmt: str | None) -> str:
    """The log format of ``--out``: ``fmt`` if given, else by suffix (.mcap, .bag, else ros2)."""
    return fmt or LOG_SUFFIXES.get(out.suffix, "ros2")


def check_log_name(out: Path, fmt: str) -> None:
    """Refuse an ``--out`` whose name disagrees with the log format.

    ``mcap`` logs end in ``.mcap``, ``ros1`` bags in ``.bag`` (the reader requires it), and a
    ``ros2`` bag is a folder whose name ends in neither; ``.MCAP`` / ``.BAG`` are refused
    (the side files and the reader only know the lower-case suffixes).

    Raises:
        UsageError: naming ``--out`` and the suffix it needs.
    """
    if out.name in ("", ".", ".."):
        raise UsageError(f"--out {out}: needs a file or folder name")
    suffix = out.suffix
    if suffix.lower() in LOG_SUFFIXES and suffix not in LOG_SUFFIXES:
        raise UsageError(f"--out {out}: write the suffix in lower case "
                         f"({suffix.lower()}): scanloc reads and names side files by it")
    if fmt in FORMAT_SUFFIX and suffix != FORMAT_SUFFIX[fmt]:
        raise UsageError(f"--out {out}: a {fmt} log must be named *{FORMAT_SUFFIX[fmt]}, not "
                         f"{'*' + suffix if suffix else 'without a suffix'} (without --format "
                         "the format follows the suffix: .mcap -> mcap, .bag -> ros1, "
                         "else ros2)")
    if fmt == "ros2" and suffix in LOG_SUFFIXES:
        raise UsageError(f"--out {out}: a ros2 bag is a folder, its name must not end in "
                         f"{suffix} (that names a {LOG_SUFFIXES[suffix]} log)")


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink() and next(path.iterdir(), None) is None


def check_outputs(out: Path, fmt: str, side: list[Path], *, force: bool) -> None:
    """Refuse to write over anything unless ``force``; refuse what even ``force`` won't replace.

    The log (``out``: a file for mcap/ros1, a folder for ros2) and every side file count
    as outputs. An existing empty folder at ``out`` is not an output. With ``force`` an
    existing log file, an existing ROS 2 bag folder (it holds ``metadata.yaml``) and
    existing side files are replaced; a file where a folder goes (or the reverse), a
    non-empty folder that is not a ROS 2 bag and a folder where a side file goes are
    always refused, so no folder tree is ever deleted by mistake.

    Raises:
        UsageError: naming the path (exit 2).
    """
    import os

    anc = out.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise UsageError(f"--out {out}: {anc} is not a folder")
    existing: list[str] = []
    if os.path.lexists(out) and not _is_empty_dir(out):
        folder = out.is_dir()
        if fmt == "ros2" and not folder:
            raise UsageError(f"--out {out}: is a file, a ros2 bag is a folder; remove it or "
                             "choose another --out")
        if fmt != "ros2" and folder:
            raise UsageError(f"--out {out}: is a folder, a {fmt} log is a file; remove it or "
                             "choose another --out")
        if folder and not (out / "metadata.yaml").is_file():
            raise UsageError(f"--out {out}: is a non-empty folder that is not a ROS 2 bag; "
                             "not replacing it (not even with --force)")
        existing.append(str(out))
    for path in side:
        if path.is_dir():
            raise UsageError(f"{path}: is a folder, --out {out} writes its side file there; "
                             "remove it or choose another --out")
        if os.path.lexists(path):
            existing.append(str(path))
    if existing and not force:
        raise UsageError(f"--out {out}: would replace {', '.join(existing)}; pass --force to "
                         "replace")


def simulate_to(name: str, out: Path, *, fmt: str, seed: int, duration_s: float | None,
                options: dict[str, Any], ros2_storage: str = "mcap",
                show_progress: bool = False, force: bool = True) -> tuple[int, list[Path]]:
    """Generate scenario ``name`` into ``out`` and its side files; returns (messages, side paths).

    Everything is checked before anything is written: the scenario, the options (values
    and the size of the log, see ``docs/simulate.md``, "Limits"), the name of ``out``
    against ``fmt`` (:func:`check_log_name`) and what would be replaced
    (:func:`check_outputs`; ``force=False`` refuses to replace an existing log or side file,
    ``scanloc simulate`` without ``--force``).

    Raises:
        UsageError: unknown scenario (the message lists the known ones), bad seed or
            duration, ``out`` not matching ``fmt``, an output that exists (without
            ``force``) or cannot be written.
        ConfigError: unknown or malformed scenario option, a log above the size limits.
    """
    import math

    from formats.logwriter import LogWriter
    from pipelines.simulation.scenarios import all_scenarios
    from scanloc_cli.progress import progress

    scenarios = all_scenarios()
    if name not in scenarios:
        raise UsageError(f"unknown scenario {name!r}; available: {', '.join(scenarios)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UsageError(f"--seed {seed!r}: must be an integer >= 0")
    if duration_s is not None and not (math.isfinite(duration_s)
                                       and 0 < duration_s <= MAX_DURATION_S):
        raise UsageError(f"--duration {duration_s}: must be a finite number of seconds in "
                         f"(0, {MAX_DURATION_S:g}]")
    if fmt not in FORMAT_SUFFIX and fmt != "ros2":
        raise UsageError(f"--format {fmt!r}: expected mcap, ros1 or ros2")
    check_log_name(out, fmt)
    log = scenarios[name].make(seed, duration_s, **options)
    side = [side_file_path(out, suffix) for suffix in sorted(log.side_files)]
    check_outputs(out, fmt, side, force=force)
    n = 0
    messages = progress(log.messages, desc=f"simulate {name}", unit="msg") if show_progress \
        else log.messages
    try:
        with LogWriter(out, fmt=fmt, ros2_storage=ros2_storage) as writer:  # type: ignore[arg-type]
            for topic, t_ns, record in messages:
                writer.write(topic, record, t_ns)
                n += 1
        for suffix, path in zip(sorted(log.side_files), side):
            write_side_file(path, log.side_files[suffix])
    except OSError as err:  # the output location: missing permission, disk full, ...
        where = err.filename or out
        raise UsageError(f"--out {out}: cannot write {where}: {err.strerror or err}") from err
    return n, side


@click.command()
@click.argument("scenario", required=False)
@click.option("--out", "out", type=click.Path(path_type=Path),
              help="Log to write: file for mcap/ros1, folder for ros2.")
@click.option("--format", "fmt", type=click.Choice(["mcap", "ros1", "ros2"]), default=None,
              help="Log format [default: by suffix: .mcap -> mcap, .bag -> ros1, else ros2].")
@click.option("--ros2-storage", type=click.Choice(["mcap", "sqlite3"]), default="mcap",
              show_default=True, help="Storage plugin of a ROS 2 bag.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Random seed (>= 0).")
@click.option("--duration", "duration_s", type=FiniteFloat(0.0, MAX_DURATION_S, lo_open=True),
              default=None, help="Seconds to simulate, at most 1e6 [default: the scenario's].")
@click.option("--depth-as", type=click.Choice(["image", "points"]), default=None,
              help="Kinect scenarios: 16UC1 image + camera_info, or organized PointCloud2.")
@click.option("--depth-size", default=None, metavar="WxH",
              help="Kinect scenarios: depth resolution, e.g. 160x120 (FOV unchanged).")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Scenario option (repeatable); see --list for each scenario's options.")
@click.option("--force", is_flag=True,
              help="Replace an existing log at --out (file, or ROS 2 bag folder) and its side "
                   "files; without it they are never overwritten.")
@click.option("--list", "list_", is_flag=True, help="Describe every scenario and exit.")
@click.pass_context
def simulate(ctx: click.Context, scenario: str | None, out: Path | None, fmt: str | None,
             ros2_storage: str, seed: int, duration_s: float | None, depth_as: str | None,
             depth_size: str | None, sets: tuple[str, ...], force: bool, list_: bool) -> None:
    """Write a simulated log of SCENARIO with exact ground truth (see --list).

    Side files (e.g. the prior map) go beside the log as <stem><suffix>:
    kinect-line.mcap -> kinect-line.map.ply. Same seed and options give the same bytes.

    \b
    --out names the log: *.mcap (mcap), *.bag (ros1) or a folder (ros2);
    with --format the name must agree with it. An existing log or side
    file is replaced only with --force. Logs above 10 million messages or
    16 GiB, frames above 2048x2048 pixels and maps above 10 million points
    are refused before anything is written (docs/simulate.md, "Limits").
    Exit codes: 0 written, 2 usage or configuration error, 1 internal error.
    """
    from pipelines.simulation.scenarios import all_scenarios

    quiet = bool(ctx.find_root().obj and ctx.find_root().obj.get("quiet"))
    if list_:
        for sc in all_scenarios().values():
            click.echo(f"{sc.name}: {sc.summary}\n  default duration {sc.default_duration_s:g} s")
            click.echo("".join(f"  {line}\n" for line in sc.description.splitlines()))
        return
    if scenario is None:
        raise UsageError(f"missing SCENARIO; available: {', '.join(all_scenarios())}")
    if out is None:
        raise UsageError("missing --out PATH")
    options: dict[str, Any] = _parse_sets(sets)
    if depth_as is not None:
        options["depth_as"] = depth_as
    if depth_size is not None:
        options["depth_size"] = depth_size
    fmt = format_for(out, fmt)
    n, side = simulate_to(scenario, out, fmt=fmt, seed=seed, duration_s=duration_s,
                          options=options, ros2_storage=ros2_storage, show_progress=True,
                          force=force)
    if not quiet:
        click.echo(f"wrote {out} ({fmt}, {n} messages)")
        for path in side:
            click.echo(f"wrote {path}")
