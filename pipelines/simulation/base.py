"""The contract every simulated scenario fulfils.

A scenario is pure computation: it yields time-ordered ``(topic, log_ns, record)``
tuples (records from :mod:`formats.records`) and returns side files (e.g. a prior
map as a :class:`PlyMap`) for the CLI to write. It never touches the file system, so the
same seed always gives the same messages and thus the same bytes on disk.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar

import numpy as np

from formats.errors import ConfigError

T = TypeVar("T")


@dataclass(frozen=True)
class PlyMap:
    """A point-cloud map side file: world-frame points with unit normals.

    Attributes:
        points: ``(N, 3)`` float64, metres, world frame.
        normals: ``(N, 3)`` float64, unit length.
    """

    points: np.ndarray
    normals: np.ndarray


@dataclass(frozen=True)
class SimulatedLog:
    """What a scenario produces.

    Attributes:
        messages: lazily generated ``(topic, log_ns, record)`` in non-decreasing
            ``log_ns``; generating it must not hold the whole log in memory.
        side_files: file suffix -> value; the CLI writes each beside the log as
            ``<log stem><suffix>`` and serialises it by the suffix's extension:
            ``".map.ply"`` -> :class:`PlyMap` (binary PLY with normals),
            ``".json"`` -> a JSON-serialisable value. Keeps scenarios free of I/O.
        truth: scenario-specific exact ground truth for tests (e.g. segments,
            landmark positions, commanded wheel speeds); never written to the log.
    """

    messages: Iterator[tuple[str, int, Any]]
    side_files: dict[str, Any] = field(default_factory=dict)
    truth: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    """A named scenario: ``make(seed, duration_s, **options)`` builds a :class:`SimulatedLog`.

    ``description`` is what ``scanloc simulate --list`` prints: world, trajectory,
    sensors with rates and noise, and what the scenario tests.
    """

    name: str
    summary: str
    description: str
    default_duration_s: float
    make: Callable[..., SimulatedLog]


SCENARIOS: dict[str, Scenario] = {}


def register(scenario: Scenario) -> Scenario:
    if scenario.name in SCENARIOS:
        raise ValueError(f"scenario {scenario.name!r} registered twice")
    SCENARIOS[scenario.name] = scenario
    return scenario


def parse_options(cls: type[T], options: dict[str, Any], *, scenario: str) -> T:
    """Build the frozen options dataclass ``cls`` from ``options``.

    Values may be given typed or as strings (``--set key=value`` on the command
    line); strings are converted to the field's type (``int``, ``float``, ``bool``
    as ``true/false/1/0``, ``str``).

    Raises:
        ConfigError: unknown key (the message lists the known ones) or a value that
            does not convert.
    """
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    values: dict[str, Any] = {}
    for key, raw in options.items():
        if key not in known:
            raise ConfigError(f"scenario {scenario}: unknown option {key!r}; "
                              f"known: {', '.join(sorted(known))}")
        default = getattr(cls(), key)
        values[key] = _convert(raw, type(default), scenario, key)
    return cls(**values)


def _convert(raw: Any, kind: type, scenario: str, key: str) -> Any:
    if not isinstance(raw, str) or kind is str:
        return raw
    try:
        if kind is bool:
            if raw.lower() not in ("true", "false", "1", "0"):
                raise ValueError(raw)
            return raw.lower() in ("true", "1")
        return kind(raw)
    except ValueError as err:
        raise ConfigError(f"scenario {scenario}: option {key}={raw!r}: expected "
                          f"{kind.__name__}") from err
