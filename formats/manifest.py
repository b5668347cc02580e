"""The run manifest: what was run, on which input, with which configuration and versions.

A JSON object written with sorted keys and indent 2 (``formats.jsonio``). Every key
but the volatile ones (:data:`DETERMINISM_EXEMPT_KEYS`) is identical for two runs of
the same command on the same input; :func:`strip_volatile` removes those so runs
can be compared.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib.metadata
import os
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from formats.errors import UsageError
from formats.jsonio import to_jsonable, write_json

MANIFEST_VERSION = 1

# Distributions whose versions go in ``versions`` (read from metadata: nothing is imported).
DISTRIBUTIONS = (
    "click", "numpy", "scipy", "open3d", "mcap", "mcap-ros1-support", "mcap-ros2-support",
    "rosbags", "pandas", "matplotlib", "opencv-python-headless", "pyyaml", "tqdm",
)

# Dotted key paths that may differ between two runs of the same command on the same
# input: the timing fields, and the command line (it names the output directory).
DETERMINISM_EXEMPT_KEYS: tuple[str, ...] = (
    "timing.wall_time_s",
    "timing.started_utc",
    "created_by",
)

_CHUNK = 1 << 20


def _dist_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 hex digest of a file, or of a directory (a ROS 2 bag folder), streamed.

    For a directory the digest covers every regular file below it, in sorted order of
    their relative POSIX paths: for each, the UTF-8 path, a NUL byte, the size in
    decimal ASCII, a NUL byte, then the file's bytes.

    Raises:
        UsageError: ``path`` does not exist or cannot be read.
    """
    p = Path(path)
    h = hashlib.sha256()
    try:
        if p.is_dir():
            for rel, f in _dir_files(p):
                h.update(rel.encode("utf-8") + b"\0" + str(f.stat().st_size).encode() + b"\0")
                _update_from_file(h, f)
        else:
            _update_from_file(h, p)
    except OSError as err:
        raise UsageError(f"{p}: cannot read for checksum: {err.strerror}") from err
    return h.hexdigest()


def _dir_files(root: Path) -> list[tuple[str, Path]]:
    files = [(f.relative_to(root).as_posix(), f) for f in root.rglob("*") if f.is_file()]
    return sorted(files)


def _update_from_file(h: Any, path: Path) -> None:
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)


def _input_entry(input_path: str | os.PathLike[str]) -> dict[str, Any]:
    p = Path(input_path)
    if not p.exists():
        raise UsageError(f"{p}: input does not exist")
    if p.is_dir():
        size = sum(f.stat().st_size for _, f in _dir_files(p))
        kind = "directory"
    else:
        size = p.stat().st_size
        kind = "file"
    return {"path": str(input_path), "abspath": os.path.abspath(p), "kind": kind,
            "size_bytes": size, "sha256": file_sha256(p)}


def _topics_entry(topic_stats: Mapping[str, Mapping[str, int]]) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for topic, counts in topic_stats.items():
        entry: dict[str, int] = {}
        for key, value in counts.items():
            if isinstance(value, bool) or int(value) != value:
                raise ValueError(f"topic {topic}: count {key} must be an integer, got {value!r}")
            entry[str(key)] = int(value)
        out[str(topic)] = entry
    return out


def _config_entry(config: Any) -> Any:
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        config = dataclasses.asdict(config)
    return to_jsonable(config)


def build_manifest(*, input_path: str | os.PathLike[str], pipeline: str, config: Any,
                   topic_stats: Mapping[str, Mapping[str, int]], wall_time_s: float,
                   extra: Mapping[str, Any] | None = None, created_by: str | None = None,
                   started_utc: str | None = None) -> dict[str, Any]:
    """Build the manifest of one run.

    Args:
        input_path: The log that was read (file, or ROS 2 bag folder).
        pipeline: Pipeline name (e.g. ``"icp"``).
        config: Full resolved configuration (a mapping or a config dataclass).
        topic_stats: Per topic, counters such as ``read``, ``used``, ``duplicates``,
            ``out_of_order``, ``bad`` (integers).
        wall_time_s: Wall time of the run, seconds.
        extra: More keys merged in at the top level (must not clash with the standard ones).
        created_by: The command line, if the caller knows it.
        started_utc: ISO-8601 UTC start time, if the caller records it.

    Returns:
        A JSON-able dict with keys ``manifest_version``, ``scanloc_version``,
        ``created_by`` (when given), ``input`` {path, abspath, kind, size_bytes, sha256},
        ``pipeline``, ``config``, ``versions`` {python, platform, <distribution>...},
        ``timing`` {wall_time_s, started_utc?}, ``topics`` {topic: counters} and
        ``totals`` {counter: sum over topics}, plus ``extra``'s keys.

    Raises:
        UsageError: The input does not exist or cannot be read.
        ValueError: A count is not an integer, a value is not JSON-able (NaN included),
            or an ``extra`` key clashes with a standard key.
    """
    topics = _topics_entry(topic_stats)
    totals: dict[str, int] = {}
    for counts in topics.values():
        for key, value in counts.items():
            totals[key] = totals.get(key, 0) + value
    versions: dict[str, str | None] = {"python": platform.python_version(),
                                       "platform": platform.platform()}
    versions.update({name: _dist_version(name) for name in DISTRIBUTIONS})
    timing: dict[str, Any] = {"wall_time_s": float(wall_time_s)}
    if started_utc is not None:
        timing["started_utc"] = started_utc
    manifest: dict[str, Any] = {
        "manifest_version": MANIFEST_VERSION,
        "scanloc_version": _dist_version("scanloc") or "unknown",
        "input": _input_entry(input_path),
        "pipeline": pipeline,
        "config": _config_entry(config),
        "versions": versions,
        "timing": timing,
        "topics": topics,
        "totals": totals,
    }
    if created_by is not None:
        manifest["created_by"] = created_by
    for key, value in (extra or {}).items():
        if key in manifest:
            raise ValueError(f"manifest extra key {key!r} clashes with a standard key")
        manifest[key] = to_jsonable(value)
    return to_jsonable(manifest)


def strip_volatile(manifest: Mapping[str, Any]) -> dict[str, Any]:
    """A deep copy of ``manifest`` without the :data:`DETERMINISM_EXEMPT_KEYS`."""
    out = copy.deepcopy(dict(manifest))
    for dotted in DETERMINISM_EXEMPT_KEYS:
        *parents, leaf = dotted.split(".")
        node: Any = out
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(leaf, None)
    return out


def write_manifest(path: str | os.PathLike[str], manifest: Mapping[str, Any]) -> None:
    """Write ``manifest`` as JSON (sorted keys, indent 2, final newline), atomically."""
    write_json(path, manifest)
