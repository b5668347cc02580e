"""Depth pixels to metres, one rule for raw and compressed depth images (``docs/formats.md``):
16UC1 is millimetres with 0 for no return; 32FC1 is metres with 0, negative and non-finite
values for none. Both give float32 metres with NaN where there is no depth."""

from __future__ import annotations

import functools

import numpy as np


@functools.cache
def _millimetre_table() -> np.ndarray:
    """``float32(v) / 1000`` for every 16-bit ``v`` (65 536 entries, 256 kB), NaN for 0: a
    16UC1 depth image's metres by one table lookup per pixel (half the time of dividing and
    masking, the same values)."""
    lut = np.arange(65536, dtype=np.float32) / np.float32(1000.0)
    lut[0] = np.nan
    lut.flags.writeable = False
    return lut


def metres_from_millimetres(px: np.ndarray) -> np.ndarray:
    """16-bit millimetre pixels -> float32 metres, NaN for 0."""
    return np.take(_millimetre_table(), px)


def nan_where_no_depth(depth: np.ndarray) -> np.ndarray:
    """Metres in place: NaN where a value is not finite or not positive; returns ``depth``."""
    depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    return depth
