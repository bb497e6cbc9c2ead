"""Error measures shared by the comparison, the diagnosis and the extension of a model."""

from __future__ import annotations

import numpy as np


def rmse(e, skipna: bool = True) -> float:
    """Root mean square of `e`; NaN when `e` is empty.

    skipna=True (default) averages the finite entries only (NaN when there is none); skipna=False
    averages every entry, so one NaN or inf makes the result NaN or inf (a missing prediction is
    not silently dropped).
    """
    e = np.asarray(e, float).ravel()
    if skipna:
        e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")
