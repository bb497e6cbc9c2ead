"""Error measures shared by the comparison, the diagnosis and the extension of a model."""

from __future__ import annotations

import numpy as np


def rmse(e) -> float:
    """Root mean square of the finite entries of `e` (NaN when there is none)."""
    e = np.asarray(e, float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")
