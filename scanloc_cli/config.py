"""``scanloc config``: show the resolved parameters of a pipeline."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from formats.config_io import build_config, dump_config, load_config_file, parse_set_option
from pipelines import registry
from scanloc_cli.options import PipelineChoice


def resolve_config(pipeline: str, config_file: Path | None, sets: tuple[str, ...],
                   preset: str = "default") -> Any:
    """The pipeline's config: preset, then the file's keys, then ``--set`` overrides."""
    spec = registry.get(pipeline)
    base = spec.make_config(preset)
    cls = spec.config_class()
    if config_file is not None:
        base = build_config(cls, load_config_file(config_file), base=base)
    return build_config(cls, parse_set_option(sets), base=base)


@click.group()
def config() -> None:
    """Inspect pipeline configurations."""


@config.command("show")
@click.argument("pipeline", type=PipelineChoice(), metavar="PIPELINE")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="TOML/YAML/JSON file of overrides.")
@click.option("--preset", default="default", show_default=True, help="Starting parameter set (e.g. 'paper').")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="Override one key (repeatable).")
@click.option("--format", "fmt", type=click.Choice(["toml", "yaml", "json"]), default="toml", show_default=True)
def show(pipeline: str, config_file: Path | None, preset: str, sets: tuple[str, ...], fmt: str) -> None:
    """Print the fully resolved configuration of PIPELINE (loadable again with --config).

    PIPELINE is one of the registered pipelines (`scanloc pipelines` lists them).
    """
    click.echo(dump_config(resolve_config(pipeline, config_file, sets, preset), fmt), nl=False)
