"""Click options shared by every command that reads a log (``run``, ``info``, ``eval``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import click

from pipelines import registry
from pipelines.common.checks import Limit

F = TypeVar("F", bound=Callable[..., Any])


def parse_topic_overrides(ctx: click.Context | None, param: click.Parameter | None,
                          values: tuple[str, ...]) -> dict[str, str]:
    """``("odom=/wheel/odom", ...)`` -> ``{"odom": "/wheel/odom"}``; bad syntax -> BadParameter."""
    out: dict[str, str] = {}
    for item in values:
        role, sep, topic = item.partition("=")
        role, topic = role.strip(), topic.strip()
        if not sep or not role or not topic:
            raise click.BadParameter(f"{item!r}: expected ROLE=/topic", ctx=ctx, param=param)
        if role in out and out[role] != topic:
            raise click.BadParameter(f"role {role!r} given twice ({out[role]}, {topic})",
                                     ctx=ctx, param=param)
        out[role] = topic
    return out


def log_options(fn: F) -> F:
    """Add ``--topic ROLE=/name`` (repeatable), ``--time-source`` and ``--skip-bad``."""
    fn = click.option("--skip-bad", is_flag=True,
                      help="Skip and count undecodable or invalid messages instead of failing.")(fn)
    fn = click.option("--time-source", type=click.Choice(["header", "log"]), default="header",
                      show_default=True,
                      help="Message time: header stamps (zero stamps fall back to log "
                           "time) or the log's receive time.")(fn)
    fn = click.option("--topic", "topic_overrides", multiple=True, metavar="ROLE=/name",
                      callback=parse_topic_overrides,
                      help="Use this topic for a role (repeatable), e.g. --topic odom=/odom.")(fn)
    return fn


def open_log_kwargs(params: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments for :func:`formats.logreader.open_log` from a command's params."""
    return {
        "topic_overrides": dict(params.get("topic_overrides") or {}),
        "time_source": params.get("time_source", "header"),
        "skip_bad": bool(params.get("skip_bad", False)),
    }


class PipelineChoice(click.ParamType):
    """``--pipeline NAME``, checked against the registry when parsed (plug-ins included)."""

    name = "pipeline"

    def get_metavar(self, param: click.Parameter, *args: Any, **kwargs: Any) -> str:
        return "[" + "|".join(registry.names()) + "]"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> str:
        if value not in registry.names():
            self.fail(f"{value!r} is not a pipeline; choose from {', '.join(registry.names())}",
                      param, ctx)
        return str(value)


class FiniteFloat(click.ParamType):
    """A float flag that must be finite (no ``nan``/``inf``), optionally within bounds.

    ``lo`` / ``hi`` bound the value (``lo_open`` / ``hi_open``: the bound itself excluded).
    Bad input is a one-line usage error naming the flag (exit 2).
    """

    name = "float"

    def __init__(self, lo: float | None = None, hi: float | None = None, *,
                 lo_open: bool = False, hi_open: bool = False) -> None:
        self.limit = Limit(lo, hi, lo_open, hi_open)

    def get_metavar(self, param: click.Parameter, *args: object, **kwargs: object) -> str:
        return "FLOAT"

    def convert(self, value: object, param: click.Parameter | None,
                ctx: click.Context | None) -> float:
        if isinstance(value, float) and math.isfinite(value) and self.limit.ok(value):
            return value
        try:
            x = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(x):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if not self.limit.ok(x):
            self.fail(f"{value!r} must be {self.limit.describe()}", param, ctx)
        return x
