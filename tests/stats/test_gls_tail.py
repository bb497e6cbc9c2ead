"""The bootstrap p value beyond the draws' reach (calib.stats.gls.bootstrap_p): redrawn with
TAIL_DRAWS times the draws before the analytic F tail is extrapolated."""

import numpy as np
import pytest

from calib.stats import gls as G


def _cd(rng, C=6, n=3, K=3):
    """A small Gaussian condition set: 2 observables, n measured and K model piles per condition."""
    g = np.repeat(np.arange(C), n)
    y = rng.normal(0.0, 1.0, (C * n, 2))
    reps = rng.normal(0.0, 1.0, (C, 2, K))
    J = np.ones((C * n, 2, 1))
    cd, _ = G.from_rows(y, reps.mean(2)[g], g, J, dem_reps=reps[g])
    return cd


def test_a_p_beyond_the_draws_is_the_p_of_ten_times_the_draws():
    cd = _cd(np.random.default_rng(3))
    A, R = cd.J, np.arange(12.0).reshape(6, 2, 1) - 5.5
    B = 200
    far = G.bootstrap_quantile(cd, A, R, level=0.985, B=B, seed=7)  # about 3 of 200 draws reach it
    hi = G.bootstrap_p(cd, A, R, far, B=B * G.TAIL_DRAWS, seed=7)  # about 30 of 2000: their own p
    assert hi * (B * G.TAIL_DRAWS + 1) == pytest.approx(round(hi * (B * G.TAIL_DRAWS + 1)), abs=1e-6)
    assert G.bootstrap_p(cd, A, R, far, B=B, seed=7) == pytest.approx(hi, rel=1e-12)
    near = G.bootstrap_quantile(cd, A, R, level=0.8, B=B, seed=7)  # within reach: the 200 draws' own p
    k = G.bootstrap_p(cd, A, R, near, B=B, seed=7) * (B + 1)
    assert k == pytest.approx(round(k), abs=1e-6) and 30 <= k <= 50
