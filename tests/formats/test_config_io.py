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


# --- floats in every spelling float() reads (YAML 1.1 reads 1e-2 as a string) ---------------

@pytest.mark.parametrize("text", ["1e-2", "1E-2", "+1e-2", " 1e-2 ", "0.01", ".01", "10e-3", "1_0e-3"])
def test_a_float_field_takes_every_float_spelling(text):
    assert build_config(Outer, {"inner": {"sigma_m": text}}).inner.sigma_m == 0.01
    assert build_config(Outer, parse_set_option([f"inner.sigma_m={text}"])).inner.sigma_m == 0.01
    assert build_config(Outer, {"pair": [text, 2]}).pair == (0.01, 2.0)


@pytest.mark.parametrize("name,text", [
    ("c.yaml", "inner:\n  sigma_m: 1e-2\npair: [1.5e3, 2E-1]\nlimit: 1e-2\n"),
    ("c.toml", 'limit = "1e-2"\npair = [1.5e3, ".2"]\n[inner]\nsigma_m = 1e-2\n'),
    ("c.json", '{"inner": {"sigma_m": "1e-2"}, "pair": [1.5e3, "0.2"], "limit": 1e-2}'),
])
def test_float_spellings_in_files(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    cfg = build_config(Outer, load_config_file(path))
    assert cfg.inner.sigma_m == 0.01 and cfg.limit == 0.01 and cfg.pair == (1500.0, 0.2)


@pytest.mark.parametrize("value,match", [
    ("nan", "finite"), (".nan", "expected a number"), ("abc", "expected a number"),
    ("", "expected a number"), ("true", "expected a number"), (10**400, "out of range"),
], ids=["nan", ".nan-str", "abc", "empty", "true", "huge-int"])
def test_text_that_is_not_a_float_is_refused(value, match):
    with pytest.raises(ConfigError, match=f"^config key 'inner.sigma_m': .*{match}"):
        build_config(Outer, {"inner": {"sigma_m": value}})


def test_infinity_is_left_to_the_dataclass_and_none_words_still_mean_none():
    assert build_config(Outer, {"limit": "inf"}).limit == float("inf")  # Outer does not refuse it
    assert build_config(Outer, {"limit": " None "}).limit is None
    assert build_config(Outer, parse_set_option(["limit=null"])).limit is None


# --- errors name their source: the file, or the --set item ------------------------------------

def test_key_and_type_errors_name_the_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("inner:\n  bucket: 2\n")
    with pytest.raises(ConfigError, match=rf"^{path}: key 'inner.bucket': unknown config key 'inner.bucket'; "
                                          r"valid keys: inner.sigma_m, inner.buckets$"):
        build_config(Outer, load_config_file(path))
    path.write_text("inner:\n  buckets: 2.5\n")
    with pytest.raises(ConfigError, match=rf"^{path}: key 'inner.buckets': expected an integer, got 2.5$"):
        build_config(Outer, load_config_file(path))
    path.write_text("1: 2\n")
    with pytest.raises(ConfigError, match=rf"^{path}: key '1': keys must be text"):
        build_config(Outer, load_config_file(path))


def test_set_errors_name_the_item():
    sets = ["flag=true", "inner.buckets=2.5", "name=x"]
    with pytest.raises(ConfigError, match=r"^--set inner.buckets=2.5: key 'inner.buckets': expected an integer"):
        build_config(Outer, parse_set_option(sets))
    with pytest.raises(ConfigError, match=r"^--set inner.bogus=1: key 'inner.bogus': unknown config key 'inner.bogus'"):
        build_config(Outer, parse_set_option(["flag=true", "inner.bogus=1"]))
    with pytest.raises(ConfigError, match=r"^--set inner=3: key 'inner': expected a table"):
        build_config(Outer, parse_set_option(["inner=3", "flag=true"]))
    with pytest.raises(ConfigError, match=r"^--set novalue: expected KEY=VALUE$"):
        parse_set_option(["novalue"])
    with pytest.raises(ConfigError, match=r"^--set inner.buckets=2: 'inner' was set to a value, not a table"):
        parse_set_option(["inner=3", "inner.buckets=2"])
    with pytest.raises(ConfigError, match=r"^--set pair=\[1,: cannot read the value: .*line 1"):
        parse_set_option(["pair=[1,"])


def test_validation_errors_of_the_dataclass_name_the_source(tmp_path):
    @dataclass(frozen=True)
    class Checked:
        n: int = 1

        def __post_init__(self):
            if self.n < 1:
                raise ValueError(f"n must be >= 1, got {self.n}")

    path = tmp_path / "c.toml"
    path.write_text("n = 0\n")
    with pytest.raises(ConfigError, match=rf"^{path}: config: n must be >= 1, got 0$"):
        build_config(Checked, load_config_file(path))
    with pytest.raises(ConfigError, match=r"^--set n=-1: config: n must be >= 1"):
        build_config(Checked, parse_set_option(["n=-1"]))
    with pytest.raises(ConfigError, match=r"^config: n must be >= 1"):  # a plain mapping: no source
        build_config(Checked, {"n": 0})


def test_a_huge_value_gives_a_short_message():
    with pytest.raises(ConfigError) as info:
        build_config(Outer, {"flag": "x" * 100_000})
    assert len(str(info.value)) < 200


# --- files that are not text, or not valid syntax ---------------------------------------------

@pytest.mark.parametrize("suffix", [".toml", ".yaml", ".json"])
def test_a_file_that_is_not_utf8_names_the_file_and_the_offset(tmp_path, suffix):
    path = tmp_path / f"c{suffix}"
    path.write_bytes('name = "café"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match=rf"^{path}: not UTF-8 text: byte 0xe9 at offset 11 \(line 1\)"):
        load_config_file(path)
    path.write_bytes(bytes([0x80, 0xff, 0x00, 0xfe]) + bytes(range(256)) * 4)
    with pytest.raises(ConfigError, match=rf"^{path}: not UTF-8 text: byte 0x80 at offset 0"):
        load_config_file(path)


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "c.toml"
    path.write_bytes("\ufeffname = \"é\"\n".encode())
    assert load_config_file(path) == {"name": "é"}


@pytest.mark.parametrize("name,text,match", [
    ("c.toml", "name = 1\nflag = [1,\n", r"invalid configuration: Invalid value \(at end of document, line 3\)"),
    ("c.toml", "name = 1\n[inner\n", r"invalid configuration: .*\(at line 2, column 7\)"),
    ("c.yaml", "name: x\ninner: {a: 1\n", r"invalid configuration: .*\(at line 3, column 1\)"),
    ("c.yaml", "name: x\n  bad: indent\n", r"invalid configuration: .*\(at line 2, column 6\)"),
    ("c.yaml", "name: x\nflag: \x01\n", r"invalid configuration: unacceptable character #x0001 at offset 14"),
    ("c.json", '{"name": "x",\n "flag": }', r"invalid configuration: Expecting value: line 2 column 10"),
    ("c.json", "[" * 100_000, r"invalid configuration: nested too deeply"),
    ("c.json", "1" * 5000, r"invalid configuration: "),
    ("c.yaml", "flag: " + "1" * 5000, r"invalid configuration: "),
])
def test_a_syntax_error_names_the_file_and_the_line(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ConfigError, match=rf"^{path}: ({match})") as info:
        load_config_file(path)
    assert "\n" not in str(info.value)


def test_bad_yaml_tags_and_odd_set_items_are_one_line_errors(tmp_path):
    # PyYAML's constructors raise IndexError / KeyError / AttributeError on these
    for text in ["!!int", "!!bool x", "!!timestamp x", "!!float ."]:
        with pytest.raises(ConfigError, match=r"^--set name=!!.*: cannot read the value: "):
            parse_set_option([f"name={text}"])
        path = tmp_path / "c.yaml"
        path.write_text(f"name: {text}\n")
        with pytest.raises(ConfigError, match=rf"^{path}: invalid configuration: "):
            load_config_file(path)
    for item in ["flag=x\ny", "bogus\n=1", "inner." + "b" * 5000 + "=1"]:
        with pytest.raises(ConfigError) as info:
            build_config(Outer, parse_set_option([item]))
        assert "\n" not in str(info.value) and len(str(info.value)) < 300
