"""Per-pose 6x6 covariances of a trajectory, in a loss-free self-describing file.

Two variants, chosen by the file suffix:

``.npz`` (default, bit-exact, compact): a NumPy archive readable with
``numpy.load(path)`` (no pickle) holding

- ``t_ns``: ``(N,)`` int64 pose stamps, nanoseconds (the TUM file's stamps);
- ``cov``: ``(N, 6, 6)`` float64, row-major, in ``meta["state_order"]``;
- ``meta_json``: 0-d unicode array, a JSON object (keys in :func:`covariance_meta`).

The archive is written deterministically (fixed zip member dates), so identical
inputs give identical bytes.

``.csv`` (human-readable, also loss-free): ``#`` lines ``# scanloc covariance``
and ``# meta: <one-line JSON>``, a column line ``t_ns,c00,c01,...,c55`` (row-major
``cij`` = ``cov[i, j]``), then one row per pose with the stamp as an integer and
values as shortest round-trip decimals.
"""

from __future__ import annotations

import io
import json
import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from formats.atomic import atomic_write
from formats.errors import FileFormatError, UsageError
from formats.records import Trajectory

FORMAT = "scanloc.covariance"
VERSION = 1
UNITS = {"roll": "rad", "pitch": "rad", "yaw": "rad", "rx": "rad", "ry": "rad", "rz": "rad",
         "x": "m", "y": "m", "z": "m"}
# The decoupled conventions every scanloc filter and `scanloc eval` use (xi = (phi, rho)).
PERTURBATION = {
    "body": "right, body frame: R = R_hat * exp(phi), p = p_hat + R_hat * rho",
    "world": "left, pose frame (frame_id): R = exp(phi) * R_hat, p = p_hat + rho",
}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed member date: no wall clock in result files
_CSV_MAGIC = "# scanloc covariance"

PathArg = str | os.PathLike[str]


