"""Cones of grains of known height, rendered the way the runner renders a pile (calib.measure.observables)."""

from __future__ import annotations

import numpy as np

from calib.measure.observables import Grains


def grain_cone(rng, height: float, radius: float = 0.021, r_grain: float = 0.00165) -> Grains:
    """Grains packed under a cone of the given height (m) on a platform of `radius` (m)."""
    n = 4000
    x, y = rng.uniform(-radius, radius, (2, n))
    z = rng.uniform(0, height, n)
    keep = z + r_grain <= height * (1 - np.hypot(x, y) / radius)
    xyz = np.stack([x[keep], y[keep], z[keep] + r_grain], axis=1)
    return Grains(xyz, np.full(len(xyz), r_grain), np.ones(len(xyz), int))
