"""An output folder written as a whole: staged beside it, then swapped in.

A run writes into a hidden staging folder next to ``--out`` and, once every file is written,
puts it in the place of ``--out`` in two renames. So a folder that held an earlier run is
replaced as a whole (no stale file of the earlier run survives beside the new ones), a run that
stops before it has written anything leaves ``--out`` as it was, and a reader never sees a
half-written folder. A folder that holds anything but an earlier run is not replaced unless the
user asks (``force``), and a folder holding an input of the run never is.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path

from formats.errors import UsageError

RUN_MARKER = "manifest.json"  # what makes a folder an earlier scanloc run


def _is_inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
    except ValueError:
        return False
    return True


class OutputFolder:
    """``--out DIR``, checked before the run and written through :attr:`staging`.

    Args:
        out_dir: the folder the user named.
        inputs: the run's input files or folders; ``out_dir`` must not hold any of them.
        force: replace a non-empty ``out_dir`` that is not an earlier run.

    Raises:
        UsageError: ``out_dir`` is a file, holds an input, holds other files (without
            ``force``), or its parent cannot be created.
    """

    def __init__(self, out_dir: Path, inputs: Iterable[Path] = (), *, force: bool = False) -> None:
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise UsageError(f"--out {self.out_dir}: is a file, not a folder")
        for p in inputs:
            if Path(p).exists() and _is_inside(Path(p), self.out_dir):
                raise UsageError(f"--out {self.out_dir}: holds the input {p}; choose another "
                                 "output folder")
        if self.out_dir.is_dir() and any(self.out_dir.iterdir()) \
                and not (self.out_dir / RUN_MARKER).is_file() and not force:
            raise UsageError(f"--out {self.out_dir}: not empty and not an earlier scanloc run; "
                             "choose another folder or pass --force to replace it")
        self._staging: Path | None = None

    @property
    def staging(self) -> Path:
        """The hidden folder the outputs are written to (created on first use)."""
        if self._staging is None:
            parent = self.out_dir.absolute().parent
            try:
                parent.mkdir(parents=True, exist_ok=True)
                self._staging = Path(tempfile.mkdtemp(prefix=f".{self.out_dir.name}.scanloc-",
                                                      dir=parent))
            except OSError as err:
                raise UsageError(f"--out {self.out_dir}: cannot create a folder there "
                                 f"({err.strerror or err})") from err
        return self._staging

    @property
    def started(self) -> bool:
        return self._staging is not None

    def commit(self) -> None:
        """Put the staged folder in the place of ``out_dir`` (replacing what was there)."""
        if self._staging is None:
            return
        old = None
        if self.out_dir.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{self.out_dir.name}.scanloc-old-",
                                        dir=self.out_dir.absolute().parent))
            os.rename(self.out_dir, old / "previous")
        os.rename(self._staging, self.out_dir)
        self._staging = None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def discard(self) -> None:
        """Remove the staged folder (``out_dir`` is left as it was)."""
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
