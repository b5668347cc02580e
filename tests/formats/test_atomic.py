"""Atomic writes: complete file or nothing, never a temp file left behind."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from formats.atomic import atomic_write, atomic_write_bytes, atomic_write_text
from formats.errors import UsageError


class Boom(Exception):
    pass


def test_text_and_bytes_written(tmp_path: Path) -> None:
    atomic_write_text(tmp_path / "a.txt", "one\ntwo\n")
    atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01\xff")
    assert (tmp_path / "a.txt").read_bytes() == b"one\ntwo\n"
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01\xff"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.bin"]


def test_exception_leaves_no_file_and_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "out.tum"
    with pytest.raises(Boom), atomic_write(target, "w") as f:
        f.write("half a line")
        f.flush()
        assert list(tmp_path.iterdir()) != []  # the temp file exists meanwhile
        assert not target.exists()  # but the target only appears on success
        raise Boom
    assert list(tmp_path.iterdir()) == []


def test_existing_file_untouched_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "result.bin"
    target.write_bytes(b"old content")
    with pytest.raises(KeyboardInterrupt), atomic_write(target, "wb") as f:
        f.write(b"new")
        raise KeyboardInterrupt
    assert target.read_bytes() == b"old content"
    assert [p.name for p in tmp_path.iterdir()] == ["result.bin"]


def test_replaces_existing_file_on_success(tmp_path: Path) -> None:
    target = tmp_path / "result.txt"
    target.write_text("old")
    atomic_write_text(target, "new")
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["result.txt"]


def test_mode_like_plain_open(tmp_path: Path) -> None:
    atomic_write_text(tmp_path / "a.txt", "x")
    with open(tmp_path / "b.txt", "w") as f:
        f.write("x")
    mode_a = stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode)
    mode_b = stat.S_IMODE(os.stat(tmp_path / "b.txt").st_mode)
    assert mode_a == mode_b


def test_text_mode_writes_lf(tmp_path: Path) -> None:
    atomic_write_text(tmp_path / "a.txt", "x\ny\n")
    assert b"\r" not in (tmp_path / "a.txt").read_bytes()


def test_missing_directory_is_usage_error(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="no_such_dir"):
        atomic_write_text(tmp_path / "no_such_dir" / "a.txt", "x")


def test_bad_mode_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="mode"):
        atomic_write(tmp_path / "a.txt", "a")  # type: ignore[call-overload]
