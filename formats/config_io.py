"""Configuration files (TOML, YAML or JSON) applied to a pipeline's frozen config dataclass.

A pipeline defines one frozen dataclass (possibly nesting others) whose field
defaults are the documented defaults. A file or ``--set`` overrides replace some
of them; unknown keys and values of the wrong type are errors naming the key, and —
for the mappings :func:`load_config_file` and :func:`parse_set_option` return —
the file or the ``--set KEY=VALUE`` item they came from::

    run.yaml: key 'icp.n_pair': unknown config key 'icp.n_pair'; valid keys: ...
    --set icp.delta_m=abc: key 'icp.delta_m': expected a number, got 'abc'

A float field takes every spelling Python's ``float()`` reads, also as text (YAML 1.1 reads
``1e-2`` as a string, TOML has no ``.5``); NaN is refused here, infinities are left to the
dataclass's ``__post_init__`` (which decides, per field, what a value must be). A
``ConfigError`` raised there may carry ``key`` and ``reason`` attributes (the dotted key and the
message without it) so the error can be reworded with its source.
"""

from __future__ import annotations

import dataclasses
import json
import math
import reprlib
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from formats.errors import ConfigError

C = TypeVar("C")
NONE_WORDS = ("none", "null")  # how an unset optional value is spelled in TOML (which has no null)

_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 60
_REPR.maxlong = 40
_REPR.maxlist = _REPR.maxtuple = 8
_REPR.maxdict = 4
_REPR.maxlevel = 3


def show_value(value: Any) -> str:
    """A short ``repr`` of a (possibly huge or deeply nested) value for a one-line message."""
    return _REPR.repr(value)


def _as_text(text: str, limit: int = 100) -> str:
    """``text`` as is when short and printable, else its short ``repr`` (one line)."""
    return text if len(text) <= limit and text.isprintable() else show_value(text)


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def key_error(key: str, reason: str, *, message: str | None = None) -> ConfigError:
    """``ConfigError("KEY: reason")`` (or ``message``) carrying ``key`` and ``reason``."""
    err = ConfigError(message if message is not None else f"{key}: {reason}")
    err.key = key  # type: ignore[attr-defined]
    err.reason = reason  # type: ignore[attr-defined]
    return err


class Overrides(dict):  # type: ignore[type-arg]
    """Overrides from one source (a file or the ``--set`` items): a plain nested mapping that
    also knows where it came from, so :func:`build_config` can name it in errors.

    ``source``: the file name or ``"--set"``; ``items``: dotted key -> the ``KEY=VALUE`` item
    that set it (``--set`` only).
    """

    def __init__(self, data: Mapping[str, Any] | None = None, *, source: str,
                 items: Mapping[str, str] | None = None) -> None:
        super().__init__(data or {})
        self.source = source
        self.items = dict(items or {})

    def where(self, key: str | None) -> str:
        """The file, or the ``--set KEY=VALUE`` item behind ``key`` (dotted)."""
        if key is not None:
            for k, item in self.items.items():
                if k == key or k.startswith(key + ".") or key.startswith(k + "."):
                    return f"--set {_as_text(item)}"
        if len(self.items) == 1:
            return f"--set {_as_text(next(iter(self.items.values())))}"
        return self.source


