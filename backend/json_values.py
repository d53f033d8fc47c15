"""Numpy values as plain Python that `json` can write: the one home of that conversion.

Two readers, two rules. Files (dataset manifests, artifact meta, reports, the CLI's --json)
use `json_default` with `json.dumps(default=...)`, so a NaN stays a NaN and `allow_nan=False`
can refuse it. Database rows use `jsonable`, which turns NaN and inf into null: PostgreSQL's
JSON type rejects NaN.
"""

from __future__ import annotations

import math
from pathlib import PurePath
from typing import Any

import numpy as np


def json_default(o):
    """`json.dumps(default=...)` for numpy scalars and arrays, and paths."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, PurePath):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def jsonable(result: Any) -> dict | None:
    """JSON-safe: numpy scalars and arrays to Python, NaN/inf to None, anything else unknown
    to its str. For the result and score rows that jobs write."""

    def walk(o):
        if isinstance(o, dict):
            return {str(k): walk(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [walk(v) for v in o]
        if isinstance(o, np.ndarray):
            return walk(o.tolist())
        if isinstance(o, np.generic):
            o = o.item()
        if isinstance(o, float):
            return o if math.isfinite(o) else None
        if o is None or isinstance(o, (str, int, bool)):
            return o
        return str(o)

    return None if result is None else walk(result)
