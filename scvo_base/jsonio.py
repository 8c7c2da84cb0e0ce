"""Plain-JSON values from numpy / Path / tuple containers, and atomic JSON files.

JSON has no NaN or Infinity (``json.dumps`` would write the non-standard ``NaN``), so a non-finite
float becomes ``null`` everywhere: in ``metrics.json``, ``graph.json`` and ``Sequence.describe()``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

__all__ = ["jsonable", "write_json"]


def jsonable(x):
    """``x`` with dict keys as str, tuples/arrays as lists, numpy scalars as Python, Paths as str,
    NaN/Inf as None."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json(path: str | os.PathLike, data) -> None:
    """Write ``jsonable(data)`` as indented JSON, atomically (a temporary file, then rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)