def load_config_file(path: str | Path) -> Overrides:
    """Read a ``.toml``, ``.yaml``/``.yml`` or ``.json`` file (UTF-8) into a mapping.

    Raises:
        ConfigError: unreadable file, unknown suffix, bytes that are not UTF-8 (with their
            offset), a syntax error (with its line) or a top level that is not a mapping.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".yaml", ".yml", ".json"):
        raise ConfigError(f"{path}: unknown configuration format {show_value(suffix)} "
                          "(use .toml, .yaml or .json)")
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read configuration: {err.strerror or err}") from err
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw.count(b"\n", 0, err.start) + 1
        raise ConfigError(f"{path}: not UTF-8 text: byte 0x{raw[err.start]:02x} at offset {err.start} "
                          f"(line {line}) cannot be decoded") from err
    text = text.removeprefix("\ufeff")  # a byte-order mark some editors write
    try:
        if suffix == ".toml":
            data: Any = tomllib.loads(text)
        elif suffix == ".json":
            data = json.loads(text)
        else:
            data = _load_yaml(text)
    except RecursionError as err:
        raise ConfigError(f"{path}: invalid configuration: nested too deeply") from err
    except (ValueError, yaml.YAMLError) as err:  # TOMLDecodeError, JSONDecodeError are ValueErrors
        raise ConfigError(f"{path}: invalid configuration: {_syntax_error(err, text)}") from err
    if data is None:
        return Overrides(source=str(path))
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: configuration must be a table/mapping, got {type(data).__name__}")
    return Overrides(data, source=str(path))


def _load_yaml(text: str) -> Any:
    """``yaml.safe_load``, with the errors PyYAML's constructors let escape for bad tagged
    scalars (``!!int`` with no digits: IndexError; ``!!bool x``: KeyError; ...) as ValueErrors."""
    try:
        return yaml.safe_load(text)
    except (yaml.YAMLError, RecursionError, ValueError):
        raise
    except Exception as err:
        raise ValueError(f"YAML cannot build a value ({type(err).__name__}: {err})") from err


def _syntax_error(err: Exception, text: str) -> str:
    """One line saying what is wrong and where (line/column, or byte offset)."""
    if isinstance(err, yaml.reader.ReaderError):
        offset = len(text[: err.position].encode("utf-8"))
        return f"unacceptable character #x{err.character:04x} at offset {offset}: {err.reason}"
    if isinstance(err, yaml.MarkedYAMLError):
        what = err.problem or err.context or "syntax error"
        mark = err.problem_mark or err.context_mark
        if err.context and err.problem:
            what = f"{err.context}: {err.problem}"
        what = _one_line(what)
        return what if mark is None else f"{what} (at line {mark.line + 1}, column {mark.column + 1})"
    lines = str(err).splitlines()
    first = lines[0] if lines else type(err).__name__
    if isinstance(err, tomllib.TOMLDecodeError) and first.endswith("(at end of document)"):
        first = first[: -1] + f", line {text.count(chr(10)) + 1})"
    return _one_line(first)


def parse_set_option(items: typing.Iterable[str]) -> Overrides:
    """Turn ``key.sub=value`` strings into a nested mapping; values parsed as YAML scalars."""
    out = Overrides(source="--set")
    for item in items:
        key, sep, raw = item.partition("=")
        shown = _as_text(item)
        if not sep or not key.strip():
            raise ConfigError(f"--set {shown}: expected KEY=VALUE")
        parts = key.strip().split(".")
        node: dict[str, Any] = out
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                table = ".".join(parts[: i + 1])
                raise ConfigError(f"--set {shown}: {show_value(table)} was set to a value, not a table")
            node = child
        try:
            value = _load_yaml(raw) if raw.strip() else ""
        except RecursionError as err:
            raise ConfigError(f"--set {shown}: cannot read the value: nested too deeply") from err
        except (ValueError, yaml.YAMLError) as err:
            raise ConfigError(f"--set {shown}: cannot read the value: {_syntax_error(err, raw)}") from err
        node[parts[-1]] = value
        out.items[".".join(parts)] = item
    return out


def _coerce(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise _type_error(key, f"expected a table, got {show_value(value)}")
        return _build(hint, value, None, key + ".")
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        none_word = isinstance(value, str) and value.strip().lower() in NONE_WORDS
        if type(None) in args and (value is None or none_word):
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as err:
                errors.append(err)
        if errors:
            raise errors[0]
        raise _type_error(key, f"bad value {show_value(value)}")
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise _type_error(key, f"expected one of {list(allowed)}, got {show_value(value)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _type_error(key, f"expected a list, got {show_value(value)}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], key) for v in value)
        if len(args) != len(value):
            raise _type_error(key, f"expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, key) for v, a in zip(value, args))
    if hint is bool:
        if not isinstance(value, bool):
            raise _type_error(key, f"expected true/false, got {show_value(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _type_error(key, f"expected an integer, got {show_value(value)}")
        return value
    if hint is float:
        return _to_float(value, key)
    if hint is str:
        if not isinstance(value, str):
            raise _type_error(key, f"expected a string, got {show_value(value)}")
        return value
    return value


def _to_float(value: Any, key: str) -> float:
    """A number, or text ``float()`` reads (``1e-2``, `` .5``, ``1_000``, ``inf``); never NaN."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise _type_error(key, f"expected a number, got {show_value(value)}")
    try:
        out = float(value)
    except ValueError:
        raise _type_error(key, f"expected a number, got {show_value(value)}") from None
    except OverflowError:
        raise _type_error(key, f"number out of range, got {show_value(value)}") from None
    if math.isnan(out):
        raise _type_error(key, f"must be finite, got {show_value(value)}")
    return out


