"""Append-only row stores spooled to disk, so a long run keeps its results out of memory.

:class:`Spool` hands out :class:`SpooledRows`; each buffers a few hundred rows in memory and
appends them to its own raw file in the spool folder. Reading (``.array``) returns a read-only
``numpy.memmap`` of everything appended so far, which the writers stream from. The folder is
removed when the spool is closed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

BUFFER_ROWS = 256


class SpooledRows:
    """Rows of one shape and dtype appended to a raw binary file (row-major, native order)."""

    def __init__(self, path: Path, row_shape: tuple[int, ...] = (), dtype: Any = np.float64) -> None:
        self.path = path
        self.row_shape = tuple(row_shape)
        self.dtype = np.dtype(dtype)
        self._buf = np.empty((BUFFER_ROWS, *self.row_shape), dtype=self.dtype)
        self._n_buf = 0
        self._n_file = 0
        self._file = path.open("wb")

    def append(self, row: object) -> None:
        self._buf[self._n_buf] = row
        self._n_buf += 1
        if self._n_buf == BUFFER_ROWS:
            self._flush()

    def _flush(self) -> None:
        if self._n_buf:
            self._file.write(self._buf[: self._n_buf].tobytes())
            self._n_file += self._n_buf
            self._n_buf = 0
        self._file.flush()

    def __len__(self) -> int:
        return self._n_file + self._n_buf

    @property
    def array(self) -> np.ndarray:
        """Everything appended so far, ``(n, *row_shape)``, read-only, backed by the file."""
        self._flush()
        if self._n_file == 0:
            return np.empty((0, *self.row_shape), dtype=self.dtype)
        return np.memmap(self.path, dtype=self.dtype, mode="r", shape=(self._n_file, *self.row_shape))

    def close(self) -> None:
        self._file.close()


class Spool:
    """A hidden folder of :class:`SpooledRows` (inside ``parent``); a context manager.

    Calling the spool (``spool(row_shape, dtype)``) makes a new row store, so it can be passed
    wherever a rows factory is expected. The folder (and ``parent``, if missing) is created with
    the first store, so a run that stops before storing anything leaves nothing behind.
    """

    def __init__(self, parent: str | os.PathLike[str]) -> None:
        self.parent = Path(parent)
        self._dir: Path | None = None
        self._stores: list[SpooledRows] = []

    @property
    def dir(self) -> Path:
        if self._dir is None:
            self.parent.mkdir(parents=True, exist_ok=True)
            self._dir = Path(tempfile.mkdtemp(prefix=".scanloc-spool-", dir=self.parent))
        return self._dir

    def __call__(self, row_shape: tuple[int, ...] = (), dtype: Any = np.float64) -> SpooledRows:
        store = SpooledRows(self.dir / f"{len(self._stores):04d}.bin", row_shape, dtype)
        self._stores.append(store)
        return store

    def close(self) -> None:
        for store in self._stores:
            store.close()
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> Spool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
