"""``scanloc_cli.parallel``: figure jobs split between a forked child and this process."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from scanloc_cli.parallel import run_jobs


def _writer(path: Path, text: str):
    def job() -> list[Path]:
        path.write_text(f"{text} {os.getpid()}")
        return [path]
    return job


def test_jobs_write_their_files_and_paths_come_back_in_job_order(tmp_path: Path) -> None:
    jobs = [_writer(tmp_path / f"{k}.txt", str(k)) for k in range(3)]
    assert run_jobs(jobs) == [tmp_path / f"{k}.txt" for k in range(3)]
    pids = {(tmp_path / f"{k}.txt").read_text().split()[1] for k in range(3)}
    if (os.cpu_count() or 1) > 1 and sys.platform.startswith("linux"):
        assert len(pids) == 2  # the first job ran in another process


def test_a_failing_child_job_is_raised_here(tmp_path: Path) -> None:
    def broken() -> list[Path]:
        raise ValueError("no such axis")

    with pytest.raises(RuntimeError, match="ValueError: no such axis"):
        run_jobs([broken, _writer(tmp_path / "b.txt", "b")])
    assert (tmp_path / "b.txt").exists()  # this process's own jobs still ran


def test_a_failing_local_job_stops_the_child(tmp_path: Path) -> None:
    def broken() -> list[Path]:
        raise KeyError("x")

    with pytest.raises(KeyError):
        run_jobs([_writer(tmp_path / "a.txt", "a"), broken])


def test_alongside_runs_here_before_this_process_s_jobs(tmp_path: Path) -> None:
    order: list[str] = []

    def alongside() -> None:
        order.append(f"alongside {os.getpid()}")

    def local() -> list[Path]:
        order.append(f"local {os.getpid()}")
        return []

    run_jobs([_writer(tmp_path / "a.txt", "a"), local], alongside=alongside)
    assert order == [f"alongside {os.getpid()}", f"local {os.getpid()}"]
    run_jobs([local], alongside=alongside)  # no child: still before the jobs
    assert order[2:] == [f"alongside {os.getpid()}", f"local {os.getpid()}"]


def test_a_failing_alongside_stops_the_child_and_is_raised(tmp_path: Path) -> None:
    def broken() -> None:
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        run_jobs([_writer(tmp_path / "a.txt", "a"), _writer(tmp_path / "b.txt", "b")],
                 alongside=broken)
    assert not (tmp_path / "b.txt").exists()  # this process's jobs did not run after it
