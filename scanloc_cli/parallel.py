"""Run independent output jobs (figures) on two cores: one in a forked child, the rest here.

Figures are rendered from data already in memory, so a forked child needs nothing sent to it and
writes its own files (atomically, like every output). Only the list of written paths, or a
one-line error, comes back through a pipe. Without ``fork`` (not Linux) or with one core the
jobs run one after the other in this process.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

Job = Callable[[], list[Path]]


def _fork_available() -> bool:
    return sys.platform.startswith("linux") and (os.cpu_count() or 1) > 1


def run_jobs(jobs: Sequence[Job], alongside: Callable[[], None] | None = None) -> list[Path]:
    """Run ``jobs`` (each returns the paths it wrote) and return all paths, in job order.

    The first job runs in a forked child while this process runs ``alongside`` (other work of
    the caller's, e.g. writing files: it overlaps the child's figure) and then the other jobs. An
    exception in the child is raised here as a ``RuntimeError`` naming it (the child's own
    traceback is lost, as it would be a bug: rerun with one core, ``taskset -c 0``, to see it).
    """
    if len(jobs) < 2 or not _fork_available():
        if alongside is not None:
            alongside()
        return [p for job in jobs for p in job()]
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(jobs[0], send, os.getpid()), daemon=True)
    child.start()
    send.close()
    try:
        if alongside is not None:
            alongside()
        rest = [p for job in jobs[1:] for p in job()]
        try:
            status, payload = recv.recv()
        except EOFError:
            status, payload = "error", f"the figure process died (exit code {child.exitcode})"
        child.join()
    finally:
        if child.is_alive():
            child.terminate()
            child.join()
        recv.close()
    if status != "ok":
        raise RuntimeError(f"figure job failed: {payload}")
    return [Path(p) for p in payload] + rest


def _child(job: Job, send: multiprocessing.connection.Connection, parent_pid: int) -> None:
    from pipelines.common.procs import become_worker

    become_worker(parent_pid)
    try:
        send.send(("ok", [str(p) for p in job()]))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        send.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        send.close()