def _type_error(key: str, reason: str) -> ConfigError:
    return key_error(key, reason, message=f"config key {show_value(key)}: {reason}")


def build_config(cls: type[C], overrides: Mapping[str, Any] | None = None, *, base: C | None = None,
                 _prefix: str = "") -> C:
    """Return ``cls`` (or ``base``) with ``overrides`` applied; nested tables recurse.

    When ``overrides`` is an :class:`Overrides` (what :func:`load_config_file` and
    :func:`parse_set_option` return), errors start with its file or ``--set`` item.

    Raises:
        ConfigError: unknown key (listing the valid ones), a value of the wrong type, or one the
            dataclass's validation refuses.
    """
    try:
        return _build(cls, overrides, base, _prefix)
    except ConfigError as err:
        if not isinstance(overrides, Overrides):
            raise
        key = getattr(err, "key", None)
        reason = getattr(err, "reason", None) or str(err)
        where = overrides.where(key)
        raise ConfigError(f"{where}: key {show_value(key)}: {reason}" if key else f"{where}: {reason}") from err


def _build(cls: type[C], overrides: Mapping[str, Any] | None, base: C | None, prefix: str) -> C:
    instance = base if base is not None else cls()
    overrides = dict(overrides or {})
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    for name in overrides:
        if not isinstance(name, str):
            raise _type_error(prefix + str(name), f"keys must be text, got {show_value(name)}")
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        key = prefix + unknown[0]
        reason = f"unknown config key {show_value(key)}; valid keys: {', '.join(prefix + n for n in names)}"
        raise key_error(key, reason, message=reason)
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        hint = hints[name]
        key = prefix + name
        if dataclasses.is_dataclass(hint) and isinstance(value, Mapping):
            changes[name] = _build(hint, value, getattr(instance, name), key + ".")
        else:
            changes[name] = _coerce(value, hint, key)
    try:
        return dataclasses.replace(instance, **changes)  # type: ignore[type-var]
    except ValueError as err:  # __post_init__ validation of a dataclass raising ValueError
        raise ConfigError(f"config: {err}") from err


def config_to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict (tuples as lists) of a config dataclass, for manifests and `config show`."""
    def plain(v: Any) -> Any:
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v
    return plain(dataclasses.asdict(config))


def dump_config(config: Any, fmt: str = "toml") -> str:
    """Render a config as TOML (default), YAML or JSON text that :func:`load_config_file` reads back."""
    data = config_to_dict(config)
    if fmt == "json":
        return json.dumps(data, indent=2, sort_keys=False) + "\n"
    if fmt == "yaml":
        return yaml.safe_dump(data, sort_keys=False)
    if fmt != "toml":
        raise ConfigError(f"unknown config output format {fmt!r}")
    return _to_toml(data)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if v is None:
        return '"none"'
    raise ConfigError(f"cannot write {type(v).__name__} as TOML")


def _to_toml(data: Mapping[str, Any], prefix: str = "") -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, Mapping)]
    text = "\n".join(lines) + ("\n" if lines else "")
    for k, v in data.items():
        if isinstance(v, Mapping):
            name = f"{prefix}{k}"
            text += f"\n[{name}]\n" + _to_toml(v, name + ".")
    return text
