"""EKF extraction and tracking of polar line segments from a scanning range sensor
(Pears 2000, Robotics and Autonomous Systems 33): one EKF cycle per range sample, vehicle motion
compensated inside the scan, bounding rays, bootstrap and the six track operations.

Public API: :class:`~pipelines.lines.config.LinesConfig`,
:class:`~pipelines.lines.tracker.LineTracker`, :class:`~pipelines.lines.tracker.SensorGeometry`,
:class:`~pipelines.lines.tracker.ScanSamples`, :class:`~pipelines.lines.tracker.ScanReport`,
:class:`~pipelines.lines.tracker.TrackEvent`; the models in :mod:`pipelines.lines.model` and
:mod:`pipelines.lines.bootstrap`. See ``docs/lines.md``.
"""

from __future__ import annotations

import importlib
from typing import Any

# Imported on first use (PEP 562): the tracker pulls in numba, and every ``scanloc`` command
# imports this package through the registry's spec.
_HOME = {"LinesConfig": "pipelines.lines.config", "LineTracker": "pipelines.lines.tracker",
         "ScanRecord": "pipelines.lines.tracker", "ScanReport": "pipelines.lines.tracker",
         "ScanSamples": "pipelines.lines.tracker", "SensorGeometry": "pipelines.lines.tracker",
         "TrackEvent": "pipelines.lines.tracker"}

__all__ = sorted(_HOME)


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_HOME[name]), name)
