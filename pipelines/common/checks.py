"""Validation of configuration dataclasses: a table of :class:`Rule` per class, applied in its
``__post_init__`` by :func:`check_fields`, so a bad value is refused where it enters (a
``ConfigError`` naming the dotted key) and never travels into NumPy or a worker process.

Every field of a checked dataclass must have a rule (a new field without one fails at once).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import reprlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Rule:
    """What one config field must hold; :func:`check_fields` applies a table of them.

    ``kind``: ``"int"`` (an integer, not a bool), ``"number"`` (finite), ``"choice"`` (one of
    ``choices``, same type), ``"vector"`` (``size`` finite numbers), ``"text"`` (non-blank),
    ``"bool"`` or ``"config"`` (an instance of ``cls``). Bounds ``ge``/``gt``/``le``/``lt``
    apply to numbers; ``also`` lists integers accepted outside them (``-1`` = all cores);
    ``optional``: ``None`` is accepted too; ``note`` says, after the bounds a value broke, why
    they are what they are.
    """

    kind: str
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    also: tuple[int, ...] = ()
    choices: tuple[Any, ...] = ()
    size: int = 0
    optional: bool = False
    cls: type | None = None
    note: str = ""

    def bounds(self) -> str:
        lo = f"[{self.ge:g}" if self.ge is not None else f"({self.gt:g}" if self.gt is not None else None
        hi = f"{self.le:g}]" if self.le is not None else f"{self.lt:g})" if self.lt is not None else None
        if lo and hi:
            text = f"in {lo}, {hi}"
        elif lo:
            text = (">= " if lo[0] == "[" else "> ") + lo[1:]
        elif hi:
            text = ("<= " if hi[-1] == "]" else "< ") + hi[:-1]
        else:
            text = "finite"
        return " or ".join([*map(str, self.also), text])


def integer(**kw: Any) -> Rule:
    return Rule("int", **kw)


def number(**kw: Any) -> Rule:
    return Rule("number", **kw)


def choice(*values: Any) -> Rule:
    return Rule("choice", choices=values)


def vector(size: int) -> Rule:
    return Rule("vector", size=size)


def signs(size: int) -> Rule:
    """``size`` values, each 1 or −1 (e.g. the wheels' count directions)."""
    return Rule("vector", size=size, choices=(1, -1))


def optional(rule: Rule) -> Rule:
    return dataclasses.replace(rule, optional=True)


def config_error(key: str, reason: str) -> Exception:
    """``ConfigError("KEY: reason")`` carrying ``key`` and ``reason`` (``formats.config_io``
    rewords it with the file or ``--set`` item the value came from)."""
    from formats.errors import ConfigError

    err = ConfigError(f"{key}: {reason}")
    err.key = key  # type: ignore[attr-defined]
    err.reason = reason  # type: ignore[attr-defined]
    return err


def check_intrinsics(key: str, value: Any) -> None:
    """A pinhole ``(fx, fy, cx, cy)`` already checked as ``optional(vector(4))``: fx and fy must
    be positive (``ConfigError`` naming ``key``)."""
    if value is not None and not min(value[:2]) > 0:
        raise config_error(key, f"fx and fy must be > 0, got {list(value)}")


def _show(value: Any) -> str:
    return reprlib.repr(value)  # short, also for a huge value


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _finite(value: Any) -> bool:
    """Finite as a float (a huge integer is not: it would overflow NumPy's float64)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _words(values: tuple[Any, ...]) -> str:
    shown = [repr(v) for v in values]
    return shown[0] if len(shown) == 1 else ", ".join(shown[:-1]) + " or " + shown[-1]


def check(key: str, value: Any, rule: Rule) -> None:
    """Raise ``ConfigError("KEY: must be ..., got VALUE")`` unless ``value`` obeys ``rule``."""
    if rule.optional and value is None:
        return
    none = " or none" if rule.optional else ""
    note = f" ({rule.note})" if rule.note else ""  # says why the bounds are what they are

    def fail(reason: str, why: str = "") -> None:
        raise config_error(key, f"{reason}{none}{why}, got {_show(value)}")

    kind = rule.kind
    if kind == "choice":
        if not any(type(value) is type(c) and value == c for c in rule.choices):
            fail(f"expected {_words(rule.choices)}")
    elif kind == "bool":
        if not isinstance(value, bool):
            fail("expected true or false")
    elif kind == "text":
        if not isinstance(value, str) or not value.strip():
            fail("must be a non-empty string")
    elif kind == "config":
        if rule.cls is None or not isinstance(value, rule.cls):
            fail(f"expected a table of {rule.cls.__name__ if rule.cls else '?'} keys")
    elif kind == "vector":
        if not isinstance(value, (tuple, list)) or len(value) != rule.size \
                or not all(_is_number(v) and _finite(v) for v in value):
            fail(f"expected {rule.size} finite numbers")
        if rule.choices and not all(v in rule.choices for v in value):
            fail(f"expected {rule.size} values, each {_words(rule.choices)}")
    else:
        if kind == "int" and not _is_int(value):
            fail("must be an integer")
        if kind == "number" and not _is_number(value):
            fail("must be a number")
        if kind == "number" and not _finite(value):
            fail("must be finite")
        if value in rule.also:
            return
        if ((rule.ge is not None and not value >= rule.ge) or (rule.gt is not None and not value > rule.gt)
                or (rule.le is not None and not value <= rule.le)
                or (rule.lt is not None and not value < rule.lt)):
            fail(f"must be {rule.bounds()}", note)


def check_fields(config: Any, rules: Mapping[str, Rule], prefix: str = "") -> None:
    """:func:`check` every field of the dataclass ``config`` against ``rules`` (one per field;
    a field without a rule is a bug, raised as ``TypeError``)."""
    names = [f.name for f in dataclasses.fields(config)]
    missing = [n for n in names if n not in rules]
    if missing:
        raise TypeError(f"{type(config).__name__}: no validation rule for {', '.join(missing)}")
    for name in names:
        check(prefix + name, getattr(config, name), rules[name])


@dataclass(frozen=True)
class Limit:
    """Allowed values of a numeric option: ``lo`` / ``hi`` bounds (``None``: unbounded).

    Every numeric option must also be finite; a :class:`Limit` narrows that further.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def ok(self, x: float) -> bool:
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        return not (self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi))

    def describe(self) -> str:
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.lo is None:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        return (f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}"
                f"{')' if self.hi_open else ']'}")
