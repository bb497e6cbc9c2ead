"""Plain JSON values from results: NaN/inf become null, numpy scalars and paths become Python ones."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def plain(v):
    """A JSON-serialisable copy of `v` (dicts, lists, numbers, numpy scalars, paths)."""
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, Path):
        return str(v)
    return v