def covariance_meta(traj: Trajectory, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The metadata object stored with the covariances of ``traj``.

    Keys: ``format`` (``"scanloc.covariance"``), ``version`` (1), ``state_order``
    (names of the 6 state components, e.g. ``["roll", "pitch", "yaw", "x", "y", "z"]``),
    ``frame`` (``Trajectory.cov_frame``, e.g. ``"body"``), ``perturbation`` (the
    convention in words), ``pose_frame_id``, ``units`` (per state component),
    ``count`` (N), plus ``extra`` under ``"extra"``.
    """
    order = [str(s) for s in traj.cov_order]
    meta: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "state_order": order,
        "frame": traj.cov_frame,
        "perturbation": PERTURBATION.get(traj.cov_frame, traj.cov_frame),
        "pose_frame_id": traj.frame_id,
        "units": {s: UNITS.get(s, "") for s in order},
        "count": len(traj),
    }
    if extra:
        meta["extra"] = dict(extra)
    return meta


def write_npz(dest: io.BufferedIOBase | Any, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` as a ``.npz`` archive with fixed member dates (byte-deterministic).

    Args:
        dest: A writable, seekable binary file.
        arrays: Member name (without ``.npy``) to array; object arrays are refused.
    """
    with zipfile.ZipFile(dest, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in arrays:
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(arrays[name]), allow_pickle=False)


def write_covariances(path: PathArg, traj: Trajectory, *,
                      extra_meta: Mapping[str, Any] | None = None) -> None:
    """Write ``traj.cov`` with ``traj.t_ns`` and the metadata, atomically.

    Args:
        path: Destination; ``.csv`` writes the text variant, anything else the ``.npz`` one.
        traj: Trajectory whose ``cov`` is ``(N, 6, 6)``, in ``traj.cov_order``
            (units rad and m) with the perturbation of ``traj.cov_frame``.
        extra_meta: JSON-able values stored under ``meta["extra"]``.

    Raises:
        FileFormatError: ``cov`` missing, of the wrong shape, or not finite; stamps not
            strictly increasing integers.
    """
    t_ns, cov = _validated(traj, path)
    meta = covariance_meta(traj, extra_meta)
    meta_text = json.dumps(meta, sort_keys=True, allow_nan=False, ensure_ascii=False)
    if Path(path).suffix.lower() == ".csv":
        with atomic_write(path, "w") as f:
            f.write(_format_csv(t_ns, cov, meta_text))
    else:
        with atomic_write(path, "wb") as fb:
            write_npz(fb, {"t_ns": t_ns, "cov": cov, "meta_json": np.array(meta_text)})


def read_covariances(path: PathArg) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Read a covariance file written by :func:`write_covariances`.

    Args:
        path: ``.csv`` or ``.npz`` file.

    Returns:
        ``(t_ns, cov, meta)``: ``(N,)`` int64 ns, ``(N, 6, 6)`` float64 and the
        metadata dict (see :func:`covariance_meta`).

    Raises:
        UsageError: The file does not exist or cannot be opened.
        FileFormatError: Not a scanloc covariance file, wrong shapes or dtypes, non-finite
            values, stamps not strictly increasing; names the file (and line for CSV).
    """
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: no such covariance file")
    if p.suffix.lower() == ".csv":
        t_ns, cov, meta = _read_csv(p)
    else:
        t_ns, cov, meta = _read_npz(p)
    _check_content(p, t_ns, cov, meta)
    return t_ns, cov, meta


def _validated(traj: Trajectory, where: object) -> tuple[np.ndarray, np.ndarray]:
    if traj.cov is None:
        raise FileFormatError(where, "trajectory has no covariances to write")
    t_ns = np.asarray(traj.t_ns)
    cov = np.asarray(traj.cov)
    if not np.issubdtype(t_ns.dtype, np.integer):
        raise FileFormatError(where, f"t_ns must be integer nanoseconds, got dtype {t_ns.dtype}")
    if len(traj.cov_order) != 6:
        raise FileFormatError(where, f"cov_order needs 6 names, got {list(traj.cov_order)}")
    _check_content(where, t_ns.astype(np.int64), cov.astype(np.float64), None)
    return t_ns.astype(np.int64), np.ascontiguousarray(cov, dtype=np.float64)


def _check_content(where: object, t_ns: np.ndarray, cov: np.ndarray,
                   meta: Mapping[str, Any] | None) -> None:
    if t_ns.ndim != 1 or cov.shape != (t_ns.shape[0], 6, 6):
        raise FileFormatError(where, f"expected t_ns (N,) and cov (N, 6, 6), "
                              f"got {t_ns.shape} and {cov.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(cov.reshape(cov.shape[0], 36)), axis=1))
    if bad.size:
        raise FileFormatError(where, f"covariance #{int(bad[0])} "
                              f"(t_ns {int(t_ns[bad[0]])}) is not finite")
    steps = np.flatnonzero(np.diff(t_ns) <= 0)
    if steps.size:
        i = int(steps[0]) + 1
        raise FileFormatError(where, f"covariance #{i}: stamp {int(t_ns[i])} ns does not "
                              f"increase (previous {int(t_ns[i - 1])} ns)")
    if meta is not None:
        if meta.get("format") != FORMAT:
            raise FileFormatError(where, f"metadata format is {meta.get('format')!r}, "
                                  f"expected {FORMAT!r}")
        order = meta.get("state_order")
        if not isinstance(order, list) or len(order) != 6:
            raise FileFormatError(where, f"metadata state_order must list 6 names, got {order!r}")


def _read_npz(p: Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    if not zipfile.is_zipfile(p):
        raise FileFormatError(p, "not a .npz archive (expected a scanloc covariance file)")
    try:
        with np.load(p, allow_pickle=False) as npz:
            missing = {"t_ns", "cov", "meta_json"} - set(npz.files)
            if missing:
                raise FileFormatError(p, f"missing arrays {sorted(missing)} "
                                      f"(found {sorted(npz.files)})")
            t_ns, cov, meta_arr = npz["t_ns"], npz["cov"], npz["meta_json"]
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:
        raise FileFormatError(p, f"not a readable .npz covariance file: {err}") from err
    if t_ns.dtype != np.int64 or cov.dtype != np.float64 or meta_arr.dtype.kind != "U":
        raise FileFormatError(p, f"expected dtypes int64, float64, unicode, "
                              f"got {t_ns.dtype}, {cov.dtype}, {meta_arr.dtype}")
    return t_ns, cov, _parse_meta(p, str(meta_arr[()]), None)


def _parse_meta(p: Path, text: str, line: int | None) -> dict[str, Any]:
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as err:
        raise FileFormatError(p, f"metadata is not JSON: {err.msg}", line=line) from err
    if not isinstance(meta, dict):
        raise FileFormatError(p, "metadata is not a JSON object", line=line)
    return meta


def _csv_columns() -> str:
    return "t_ns," + ",".join(f"c{i}{j}" for i in range(6) for j in range(6))


def _format_csv(t_ns: np.ndarray, cov: np.ndarray, meta_text: str) -> str:
    out = io.StringIO()
    out.write(f"{_CSV_MAGIC}\n# meta: {meta_text}\n{_csv_columns()}\n")
    for t, c in zip(t_ns.tolist(), cov.reshape(-1, 36).tolist()):
        out.write(f"{t}," + ",".join(repr(v) for v in c) + "\n")
    return out.getvalue()


def _read_csv(p: Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise FileFormatError(p, f"not UTF-8 text ({err.reason})") from err
    if len(lines) < 3 or lines[0] != _CSV_MAGIC or not lines[1].startswith("# meta: "):
        raise FileFormatError(p, f"expected a first line {_CSV_MAGIC!r} and a '# meta:' line",
                              line=1)
    meta = _parse_meta(p, lines[1][len("# meta: "):], 2)
    if lines[2] != _csv_columns():
        raise FileFormatError(p, "expected the column line 't_ns,c00,...,c55'", line=3)
    stamps: list[int] = []
    rows: list[list[float]] = []
    for lineno, line in enumerate(lines[3:], start=4):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != 37:
            raise FileFormatError(p, f"covariance rows need 37 columns (t_ns + 36), "
                                  f"got {len(fields)}", line=lineno)
        try:
            stamps.append(int(fields[0]))
        except ValueError:
            raise FileFormatError(p, f"t_ns {fields[0]!r} is not an integer",
                                  line=lineno) from None
        rows.append(_floats(p, fields[1:], lineno))
    if not rows:
        raise FileFormatError(p, "no covariances (empty file)")
    try:
        t_ns = np.array(stamps, dtype=np.int64)
    except OverflowError as err:
        raise FileFormatError(p, "t_ns outside the int64 range") from err
    cov = np.array(rows, dtype=np.float64).reshape(-1, 6, 6)
    steps = np.flatnonzero(np.diff(t_ns) <= 0)
    if steps.size:  # name the line here; _check_content only knows the index
        i = int(steps[0])
        raise FileFormatError(p, f"t_ns {stamps[i + 1]} does not increase "
                              f"(previous {stamps[i]})", line=_data_line(lines, i + 1))
    return t_ns, cov, meta


def _floats(p: Path, fields: list[str], lineno: int) -> list[float]:
    out: list[float] = []
    for k, field in enumerate(fields):
        try:
            v = float(field)
        except ValueError:
            raise FileFormatError(p, f"c{k // 6}{k % 6} {field!r} is not a number",
                                  line=lineno) from None
        if not math.isfinite(v):
            raise FileFormatError(p, f"c{k // 6}{k % 6} is {field}, expected a finite number",
                                  line=lineno)
        out.append(v)
    return out


def _data_line(lines: list[str], row: int) -> int:
    """1-based line number of data row ``row`` (0-based, blank lines skipped)."""
    seen = -1
    for lineno, line in enumerate(lines[3:], start=4):
        if line.strip():
            seen += 1
            if seen == row:
                return lineno
    return len(lines)
