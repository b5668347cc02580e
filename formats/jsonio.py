"""Canonical JSON for result files: sorted keys, indent 2, no NaN, numpy values converted.

The same object always gives the same bytes, so JSON outputs are deterministic.
"""

from __future__ import annotations

import enum
import json
import math
import os
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any

import numpy as np

from formats.atomic import atomic_write_text


def to_jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays, tuples, sets, enums and paths turned into JSON types.

    Raises:
        ValueError: A float is NaN or infinite (JSON has no such value), or a type is unknown.
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted(to_jsonable(v) for v in obj)
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, enum.Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, PurePath):
        return str(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"JSON cannot hold the non-finite number {obj}")
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise ValueError(f"cannot write a {type(obj).__name__} as JSON")


def dumps_canonical(obj: Any) -> str:
    """JSON text with sorted keys, indent 2 and a final newline."""
    return json.dumps(to_jsonable(obj), sort_keys=True, indent=2, allow_nan=False,
                      ensure_ascii=False) + "\n"


def write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as canonical JSON (see :func:`dumps_canonical`), atomically."""
    atomic_write_text(path, dumps_canonical(obj))
