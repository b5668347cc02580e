"""The contract every simulated scenario fulfils.

A scenario is pure computation: it yields time-ordered ``(topic, log_ns, record)``
tuples (records from :mod:`formats.records`) and returns side files (e.g. a prior
map as a :class:`PlyMap`) for the CLI to write. It never touches the file system, so the
same seed always gives the same messages and thus the same bytes on disk.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, TypeVar

import numpy as np

from formats.errors import ConfigError
from pipelines.common.checks import Limit

T = TypeVar("T")

# --- bounds every scenario is checked against before it generates anything ---------------
# (documented in docs/simulate.md, "Limits"; every scenario's defaults are far below them)
MAX_DURATION_S = 1e6  # 11.6 days of simulated time
MAX_RATE_HZ = 1e9  # faster sensors would stamp several messages in the same nanosecond
MAX_MESSAGES = 10_000_000  # messages in one log
MAX_LOG_BYTES = 16 * 2**30  # message payload of one log
MAX_FRAME_PIXELS = 2048 * 2048  # pixels of one simulated image / depth frame
FRAME_WORK_BYTES_PER_PIXEL = 250  # working memory of a simulated depth frame (ray casting)
MAX_MAP_POINTS = 10_000_000  # points of a prior-map side file


FINITE = Limit()
POSITIVE = Limit(0.0, lo_open=True)
NON_NEGATIVE = Limit(0.0)
RATE = Limit(0.0, MAX_RATE_HZ, lo_open=True)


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
    opt = cls(**values)
    check_values(opt, scenario=scenario)
    return opt


def _numbers(value: Any) -> Iterator[Any]:
    """Every scalar inside ``value`` (tuples and arrays flattened); strings and bools skipped."""
    if isinstance(value, (tuple, list)):
        for item in value:
            yield from _numbers(item)
    elif isinstance(value, np.ndarray):
        if value.dtype.kind in "fiu":
            yield from value.ravel().tolist()
    elif isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        yield value


def check_values(opt: Any, *, scenario: str, prefix: str = "") -> None:
    """Refuse a non-finite number anywhere in the options dataclass ``opt`` (nested dataclasses
    too) and any value outside its field's :class:`Limit` (the class attribute ``LIMITS``,
    field name -> limit, applied to every number of a tuple field).

    Raises:
        ConfigError: naming the option (``imu_noise.gyro_noise_rads`` for nested ones).
    """
    limits: dict[str, Limit] = getattr(type(opt), "LIMITS", {})
    for f in fields(opt):
        value = getattr(opt, f.name)
        key = prefix + f.name
        if is_dataclass(value) and not isinstance(value, type):
            check_values(value, scenario=scenario, prefix=key + ".")
            continue
        limit = limits.get(f.name)
        for x in _numbers(value):
            if not math.isfinite(x):
                raise ConfigError(f"scenario {scenario}: option {key}={_show(value)}: "
                                  "must be a finite number")
            if limit is not None and not limit.ok(x):
                raise ConfigError(f"scenario {scenario}: option {key}={_show(value)}: "
                                  f"must be {limit.describe()}")


def _show(value: Any) -> str:
    if isinstance(value, tuple) and all(isinstance(x, (int, float)) for x in value):
        return ",".join(f"{x:g}" for x in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def check_run(scenario: str, seed: Any, duration_s: float) -> None:
    """Refuse a seed numpy cannot take (negative, not an int) and a duration that is not
    finite, not positive or above :data:`MAX_DURATION_S`.

    Raises:
        ConfigError: naming the seed or the duration.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"scenario {scenario}: seed {seed!r}: must be an integer >= 0")
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)
            and 0 < duration_s <= MAX_DURATION_S):
        shown = f"{duration_s:g}" if isinstance(duration_s, (int, float)) else repr(duration_s)
        raise ConfigError(f"scenario {scenario}: duration {shown} s: must be a finite "
                          f"number of seconds in (0, {MAX_DURATION_S:g}]")


def human_bytes(n: float) -> str:
    """``1536`` -> ``"1.5 KiB"``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def check_frame(scenario: str, key: str, width: int, height: int,
                work_bytes_per_pixel: int = FRAME_WORK_BYTES_PER_PIXEL) -> None:
    """Refuse an image / depth frame above :data:`MAX_FRAME_PIXELS`, naming what it would need.

    Raises:
        ConfigError: naming ``key``.
    """
    pixels = int(width) * int(height)
    if pixels > MAX_FRAME_PIXELS:
        raise ConfigError(
            f"scenario {scenario}: option {key}={width}x{height}: a frame of {pixels:,} pixels "
            f"would need ~{human_bytes(pixels * work_bytes_per_pixel)} of memory to simulate, "
            f"above the limit of {MAX_FRAME_PIXELS:,} pixels a frame (2048x2048)")


@dataclass(frozen=True)
class Stream:
    """What one topic of a scenario would write: ``count`` messages of ``bytes_each``.

    ``why`` says where the count comes from (e.g. ``"mocap_rate_hz=120 for 14 s"``).
    """

    topic: str
    count: int
    bytes_each: int
    why: str = ""


def check_budget(scenario: str, streams: list[Stream]) -> None:
    """Refuse, before anything is generated, a log above :data:`MAX_MESSAGES` messages or
    :data:`MAX_LOG_BYTES` of message payload; the message names the size it would need and
    the stream that dominates it.

    Raises:
        ConfigError: the log would be too large.
    """
    total = sum(s.count for s in streams)
    size = sum(s.count * s.bytes_each for s in streams)

    def why(s: Stream) -> str:
        return f" ({s.why})" if s.why else ""

    if total > MAX_MESSAGES:
        big = max(streams, key=lambda s: s.count)
        raise ConfigError(f"scenario {scenario}: the log would hold {total:,} messages "
                          f"({big.topic}: {big.count:,}{why(big)}), above the limit of "
                          f"{MAX_MESSAGES:,}; lower the rates or --duration")
    if size > MAX_LOG_BYTES:
        big = max(streams, key=lambda s: s.count * s.bytes_each)
        raise ConfigError(f"scenario {scenario}: the log would need ~{human_bytes(size)} of "
                          f"messages ({big.topic}: {big.count:,} of "
                          f"{human_bytes(big.bytes_each)}{why(big)}), above the limit of "
                          f"{human_bytes(MAX_LOG_BYTES)}; lower the rates, the image size or "
                          "--duration")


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
