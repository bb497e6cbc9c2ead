"""mapped_fit.least in one coordinate: never worse than its start (bounded Brent is local and never
evaluates a bound, so a least at a strength's null bound, the start of a profile, could be missed)."""

from __future__ import annotations

import numpy as np

from calib.validate import mapped_fit as MF


def _f(x):
    s = x[1]
    bump = min(1.0, 100.0 * s)  # least 0 at the bound s = 0, a wall up to 1 by s = 0.01
    return bump - 0.5 * np.exp(-(((s - 0.2) / 0.03) ** 2))  # an interior dip to 0.5 at s = 0.2


def test_least_keeps_a_start_at_the_bound_that_brent_misses():
    lows, highs = np.array([1e5, 0.0]), np.array([1e5, 0.3])
    x, f = MF.least(_f, lows, highs, np.array([1e5, 0.0]))
    assert f < 1e-12 and x[1] == 0.0  # Brent alone stops in the dip at 0.2 (f = 0.5)
    # from a start inside the dip it still finds the dip (the start is only a floor)
    x2, f2 = MF.least(_f, lows, highs, np.array([1e5, 0.25]))
    assert abs(x2[1] - 0.2) < 1e-3 and f2 < 0.55
