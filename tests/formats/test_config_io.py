from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from formats.config_io import build_config, dump_config, load_config_file, parse_set_option
from formats.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    sigma_m: float = 0.01
    buckets: int = 3


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    mode: Literal["a", "b"] = "a"
    flag: bool = False
    pair: tuple[float, float] = (1.0, 2.0)
    inner: Inner = field(default_factory=Inner)
    limit: float | None = None


@pytest.mark.parametrize("fmt,suffix", [("toml", ".toml"), ("yaml", ".yaml"), ("json", ".json")])
def test_dump_load_round_trip(tmp_path, fmt, suffix):
    cfg = build_config(Outer, {"mode": "b", "flag": True, "inner": {"buckets": 7}, "pair": [3, 4.5]})
    path = tmp_path / f"c{suffix}"
    path.write_text(dump_config(cfg, fmt))
    assert build_config(Outer, load_config_file(path)) == cfg
    assert cfg.inner == Inner(0.01, 7) and cfg.pair == (3.0, 4.5)


def test_unknown_key_lists_valid_keys():
    with pytest.raises(ConfigError, match=r"unknown config key 'inner.bucket'.*inner.buckets"):
        build_config(Outer, {"inner": {"bucket": 2}})


@pytest.mark.parametrize("overrides,match", [
    ({"flag": "yes"}, "expected true/false"),
    ({"inner": {"buckets": 2.5}}, "expected an integer"),
    ({"inner": {"sigma_m": float("nan")}}, "finite"),
    ({"mode": "c"}, "expected one of"),
    ({"pair": [1.0]}, "expected 2 values"),
])
def test_wrong_types_are_errors(overrides, match):
    with pytest.raises(ConfigError, match=match):
        build_config(Outer, overrides)


def test_set_option_parses_nested_scalars():
    assert parse_set_option(["inner.buckets=5", "flag=true", "name=abc"]) == {
        "inner": {"buckets": 5}, "flag": True, "name": "abc"}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_set_option(["novalue"])


def test_bad_file_names_file(tmp_path):
    bad = tmp_path / "c.toml"
    bad.write_text("a = [1,\n")
    with pytest.raises(ConfigError, match=r"c\.toml: invalid configuration"):
        load_config_file(bad)
    ini = tmp_path / "c.ini"
    ini.write_text("a=1\n")
    with pytest.raises(ConfigError, match="unknown configuration format"):
        load_config_file(ini)
