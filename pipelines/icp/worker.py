"""A process that prepares scans (:func:`prepare_scan`) while the filters run in this one.

One child process and one pipe, and no helper threads here: a thread in this process (as
``concurrent.futures`` starts) would take the GIL from the filters at every hand-off. Requests
and results travel in order; the caller takes each result (:meth:`Pending.result`) before it
sends the next scan, so the child is always idle and reading when a scan arrives, and the two
sides never both wait on a full pipe.
"""

from __future__ import annotations

import multiprocessing
import os
import traceback
from collections import deque
from typing import Any

import numpy as np

from pipelines.common.procs import become_worker
from pipelines.icp.config import IcpConfig
from pipelines.icp.localizer import prepare_scan

Prepared = tuple[np.ndarray, np.ndarray]


class Pending:
    """A scan sent to the worker; :meth:`result` waits for its points and normals."""

    def __init__(self, worker: ScanWorker | None, value: Prepared | None = None) -> None:
        self._worker = worker
        self._value = value
        self._error: str | None = None

    def result(self) -> Prepared:
        while self._value is None:
            if self._error is not None:
                raise RuntimeError(self._error)
            assert self._worker is not None
            self._worker._receive_one()
        return self._value


class ScanWorker:
    """Prepare scans in a child process (forked where the platform allows, else spawned).

    Args:
        cfg: the ICP parameters every request uses.
    """

    def __init__(self, cfg: IcpConfig) -> None:
        methods = multiprocessing.get_all_start_methods()
        ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_serve, args=(child, cfg, os.getpid()), daemon=True,
                                 name="scanloc-scan-worker")
        self._proc.start()
        child.close()
        self._waiting: deque[Pending] = deque()

    def submit(self, xyz: np.ndarray, seed_words: tuple[int, ...]) -> Pending:
        """Send one scan; earlier results are taken first (see the module docstring)."""
        while self._waiting:
            self._waiting[0].result()
        try:
            self._conn.send((np.ascontiguousarray(xyz), seed_words))
        except OSError as exc:
            raise RuntimeError(f"the scan worker died (exit code {self._proc.exitcode})") from exc
        pending = Pending(self)
        self._waiting.append(pending)
        return pending

    def _receive_one(self) -> None:
        try:
            status, payload = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise RuntimeError(f"the scan worker died (exit code {self._proc.exitcode})") from exc
        pending = self._waiting.popleft()
        if status == "ok":
            pending._value = payload
        else:
            pending._error = f"the scan worker failed: {payload}"

    def close(self) -> None:
        """Stop the child (results not taken are dropped)."""
        if self._proc.is_alive():
            try:
                self._conn.send(None)
            except OSError:
                pass
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join()
        self._conn.close()


def _serve(conn: Any, cfg: IcpConfig, parent_pid: int) -> None:
    become_worker(parent_pid)  # Ctrl-C / SIGTERM are the parent's; dies with the parent
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if request is None:
            return
        xyz, seed_words = request
        try:
            reply: tuple[str, Any] = ("ok", prepare_scan(xyz, cfg, seed_words))
        except Exception:  # noqa: BLE001 - a bug; the parent raises it with this text
            reply = ("error", traceback.format_exc(limit=5).strip().splitlines()[-1])
        conn.send(reply)
