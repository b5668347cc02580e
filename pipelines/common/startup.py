"""Inputs held back until a runner can start (bounded), instead of reading a log twice.

A runner often needs something before it can use its first input — the initial pose from the
first ground-truth message, a sensor's extrinsic from ``/tf_static`` — and in a time-ordered
stream that message may come a little after the first inputs. The runner holds those inputs
here and replays them, in order, once it can start. The hold tells when it spans more than
``max_span_s`` of message time (:meth:`StartHold.full`); the runner then either gives up waiting
or drops the oldest inputs (:meth:`StartHold.drop_oldest`, counted), so memory stays bounded
when the awaited message is late or never comes.
"""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Iterator
from typing import Any

from formats.errors import DataError

Held = tuple[str, int, Any]  # role, t_ns, record


@contextlib.contextmanager
def replaying(role: str, t_ns: int) -> Iterator[None]:
    """Around the dispatch of a held input (held for the start, or a scan waiting for its
    odometry): a ``DataError`` it raises (of whatever class) gets ``held = (role, t_ns)``, so
    that the error can name that input rather than the message whose arrival released it,
    which is the one being fed."""
    try:
        yield
    except DataError as err:
        if getattr(err, "held", None) is None:
            err.held = (role, int(t_ns))  # type: ignore[attr-defined]
        raise


class StartHold:
    """A FIFO of ``(role, t_ns, record)`` meant to cover at most ``max_span_s`` of message time."""

    def __init__(self, max_span_s: float) -> None:
        if not max_span_s > 0:
            raise ValueError(f"max_span_s must be > 0, got {max_span_s}")
        self.max_span_ns = int(round(max_span_s * 1e9))
        self._items: deque[Held] = deque()
        self._newest: int | None = None
        self.dropped = 0  # inputs given up (drop_oldest)

    def push(self, role: str, t_ns: int, record: Any) -> None:
        self._items.append((role, t_ns, record))
        self._newest = t_ns if self._newest is None else max(self._newest, t_ns)

    def __len__(self) -> int:
        return len(self._items)

    def full(self) -> bool:
        """True when the held inputs span ``max_span_s`` or more."""
        return bool(self._items) and self._newest - self._items[0][1] >= self.max_span_ns

    def items(self) -> list[Held]:
        """What is held, oldest first (a copy)."""
        return list(self._items)

    def peek(self) -> Held:
        return self._items[0]

    def pop(self) -> Held:
        item = self._items.popleft()
        if not self._items:
            self._newest = None
        return item

    def drop_oldest(self) -> None:
        self.pop()
        self.dropped += 1
