"""Child processes that never outlive the run that started them."""

from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1


def become_worker(parent_pid: int) -> None:
    """Call first in a forked helper process: Ctrl-C and SIGTERM are the parent's to handle
    (the parent stops its helpers), and on Linux the kernel sends SIGTERM when the parent dies,
    so a helper never keeps the caller's pipes open after a crash or a kill."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler inherited by fork
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        except (OSError, AttributeError):
            pass  # no prctl: the helper still ends at the closed pipe
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(0)
