"""Point-cloud map files: PLY (ASCII and binary read, binary little-endian write) and PCD read.

Maps are ``points`` ``(N, 3)`` float64 metres with optional unit ``normals`` ``(N, 3)``.
The PLY writer produces deterministic bytes (fixed header, float32 ``x y z nx ny nz``),
so simulated maps can be compared byte for byte.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from formats.atomic import atomic_write_bytes
from formats.errors import DataError, UsageError

PathLike = str | os.PathLike[str]

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_NORMALS = ("nx", "ny", "nz")


def ply_bytes(points: np.ndarray, normals: np.ndarray | None = None) -> bytes:
    """Binary little-endian PLY of ``points`` (and ``normals``) as float32.

    Args:
        points: ``(N, 3)`` metres.
        normals: ``(N, 3)`` unit normals or None.

    Raises:
        ValueError: shapes are not ``(N, 3)`` or differ.
    """
    points = np.asarray(points)
    cols = [points]
    names = ["x", "y", "z"]
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != points.shape:
            raise ValueError(f"normals must be {points.shape}, got {normals.shape}")
        cols.append(normals)
        names += list(_NORMALS)
    header = ["ply", "format binary_little_endian 1.0", "comment scanloc map",
              f"element vertex {points.shape[0]}"]
    header += [f"property float {n}" for n in names] + ["end_header"]
    body = np.ascontiguousarray(np.hstack(cols), dtype="<f4").tobytes()
    return ("\n".join(header) + "\n").encode("ascii") + body


def write_ply(path: PathLike, points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Write :func:`ply_bytes` to ``path`` atomically."""
    atomic_write_bytes(path, ply_bytes(points, normals))


def _read(path: PathLike) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError as err:
        raise UsageError(f"{path}: no such file") from err
    except OSError as err:
        raise UsageError(f"{path}: cannot read: {err.strerror}") from err


def _split_header(path: PathLike, data: bytes, end: bytes,
                  label: str) -> tuple[list[str], bytes]:
    m = re.search(end, data)
    if m is None:
        raise DataError(f"{path}: truncated header: expected a {label!r} line, found none")
    lines = data[:m.start()].decode("ascii", errors="replace").splitlines()
    return [ln.strip() for ln in lines if ln.strip()], data[m.end():]


MAX_POINTS = 1_000_000_000  # a map of more points is refused before anything is allocated


def _count(where: str, text: str) -> int:
    """A header's point count: a whole number in [0, MAX_POINTS]."""
    try:
        n = int(text)
    except ValueError:
        raise DataError(f"{where}: point count {text!r} is not a whole number") from None
    if not 0 <= n <= MAX_POINTS:
        raise DataError(f"{where}: point count {n} outside [0, {MAX_POINTS}]")
    return n


def _columns(path: PathLike, table: np.ndarray, names: list[str]) -> tuple[np.ndarray, np.ndarray | None]:
    missing = [n for n in ("x", "y", "z") if n not in names]
    if missing:
        raise DataError(f"{path}: fields {names} lack {', '.join(missing)}")
    pts = np.column_stack([table[n].astype(np.float64) for n in ("x", "y", "z")])
    nrm = None
    if all(n in names for n in _NORMALS):
        nrm = np.column_stack([table[n].astype(np.float64) for n in _NORMALS])
    return pts, nrm


