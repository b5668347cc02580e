"""Side files: what a log ships beside it (``kinect-line.mcap`` + ``kinect-line.map.ply``)."""

from __future__ import annotations

from pathlib import Path

LOG_SUFFIXES = (".mcap", ".bag")


def side_file_path(log_path: Path, suffix: str) -> Path:
    """``kinect-line.mcap`` + ``.map.ply`` -> ``kinect-line.map.ply`` (bag folders keep their name)."""
    stem = log_path.name[: -len(log_path.suffix)] if log_path.suffix in LOG_SUFFIXES else log_path.name
    return log_path.with_name(stem + suffix)
