"""Plain JSON values from results: NaN/inf become null, numpy scalars, arrays and paths become Python ones.

The one NaN-to-JSON rule of the package: result files (stage.json, CLI --json) write a missing number as null.
The run cache's own files keep NaN as NaN (`finite_only=False`), since they are read back only by Python.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def plain(v, finite_only: bool = True):
    """A JSON-serialisable copy of `v` (dicts, lists, numbers, numpy scalars and arrays, paths)."""
    if isinstance(v, dict):
        return {str(k): plain(x, finite_only) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [plain(x, finite_only) for x in v]
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) or not finite_only else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, Path):
        return str(v)
    return v
