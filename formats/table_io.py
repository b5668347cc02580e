"""Plain tables (per-scan diagnostics) as CSV, and arrays as deterministic ``.npz``, atomically."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from formats.atomic import atomic_write
from formats.covariance_io import write_npz

CHUNK_ROWS = 4096


def _cell(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return "" if f != f else repr(f)  # NaN -> empty cell (pandas reads it back as NaN)
    text = str(v)
    return '"' + text.replace('"', '""') + '"' if ("," in text or '"' in text) else text


def write_csv(path: str | os.PathLike[str], columns: Mapping[str, Sequence[Any]]) -> None:
    """Write equal-length columns as CSV (header row, shortest round-trip floats, NaN empty).

    Raises:
        ValueError: the columns differ in length.
    """
    lengths = {len(v) for v in columns.values()}
    if len(lengths) > 1:
        raise ValueError(f"table columns differ in length: {sorted(lengths)}")
    n = lengths.pop() if lengths else 0
    names = list(columns)
    cols = [columns[k] for k in names]
    with atomic_write(path, "w") as f:
        f.write(",".join(names) + "\n")
        for i in range(0, n, CHUNK_ROWS):  # a chunk of rows at a time: memory flat in table length
            rows = range(i, min(i + CHUNK_ROWS, n))
            f.write("".join(",".join(_cell(c[r]) for c in cols) + "\n" for r in rows))


def write_arrays(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> None:
    """Write named arrays as a byte-deterministic ``.npz`` (``numpy.load`` reads it, no pickle)."""
    with atomic_write(path, "wb") as f:
        write_npz(f, arrays)
