"""``scanloc simulate``: write a synthetic log with exact ground truth, plus its side files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from formats.errors import UsageError
from formats.sidefiles import side_file_path

LOG_SUFFIXES = {".mcap": "mcap", ".bag": "ros1"}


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


def simulate_to(name: str, out: Path, *, fmt: str, seed: int, duration_s: float | None,
                options: dict[str, Any], ros2_storage: str = "mcap",
                show_progress: bool = False) -> tuple[int, list[Path]]:
    """Generate scenario ``name`` into ``out`` and its side files; returns (messages, side paths).

    Raises:
        UsageError: unknown scenario (the message lists the known ones), bad duration.
        ConfigError: unknown or malformed scenario option.
    """
    from formats.logwriter import LogWriter
    from pipelines.simulation.scenarios import all_scenarios
    from scanloc_cli.progress import progress

    scenarios = all_scenarios()
    if name not in scenarios:
        raise UsageError(f"unknown scenario {name!r}; available: {', '.join(scenarios)}")
    if duration_s is not None and not duration_s > 0:
        raise UsageError(f"--duration {duration_s}: must be > 0 seconds")
    log = scenarios[name].make(seed, duration_s, **options)
    n = 0
    messages = progress(log.messages, desc=f"simulate {name}", unit="msg") if show_progress \
        else log.messages
    with LogWriter(out, fmt=fmt, ros2_storage=ros2_storage) as writer:  # type: ignore[arg-type]
        for topic, t_ns, record in messages:
            writer.write(topic, record, t_ns)
            n += 1
    side = []
    for suffix, value in sorted(log.side_files.items()):
        path = side_file_path(out, suffix)
        write_side_file(path, value)
        side.append(path)
    return n, side


@click.command()
@click.argument("scenario", required=False)
@click.option("--out", "out", type=click.Path(path_type=Path),
              help="Log to write: file for mcap/ros1, folder for ros2.")
@click.option("--format", "fmt", type=click.Choice(["mcap", "ros1", "ros2"]), default=None,
              help="Log format [default: by suffix: .mcap -> mcap, .bag -> ros1, else ros2].")
@click.option("--ros2-storage", type=click.Choice(["mcap", "sqlite3"]), default="mcap",
              show_default=True, help="Storage plugin of a ROS 2 bag.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("--duration", "duration_s", type=float, default=None,
              help="Seconds to simulate [default: the scenario's].")
@click.option("--depth-as", type=click.Choice(["image", "points"]), default=None,
              help="Kinect scenarios: 16UC1 image + camera_info, or organized PointCloud2.")
@click.option("--depth-size", default=None, metavar="WxH",
              help="Kinect scenarios: depth resolution, e.g. 160x120 (FOV unchanged).")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Scenario option (repeatable); see --list for each scenario's options.")
@click.option("--list", "list_", is_flag=True, help="Describe every scenario and exit.")
@click.pass_context
def simulate(ctx: click.Context, scenario: str | None, out: Path | None, fmt: str | None,
             ros2_storage: str, seed: int, duration_s: float | None, depth_as: str | None,
             depth_size: str | None, sets: tuple[str, ...], list_: bool) -> None:
    """Write a simulated log of SCENARIO with exact ground truth (see --list).

    Side files (e.g. the prior map) go beside the log as <stem><suffix>:
    kinect-line.mcap -> kinect-line.map.ply. Same seed and options give the same bytes.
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
    fmt = fmt or LOG_SUFFIXES.get(out.suffix, "ros2")
    n, side = simulate_to(scenario, out, fmt=fmt, seed=seed, duration_s=duration_s,
                          options=options, ros2_storage=ros2_storage, show_progress=True)
    if not quiet:
        click.echo(f"wrote {out} ({fmt}, {n} messages)")
        for path in side:
            click.echo(f"wrote {path}")
