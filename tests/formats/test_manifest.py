"""Run manifest: keys, checksums against hashlib, determinism after strip_volatile."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import scipy

from formats.errors import UsageError
from formats.manifest import (
    DETERMINISM_EXEMPT_KEYS,
    build_manifest,
    file_sha256,
    strip_volatile,
    write_manifest,
)

STATS = {"/odom": {"read": 10, "used": 9, "duplicates": 1, "out_of_order": 0, "bad": 0},
         "/camera/depth": {"read": 5, "used": 4, "duplicates": 0, "out_of_order": 0, "bad": 1}}


@dataclass(frozen=True)
class Cfg:
    pairs: int = 3000
    reject_m: float = 0.25
    filters: tuple[str, ...] = ("iekf", "mekf")


def _log(tmp_path: Path) -> Path:
    path = tmp_path / "run.mcap"
    path.write_bytes(np.random.default_rng(20).bytes(3 * 2**20 + 17))  # spans several chunks
    return path


def _build(path: Path, wall: float, **kw: object) -> dict:
    return build_manifest(input_path=path, pipeline="icp", config=Cfg(), topic_stats=STATS,
                          wall_time_s=wall, **kw)  # type: ignore[arg-type]


def test_keys_and_values(tmp_path: Path) -> None:
    log = _log(tmp_path)
    m = _build(log, 1.5, extra={"filters": ["iekf"]}, created_by="scanloc run x",
               started_utc="2024-01-01T00:00:00Z")
    assert {"manifest_version", "scanloc_version", "created_by", "input", "pipeline", "config",
            "versions", "timing", "topics", "totals", "filters"} <= set(m)
    assert m["input"]["sha256"] == hashlib.sha256(log.read_bytes()).hexdigest()
    assert m["input"]["size_bytes"] == log.stat().st_size
    assert m["input"]["kind"] == "file"
    assert m["config"] == {"pairs": 3000, "reject_m": 0.25, "filters": ["iekf", "mekf"]}
    assert m["versions"]["numpy"] == np.__version__
    assert m["versions"]["scipy"] == scipy.__version__
    assert m["versions"]["python"] == ".".join(map(str, sys.version_info[:3]))
    assert m["timing"] == {"wall_time_s": 1.5, "started_utc": "2024-01-01T00:00:00Z"}
    assert m["topics"] == STATS
    assert m["totals"] == {"read": 15, "used": 13, "duplicates": 1, "out_of_order": 0, "bad": 1}


def test_directory_checksum_follows_documented_recipe(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    (bag / "sub").mkdir(parents=True)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (bag / "bag_0.db3").write_bytes(b"\x00" * 1000)
    (bag / "sub" / "x").write_bytes(b"abc")
    h = hashlib.sha256()
    for rel in ["bag_0.db3", "metadata.yaml", "sub/x"]:
        data = (bag / rel).read_bytes()
        h.update(rel.encode() + b"\0" + str(len(data)).encode() + b"\0" + data)
    assert file_sha256(bag) == h.hexdigest()
    m = _build(bag, 0.1)
    assert m["input"]["kind"] == "directory"
    assert m["input"]["size_bytes"] == 1000 + 3 + len((bag / "metadata.yaml").read_bytes())
    (bag / "sub" / "x").write_bytes(b"abd")
    assert file_sha256(bag) != h.hexdigest()


def test_two_runs_equal_after_strip_volatile(tmp_path: Path) -> None:
    log = _log(tmp_path)
    a = _build(log, 1.0, created_by="scanloc run --out a", started_utc="2024-01-01T00:00:00Z")
    b = _build(log, 2.5, created_by="scanloc run --out b", started_utc="2024-01-02T00:00:00Z")
    assert a != b
    assert strip_volatile(a) == strip_volatile(b)
    assert "wall_time_s" in a["timing"]  # strip_volatile copies, never mutates
    assert "created_by" in DETERMINISM_EXEMPT_KEYS
    # A change in a non-volatile key is seen.
    c = build_manifest(input_path=log, pipeline="icp", config={"pairs": 1}, topic_stats=STATS,
                       wall_time_s=1.0)
    assert strip_volatile(c) != strip_volatile(a)


def test_write_manifest_sorted_indented_and_deterministic(tmp_path: Path) -> None:
    m = _build(_log(tmp_path), 1.0)
    write_manifest(tmp_path / "m1.json", m)
    write_manifest(tmp_path / "m2.json", m)
    text = (tmp_path / "m1.json").read_text()
    assert text == json.dumps(json.loads(text), sort_keys=True, indent=2, ensure_ascii=False) + "\n"
    assert json.loads(text) == m
    assert (tmp_path / "m1.json").read_bytes() == (tmp_path / "m2.json").read_bytes()


def test_versions_without_importing_open3d(tmp_path: Path) -> None:
    log = _log(tmp_path)
    code = ("import sys; from formats.manifest import build_manifest; "
            f"m = build_manifest(input_path={str(log)!r}, pipeline='p', config={{}}, "
            "topic_stats={}, wall_time_s=0.0); "
            "assert m['versions']['open3d'], m['versions']; "
            "assert 'open3d' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="missing.mcap: input does not exist"):
        _build(tmp_path / "missing.mcap", 0.0)
    log = _log(tmp_path)
    with pytest.raises(ValueError, match="non-finite"):
        build_manifest(input_path=log, pipeline="p", config={"x": float("nan")},
                       topic_stats={}, wall_time_s=0.0)
    with pytest.raises(ValueError, match="count read must be an integer"):
        build_manifest(input_path=log, pipeline="p", config={},
                       topic_stats={"/a": {"read": 1.5}}, wall_time_s=0.0)
    with pytest.raises(ValueError, match="clashes"):
        _build(log, 0.0, extra={"input": 1})
