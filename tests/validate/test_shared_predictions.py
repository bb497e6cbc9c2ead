"""Conditions that share their model piles share one prediction error (calib.stats.gls.stacked_cov):
the GLS against a direct dense implementation, its size, and the power it gains over counting that error
once per condition."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from calib.stats import gls as G

T = np.array([-14.0, -20.0, -8.0, -3.0])


def _rows(rng, slope=0.0, n=(3, 3, 3, 3), K=2, sd=2.5, sd_dem=2.5, m=1, shared=True, curve=None):
    """Measured piles per temperature, model piles shared by every condition (one base spec) or one set
    per condition; the truth a trend slope * (T - mean T) per observable (curve: another shape)."""
    C = len(T)
    base = 30.0 + 2.0 * np.arange(m)
    shape = (T - T.mean()) if curve is None else curve
    mu = base[None, :] + slope * shape[:, None]
    g = np.repeat(np.arange(C), n)
    y = mu[g] + rng.normal(0, sd, (len(g), m))
    reps = rng.normal(base[None, :, None], sd_dem, (1 if shared else C, m, K))
    reps = np.repeat(reps, C, axis=0) if shared else reps
    J = np.ones((C, m, 1))
    cd, _ = G.from_rows(y, reps.mean(2)[g], g, J[g], dem_reps=reps[g])
    s = np.repeat((T - T.mean())[:, None], m, axis=1)
    return cd, s


def _dense_gls_F(cd, s):
    """The nested F of column s beyond J written out with a dense covariance built from its parts:
    blockdiag(D S_w D / n_c) + (same set) D S_D D / K -- independent of stacked_cov's code."""
    p = cd.parts
    C, m = cd.d.shape
    idx = [(c, j) for c in range(C) for j in range(m)]
    V = np.zeros((C * m, C * m))
    for a, (c, j) in enumerate(idx):
        for b, (c2, j2) in enumerate(idx):
            dd = p["scale"][c, j] * p["scale"][c2, j2]
            if c == c2:
                V[a, b] += dd * p["Sw"][j, j2] / np.sqrt(p["n"][c, j] * p["n"][c2, j2])
            if p["share"][c] == p["share"][c2]:
                V[a, b] += dd * p["SD"][j, j2] / np.sqrt(p["K"][c, j] * p["K"][c2, j2])
    Vi = np.linalg.inv(V)
    d = cd.d.reshape(-1)
    X0 = cd.J.reshape(C * m, -1)
    X1 = np.column_stack([X0, s.reshape(-1)])

    def rss(X):
        b = np.linalg.solve(X.T @ Vi @ X, X.T @ Vi @ d)
        e = d - X @ b
        return float(e @ Vi @ e)

    Q0, Q1 = rss(X0), rss(X1)
    nu = cd.nu_nested()
    dof = C * m - X1.shape[1]
    return (Q0 - Q1) / ((Q1 + nu) / (dof + nu))


@pytest.mark.parametrize("m", [1, 2])
def test_whitened_system_is_the_dense_gls(m):
    rng = np.random.default_rng(11 + m)
    cd, s = _rows(rng, slope=0.1, n=(3, 2, 4, 3), m=m)
    assert len(np.unique(cd.parts["share"])) == 1
    w = G.Whitened(cd)
    t = G.nested_test(w, w.X, w.col(s))
    assert t["F"] == pytest.approx(_dense_gls_F(cd, s), rel=1e-9)
    # and the block-diagonal case is unchanged: one set of piles per condition
    cd2, s2 = _rows(rng, slope=0.1, n=(3, 2, 4, 3), m=m, shared=False)
    w2 = G.Whitened(cd2)
    assert G.nested_test(w2, w2.X, w2.col(s2))["F"] == pytest.approx(_dense_gls_F(cd2, s2), rel=1e-9)


def test_the_shared_error_drops_out_of_a_within_set_trend():
    """One set, a base column that spans the common level: the trend's GLS estimate does not depend on
    how large the shared model error is (it is a common level), only on the measured scatter."""
    cd, s = _rows(np.random.default_rng(5), slope=0.1)
    est = []
    for f in (1.0, 100.0):
        cd.parts["SD"] = cd.parts["SD"] * f
        cd.V = G.compose_V(cd.parts)
        w = G.Whitened(cd)
        est.append(G.nested_test(w, w.X, w.col(s))["estimate"][0])
    assert est[0] == pytest.approx(est[1], rel=1e-8)


def _rate(slope, reps, seed, alpha, bootstrap=0, **kw):
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(reps):
        cd, s = _rows(rng, slope=slope, **kw)
        w = G.Whitened(cd)
        t = G.nested_test(w, w.X, w.col(s))
        p = t["p_value"]
        if bootstrap:
            p = G.bootstrap_p(cd, cd.J, s[:, :, None], t["F"], B=bootstrap, seed=1)
        hits += p < alpha
    return hits / reps


def test_size_of_the_trend_test_with_shared_piles():
    """No trend, 4 conditions x 3 piles, K = 2 shared model piles as noisy as the measured ones: the
    analytic F test's size at 5 % is near nominal (400 sets; SE 1.1 %), and with unequal piles too."""
    assert 0.025 <= _rate(0.0, 400, 21, 0.05) <= 0.08
    assert 0.025 <= _rate(0.0, 400, 22, 0.05, n=(2, 4, 3, 2)) <= 0.08


def test_power_gained_by_counting_the_shared_error_once():
    """A second generator (the trend as a saturating curve, heavier model scatter): counting the shared
    prediction error once (the full covariance) has clearly more power than the block-diagonal
    treatment that counted it per condition, on the same data sets."""
    curve = 10.0 * np.tanh((T - T.mean()) / 8.0)
    rng = np.random.default_rng(31)
    full = block = 0
    for _ in range(150):
        cd, s = _rows(rng, slope=0.35, sd_dem=4.0, curve=curve)
        w = G.Whitened(cd)
        full += G.nested_test(w, w.X, w.col(s))["p_value"] < 0.01
        cd.parts = {**cd.parts, "share": np.arange(len(T))}  # as if every condition had its own piles
        w = G.Whitened(cd)
        block += G.nested_test(w, w.X, w.col(s))["p_value"] < 0.01
    assert full / 150 > block / 150 + 0.15
    assert full >= 2 * block


def test_bootstrap_p_is_uniform_under_the_null_with_shared_piles():
    """The parametric bootstrap draws the shared error once per set: its p values under the null are
    close to uniform (KS over 120 sets, B = 200)."""
    rng = np.random.default_rng(41)
    ps = []
    for i in range(120):
        cd, s = _rows(rng, slope=0.0, m=2, n=(3, 2, 3, 3))
        w = G.Whitened(cd)
        t = G.nested_test(w, w.X, w.col(s))
        ps.append(G.bootstrap_p(cd, cd.J, s[:, :, None], t["F"], B=200, seed=i))
    assert stats.kstest(ps, "uniform").pvalue > 0.001
