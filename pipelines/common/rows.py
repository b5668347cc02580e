"""Append-only row stores: what a runner keeps per input (poses, gains, diagnostics).

A store is created by a :data:`RowsFactory` — :class:`Rows` in memory by default, or
``formats.spool.Spool`` (rows on disk) when ``scanloc run`` keeps memory flat in log length — so
a runner never needs to know where its results live.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np


class Rows:
    """An append-only stack of equally shaped rows in one growing array (amortised doubling).

    Keeps per-scan results compact: one contiguous block instead of a list of small arrays.
    """

    def __init__(self, row_shape: tuple[int, ...] = (), dtype: type = np.float64) -> None:
        self._a = np.empty((16, *row_shape), dtype=dtype)
        self._n = 0

    def append(self, row: object) -> None:
        if self._n == self._a.shape[0]:
            grown = np.empty((2 * self._n, *self._a.shape[1:]), dtype=self._a.dtype)
            grown[: self._n] = self._a
            self._a = grown
        self._a[self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    @property
    def array(self) -> np.ndarray:
        """The rows so far, ``(n, *row_shape)`` (a view: copy it to keep it)."""
        return self._a[: self._n]


RowsFactory = Callable[..., "Rows"]  # (row_shape, dtype) -> an append-only row store


class Columns:
    """Named row stores (one per column, from ``spec``: name -> (row shape, dtype)), read back
    as arrays by attribute."""

    def __init__(self, spec: Mapping[str, tuple[tuple[int, ...], type]],
                 rows: RowsFactory | None = None) -> None:
        new = rows or Rows
        self._cols = {k: new(shape, dtype) for k, (shape, dtype) in spec.items()}

    def append_row(self, values: Mapping[str, object]) -> None:
        """Append one value to each named column."""
        for k, v in values.items():
            self._cols[k].append(v)

    def __len__(self) -> int:
        return len(next(iter(self._cols.values())))

    def __getattr__(self, key: str) -> np.ndarray:
        cols = self.__dict__.get("_cols", {})
        if key in cols:
            return cols[key].array
        raise AttributeError(key)


POSE_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "t_ns": ((), np.int64), "xyz": ((3,), np.float64), "quat_xyzw": ((4,), np.float64),
}
