"""Atomic file writes: a temporary file in the target directory, then a rename.

An interrupted or failed write never leaves a half file: either the complete new
content is at ``path`` or ``path`` is exactly as it was before (absent or the old
content), and the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import functools
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Literal, overload

from formats.errors import UsageError

PathLike = str | os.PathLike[str]


@functools.lru_cache(maxsize=1)
def _default_mode() -> int:
    """File mode a plain ``open(path, "w")`` would give (0o666 minus the umask).

    Read once: querying the umask briefly sets it, which must not race other threads.
    """
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _fsync_dir(directory: Path) -> None:
    """Make the rename itself durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems refuse fsync on directories; the rename is still atomic
    finally:
        os.close(fd)


@overload
def atomic_write(path: PathLike, mode: Literal["w"] = "w", *,
                 encoding: str = "utf-8") -> contextlib.AbstractContextManager[IO[str]]: ...
@overload
def atomic_write(path: PathLike, mode: Literal["wb"], *,
                 encoding: str = "utf-8") -> contextlib.AbstractContextManager[IO[bytes]]: ...


def atomic_write(path: PathLike, mode: str = "w", *,
                 encoding: str = "utf-8") -> contextlib.AbstractContextManager[IO[str] | IO[bytes]]:
    """Open ``path`` for writing so that the file appears only once complete.

    Usage::

        with atomic_write(out / "trajectory.tum") as f:
            f.write(text)

    The data go to a temporary file in the same directory; on a clean exit it is
    flushed, fsync'ed and renamed over ``path`` (``os.replace``). On any exception
    (including ``KeyboardInterrupt``) the temporary file is deleted and ``path`` is
    left untouched. Text mode writes ``"\\n"`` line ends on every platform.

    Args:
        path: Destination file; its directory must exist.
        mode: ``"w"`` (text) or ``"wb"`` (binary).
        encoding: Text encoding for mode ``"w"``.

    Returns:
        A context manager yielding the open temporary file.

    Raises:
        ValueError: ``mode`` is not ``"w"`` or ``"wb"``.
        UsageError: The temporary file cannot be created (missing directory, no permission).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode must be 'w' or 'wb', got {mode!r}")
    return _atomic_write(Path(path), mode, encoding)


@contextlib.contextmanager
def _atomic_write(path: Path, mode: str, encoding: str) -> Iterator[IO[str] | IO[bytes]]:
    directory = path.parent
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as err:
        raise UsageError(f"{path}: cannot create a file in {directory}: {err.strerror}") from err
    tmp = Path(tmp_name)
    try:
        if mode == "wb":
            f: IO[str] | IO[bytes] = os.fdopen(fd, "wb")
        else:
            f = os.fdopen(fd, "w", encoding=encoding, newline="\n")
        with f:
            # mkstemp creates 0o600; give the result the mode an ordinary open() would.
            os.chmod(f.fileno(), _default_mode())
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        # Any failure (also Ctrl-C) must leave neither a temp file nor a changed target.
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    _fsync_dir(directory)


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: PathLike, text: str, *, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically with ``"\\n"`` line ends (see :func:`atomic_write`)."""
    with atomic_write(path, "w", encoding=encoding) as f:
        f.write(text)
