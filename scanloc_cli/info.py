"""``scanloc info LOG``: topics, rates and the roles scanloc would assign."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from formats.errors import LogFormatError
from formats.logreader import Log, open_log
from formats.roles import ROLES, assign_all
from scanloc_cli.options import log_options, open_log_kwargs


def _rate_hz(count: int, first: int | None, last: int | None) -> float | None:
    if count < 2 or first is None or last is None or last <= first:
        return None
    return (count - 1) / ((last - first) * 1e-9)


def summarize(log: Log) -> dict[str, Any]:
    """The ``--json`` document (keys documented in docs/formats.md)."""
    topics = []
    for t in log.topics:
        duration = (t.last_log_ns - t.first_log_ns) * 1e-9 if t.first_log_ns is not None \
            and t.last_log_ns is not None else None
        topics.append({"name": t.name, "type": t.msgtype, "count": t.count,
                       "rate_hz": _rate_hz(t.count, t.first_log_ns, t.last_log_ns),
                       "first_log_ns": t.first_log_ns, "last_log_ns": t.last_log_ns,
                       "duration_s": duration})
    firsts = [t.first_log_ns for t in log.topics if t.first_log_ns is not None]
    lasts = [t.last_log_ns for t in log.topics if t.last_log_ns is not None]
    roles = {name: {"topic": a.topic, "candidates": list(a.candidates), "note": a.note}
             for name, a in assign_all(log, log.topic_overrides, tuple(ROLES)).items()}
    return {
        "path": str(log.path),
        "format": log.format,
        "message_count": sum(t.count for t in log.topics),
        "first_log_ns": min(firsts) if firsts else None,
        "last_log_ns": max(lasts) if lasts else None,
        "duration_s": (max(lasts) - min(firsts)) * 1e-9 if firsts else None,
        "topics": topics,
        "roles": roles,
    }


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _table(doc: dict[str, Any]) -> str:
    lines = [f"{doc['path']}  ({doc['format']}, {doc['message_count']} messages, "
             f"{_fmt(doc['duration_s'], '.3f')} s)", ""]
    header = ("topic", "type", "count", "rate Hz", "first stamp s", "last stamp s", "duration s")
    rows = [(t["name"], t["type"], str(t["count"]), _fmt(t["rate_hz"], ".2f"),
             _fmt(t["first_log_ns"] and t["first_log_ns"] * 1e-9, ".3f"),
             _fmt(t["last_log_ns"] and t["last_log_ns"] * 1e-9, ".3f"),
             _fmt(t["duration_s"], ".3f")) for t in doc["topics"]]
    widths = [max(len(r[i]) for r in (header, *rows)) for i in range(len(header))]
    for row in (header, *rows):
        lines.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(row, widths))).rstrip())
    lines += ["", "roles:"]
    width = max(len(k) for k in doc["roles"])
    for name, a in doc["roles"].items():
        text = a["topic"] or "-"
        if a["note"] and (a["topic"] is None and a["candidates"] or a["topic"]):
            text += f"   ({a['note']})" if a["topic"] else f"   note: {a['note']}"
        lines.append(f"  {name.ljust(width)}  {text}")
    return "\n".join(lines)


@click.command()
@click.argument("log_path", metavar="LOG", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@log_options
def info(log_path: Path, as_json: bool, **params: Any) -> None:
    """Show a log's topics (type, count, rate, time span) and the roles scanloc would assign.

    Reads only indexes and summaries, plus one message of the few topics whose
    role depends on content (image encodings, joint names).
    """
    kwargs = open_log_kwargs(params)
    with open_log(log_path, topic_overrides=kwargs["topic_overrides"]) as log:
        doc = summarize(log)
        damage = log.damage
    click.echo(json.dumps(doc, indent=2) if as_json else _table(doc))
    if damage is not None:  # the table shows the readable part; the exit code says it is damaged
        raise LogFormatError(log_path, f"damaged ({damage}); the topics above are those of "
                                       "the readable part or of the index")
