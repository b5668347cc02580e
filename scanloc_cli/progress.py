"""Progress bars: shown on an interactive terminal, silent in CI, pipes and with --quiet."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

import click
from tqdm import tqdm

T = TypeVar("T")


def progress_enabled() -> bool:
    ctx = click.get_current_context(silent=True)
    quiet = bool(ctx and ctx.find_root().obj and ctx.find_root().obj.get("quiet"))
    return not quiet and sys.stderr.isatty() and not os.environ.get("CI")


def progress(items: Iterable[T], *, desc: str, total: int | None = None, unit: str = "msg") -> Iterator[T]:
    """Wrap ``items`` in a tqdm bar on stderr when a person is watching."""
    yield from tqdm(items, desc=desc, total=total, unit=unit, disable=not progress_enabled(),
                    file=sys.stderr, dynamic_ncols=True, leave=False)