def read_ply(path: PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices of a PLY file (ASCII, binary little- or big-endian).

    Returns:
        points ``(N, 3)`` float64 and normals ``(N, 3)`` float64 (None without nx ny nz).
        Elements after ``vertex`` are ignored; list properties of ``vertex`` are not supported.

    Raises:
        UsageError: the file is missing or unreadable.
        DataError: not a PLY file, bad header, or truncated data.
    """
    data = _read(path)
    if not data.startswith(b"ply"):
        raise DataError(f"{path}: not a PLY file (expected 'ply' magic)")
    header, body = _split_header(path, data, rb"end_header\r?\n", "end_header")
    fmt, count, props, in_vertex, before = None, None, [], False, 0
    for lineno, line in enumerate(header[1:], start=2):
        words = line.split()
        if words[0] in ("comment", "obj_info"):
            continue
        need = {"format": 3, "element": 3, "property": 3}.get(words[0], 1)
        if len(words) < need or (words[0] == "property" and words[1] == "list" and len(words) < 5):
            raise DataError(f"{path}:{lineno}: PLY header line {line!r} lacks words "
                            f"(expected {need} or more)")
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            in_vertex = words[1] == "vertex"
            if in_vertex:
                count = _count(f"{path}:{lineno}", words[2])
            elif count is None:
                before += 1
        elif words[0] == "property" and in_vertex:
            if words[1] == "list":
                raise DataError(f"{path}: list property {words[-1]!r} in vertex not supported")
            if words[1] not in _PLY_TYPES:
                raise DataError(f"{path}: unknown PLY type {words[1]!r}")
            props.append((words[2], _PLY_TYPES[words[1]]))
    if count is None or fmt is None:
        raise DataError(f"{path}: PLY header lacks a format or a vertex element")
    if before:
        raise DataError(f"{path}: elements before 'vertex' are not supported")
    names = [n for n, _ in props]
    if fmt == "ascii":
        rows = body.decode("ascii", errors="replace").split("\n")[:count]
        try:
            values = np.array([[float(v) for v in row.split()[:len(props)]] for row in rows],
                              dtype=np.float64).reshape(-1, len(props)) if count else \
                np.empty((0, len(props)))
        except ValueError as err:
            raise DataError(f"{path}: bad ASCII vertex value: {err}") from err
        if values.shape != (count, len(props)):
            raise DataError(f"{path}: expected {count} vertices of {len(props)} values, "
                            f"got {values.shape}")
        table = {n: values[:, i] for i, n in enumerate(names)}
        return _columns(path, table, names)  # type: ignore[arg-type]
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    if order is None:
        raise DataError(f"{path}: unknown PLY format {fmt!r}")
    dtype = np.dtype([(n, order + t) for n, t in props])
    if len(body) < count * dtype.itemsize:
        raise DataError(f"{path}: truncated: {count} vertices need {count * dtype.itemsize} "
                        f"bytes, found {len(body)}")
    table = np.frombuffer(body, dtype=dtype, count=count)
    return _columns(path, table, names)


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def read_pcd(path: PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (and ``normal_x/y/z`` if present) of a PCD file with ``DATA ascii`` or ``binary``.

    Returns:
        points ``(N, 3)`` float64 and normals ``(N, 3)`` float64 or None.

    Raises:
        UsageError: the file is missing or unreadable.
        DataError: bad header, ``binary_compressed`` data, fields with COUNT > 1, truncation.
    """
    data = _read(path)
    header, body = _split_header(path, data, rb"DATA[ \t]+\w+\r?\n", "DATA")
    m = re.search(rb"DATA[ \t]+(\w+)", data)
    assert m is not None
    kind = m.group(1).decode()
    meta = {line.split()[0].upper(): line.split()[1:] for line in header if not line.startswith("#")}
    try:
        names = meta["FIELDS"]
        sizes = [int(s) for s in meta["SIZE"]]
        types = meta["TYPE"]
        counts = [int(c) for c in meta.get("COUNT", ["1"] * len(names))]
        points = meta["POINTS"][0]
    except (KeyError, ValueError, IndexError) as err:
        raise DataError(f"{path}: PCD header lacks or garbles {err}") from err
    n = _count(f"{path}: POINTS", points)
    if any(c != 1 for c in counts):
        raise DataError(f"{path}: PCD fields with COUNT > 1 are not supported")
    try:
        dtype = np.dtype([(nm, "<" + _PCD_TYPES[(t, s)]) for nm, t, s in zip(names, types, sizes)])
    except KeyError as err:
        raise DataError(f"{path}: unknown PCD TYPE/SIZE {err}") from err
    if kind == "ascii":
        rows = [row.split() for row in body.decode("ascii", errors="replace").splitlines()
                if row.strip()][:n]
        if len(rows) != n or any(len(row) < len(names) for row in rows):
            raise DataError(f"{path}: expected {n} rows of {len(names)} values, got {len(rows)}")
        try:
            values = np.array(rows, dtype=np.float64)[:, :len(names)]
        except ValueError as err:
            raise DataError(f"{path}: bad ASCII value: {err}") from err
        table = {nm: values[:, i] for i, nm in enumerate(names)}
    elif kind == "binary":
        if len(body) < n * dtype.itemsize:
            raise DataError(f"{path}: truncated: {n} points need {n * dtype.itemsize} bytes, "
                            f"found {len(body)}")
        table = np.frombuffer(body, dtype=dtype, count=n)  # type: ignore[assignment]
    else:
        raise DataError(f"{path}: PCD DATA {kind!r} not supported (ascii or binary)")
    renamed = {("nx" if k == "normal_x" else "ny" if k == "normal_y" else "nz" if k == "normal_z"
                else k): table[k] for k in names}
    return _columns(path, renamed, list(renamed))  # type: ignore[arg-type]


def read_map(path: PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`read_ply` or :func:`read_pcd` by suffix (``.ply`` / ``.pcd``).

    Raises:
        UsageError: another suffix.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        return read_ply(path)
    if suffix == ".pcd":
        return read_pcd(path)
    raise UsageError(f"{path}: unknown map format {suffix!r} (expected .ply or .pcd)")
