"""``scanloc pipelines``: the registered pipelines, what they read and the options they take."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from pipelines import registry
from scanloc_cli.options import PipelineChoice


def describe(spec: registry.PipelineSpec) -> dict[str, Any]:
    """The ``--json`` document of one pipeline."""
    return {
        "name": spec.name,
        "description": spec.description,
        "requires": [{"input": n.label, "roles": list(n.roles), "what": n.what,
                      "waiver": n.waiver} for n in spec.requires],
        "accepts": list(spec.accepts),
        "reads": spec.topics_help,
        "options": [{"flag": o.flag, "kind": o.kind, "choices": list(o.choices),
                     "default": o.default, "help": o.help} for o in spec.options],
        "presets": list(spec.presets),
    }


@click.command("pipelines")
@click.argument("name", required=False, type=PipelineChoice(), metavar="[NAME]")
@click.option("--log", "log_path", type=click.Path(path_type=Path),
              help="Also show which topic of this log each role would take.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
def pipelines(name: str | None, log_path: Path | None, as_json: bool) -> None:
    """List the pipelines `scanloc run --pipeline` accepts (or one, NAME): the inputs each
    needs, the roles it reads when present, its options and presets."""
    specs = [registry.get(name)] if name else registry.specs()
    docs = [describe(s) for s in specs]
    if log_path is not None:
        from formats.logreader import open_log
        from formats.roles import assign_all

        with open_log(log_path) as log:
            for spec, doc in zip(specs, docs):
                found = assign_all(log, {}, spec.roles)
                doc["topics"] = {k: a.topic for k, a in found.items()}
                doc["runnable"] = all(any(found[r].topic for r in n.roles) for n in spec.requires)
    if as_json:
        click.echo(json.dumps(docs if name is None else docs[0], indent=2))
        return
    for doc in docs:
        click.echo(f"{doc['name']}: {doc['description']}")
        for need in doc["requires"]:
            click.echo(f"  needs {need['input']}: {need['what']} (role {' or '.join(need['roles'])})"
                       + (f"; without it: --set {need['waiver']}" if need["waiver"] else ""))
        click.echo(f"  reads when present: {', '.join(doc['accepts'])}")
        click.echo(f"  {doc['reads']}")
        for o in doc["options"]:
            default = f" (default {o['default']})" if o["kind"] == "choice" else ""
            click.echo(f"  {o['flag']}: {o['help']}{default}")
        click.echo(f"  presets: {', '.join(doc['presets'])}")
        if "topics" in doc:
            click.echo(f"  in {log_path} ({'runnable' if doc['runnable'] else 'NOT runnable'}):")
            for role, topic in doc["topics"].items():
                click.echo(f"    {role:<15} {topic or '-'}")
        click.echo()
