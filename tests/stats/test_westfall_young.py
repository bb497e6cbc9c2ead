"""Westfall-Young step-down minP (calib.stats.multiple.westfall_young) and the diagnosis family that
uses it (calib.stats.gls.bootstrap_family_p): what correlated tests cost, size and power against Holm."""

import numpy as np
import pytest
from scipy import stats

from calib.stats import gls as G
from calib.stats.multiple import holm, westfall_young


def test_identical_tests_cost_nothing_and_independent_ones_cost_sidak():
    rng = np.random.default_rng(1)
    u_obs = np.array([0.002, 0.4, 0.7, 0.9, 0.95])
    adj, first = westfall_young(u_obs, rng.uniform(size=(40000, 5)))
    sidak = 1 - (1 - 0.002) ** 5
    assert adj[0] == pytest.approx(sidak, rel=0.15) and first == pytest.approx(sidak * 40000, rel=0.15)
    assert np.all(np.diff(adj[np.argsort(u_obs)]) >= 0) and np.all(adj >= u_obs)
    same = np.repeat(rng.uniform(size=(40000, 1)), 5, axis=1)
    adj1, _ = westfall_young(u_obs, same)
    assert adj1[0] == pytest.approx(0.002, rel=0.25)
    nan = westfall_young(np.array([np.nan, 0.01]), rng.uniform(size=(1000, 2)))[0]
    assert np.isnan(nan[0]) and 0.005 < nan[1] < 0.02


def _family(rng, m, rho, shift, B):
    """One set of m two-sided z tests with equicorrelation rho (the first shifted), and B null draws of
    the same family: their analytic p values as pivots."""
    L = np.linalg.cholesky(rho * np.ones((m, m)) + (1 - rho) * np.eye(m))
    z = L @ rng.standard_normal(m)
    z[0] += shift
    draws = rng.standard_normal((B, m)) @ L.T
    return 2 * stats.norm.sf(abs(z)), 2 * stats.norm.sf(abs(draws))


@pytest.mark.parametrize("rho", [0.0, 0.8])
def test_family_wise_size_holds_and_correlated_tests_gain_power(rho):
    """Size at 5 % over 9 tests within its Monte Carlo band (independent and strongly correlated); with
    correlation, power above Holm's by a clear margin, never below it."""
    rng = np.random.default_rng(11 + int(10 * rho))
    sets, m, B = 600, 9, 800
    null = [westfall_young(*_family(rng, m, rho, 0.0, B))[0].min() < 0.05 for _ in range(sets)]
    size = np.mean(null)
    assert abs(size - 0.05) < 3.5 * np.sqrt(0.05 * 0.95 / sets), size
    wy = holm_hits = 0
    for _ in range(sets):
        u, d = _family(rng, m, rho, 3.3, B)
        wy += westfall_young(u, d)[0][0] < 0.05
        holm_hits += holm(u)[0] < 0.05
    if rho == 0.0:
        assert abs(wy - holm_hits) <= 0.05 * sets
    else:
        assert wy >= holm_hits + 0.04 * sets, (wy, holm_hits)  # measured: 466 against 424 of 600


def _cd(rng, C=6, n=3, K=3, stated=False):
    """A Gaussian condition set with two strongly correlated observables (a shared pile factor)."""
    g = np.repeat(np.arange(C), n)
    f = rng.normal(0.0, 1.0, (C * n, 1))
    y = 0.9 * f + 0.44 * rng.normal(0.0, 1.0, (C * n, 2))
    reps = rng.normal(0.0, 1.0, (C, 2, K))
    J = np.ones((C * n, 2, 1))
    sd = None
    if stated:
        y, g, J = y[::n], g[::n], J[::n]
        sd = np.ones((C, 2))
    cd, _ = G.from_rows(y, reps.mean(2)[g], g, J, dem_reps=reps[g], sd_rows=sd)
    return cd


def _pattern_family(cd, B=300, seed=5):
    """Two columns (a trend, a step) on each observable: four tests, their marginal bootstrap p, the
    family's adjusted p."""
    C = len(cd.labels)
    t = np.linspace(-1, 1, C)
    cols = []
    for v in (t, np.where(t > 0, 1.0, -1.0)):
        for j in range(2):
            R = np.zeros((C, 2, 1))
            R[:, j, 0] = v
            cols.append(R)
    w = G.Whitened(cd, cd.d, cd.J)
    obs, ps = [], []
    for R in cols:
        t0 = G.nested_test(w, w.X, G.whiten_cols(w, R))
        obs.append(t0["F"])
        ps.append(G.bootstrap_p(cd, cd.J, R, t0["F"], B=B, seed=seed))
    adj, how = G.bootstrap_family_p(cd, cd.J, cols, obs, ps, B=B, seed=seed)
    return np.array(ps), adj, how


def test_diagnosis_family_sits_between_the_tests_own_p_and_holm():
    rng = np.random.default_rng(4)
    for _ in range(20):
        ps, adj, how = _pattern_family(_cd(rng))
        assert how == "westfall-young"
        assert np.all(adj >= ps - 1e-12) and np.all(adj <= holm(ps) + 1e-12)
    ps, adj, how = _pattern_family(_cd(rng, stated=True))
    assert how == "holm" and np.allclose(adj, holm(ps))


def test_diagnosis_family_size_and_power_on_correlated_flanks():
    """Null sets: family-wise size at 5 % within its band; a trend on both correlated observables:
    the adjusted first p below Holm's in most sets (the flank tests share their evidence)."""
    rng = np.random.default_rng(8)
    sets = 150
    hits = sum(_pattern_family(_cd(rng), B=200, seed=i)[1].min() < 0.05 for i in range(sets))
    assert hits / sets < 0.05 + 3.5 * np.sqrt(0.05 * 0.95 / sets), hits
    lower = 0
    for i in range(40):
        cd = _cd(rng)
        cd.d[:, :] += 0.9 * np.linspace(-1, 1, len(cd.labels))[:, None]
        ps, adj, _ = _pattern_family(cd, B=200, seed=i)
        lower += adj.min() < holm(ps).min() * 0.8
    assert lower >= 30, lower
