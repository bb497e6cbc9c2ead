"""Heavy-tailed replicate piles: the pooled kurtosis, the dof their covariance is worth, and the stated
SDs' common allowance in the bootstrap (calib.stats.gls)."""

import numpy as np
import pytest
from scipy import stats

from calib.stats import gls as G


def _groups(rng, draw, G_, n, m=2):
    x = np.vstack([5.0 * g + draw(rng, (n, m)) for g in range(G_)])
    return x * np.array([1.0, 0.2])[:m], np.repeat(np.arange(G_), n)


MIX = (lambda r, s: r.standard_normal(s) * np.where(r.random(s) < 0.1, 2.0, 1.0), 3 * 2.5 / 1.3**2 - 3)
LAPLACE = (lambda r, s: r.laplace(0.0, 1.0, s), 3.0)
NORMAL = (lambda r, s: r.standard_normal(s), 0.0)


@pytest.mark.parametrize(
    "law, n, groups",
    [(MIX, 12, 400), (LAPLACE, 3, 1500), (NORMAL, 3, 1500), (NORMAL, 12, 400)],
)
def test_pooled_kurtosis_recovers_the_piles_excess_kurtosis(law, n, groups):
    """A normal scale mixture (sd 1, or 2 with probability 0.1: excess 3 E s^4 / (E s^2)^2 - 3) and the
    Laplace law (3), from deviations about group means (a deviation from the mean of 3 carries half the
    piles' kurtosis); Gaussian piles give 0."""
    draw, kappa = law
    x, g = _groups(np.random.default_rng(0), draw, groups, n)
    assert G.pooled_kurtosis(x, g) == pytest.approx(kappa, abs=0.2 + 0.15 * kappa)


def test_pooled_kurtosis_needs_ten_deviations():
    x, g = _groups(np.random.default_rng(0), lambda r, s: r.standard_normal(s), 2, 2, m=2)
    assert np.isnan(G.pooled_kurtosis(x, g))


@pytest.mark.parametrize("n, dof_t", [(3, 7)])
def test_kurtosis_dof_matches_the_scatter_of_the_pooled_variance(n, dof_t):
    """2 sigma^4 / Var(s^2) over many data sets (the dof of a scaled chi2 with that variance) against the
    formula at the true kurtosis, and the formula's own estimate averaged over the data sets."""
    rng = np.random.default_rng(11)
    kap = 6.0 / (dof_t - 4)
    Gn, reps = 8, 700
    nu = Gn * (n - 1)
    s2, est = [], []
    for _ in range(reps):
        x, g = _groups(rng, lambda r, s: r.standard_t(dof_t, s), Gn, n, m=1)
        S, _ = G.pooled_cov(x, g)
        s2.append(S[0, 0])
        if len(est) < 150:
            est.append(G.kurtosis_dof(x, g, nu)[0])
    s2 = np.asarray(s2) / (dof_t / (dof_t - 2))
    measured = 2.0 / np.var(s2)
    formula = 2.0 * nu**2 / (Gn * (2 * (n - 1) + kap * (n - 1) ** 2 / n))
    assert measured == pytest.approx(formula, rel=0.25)
    assert formula < 0.7 * nu  # heavy tails cost dof
    # from one data set of 8 small groups the kurtosis is under-estimated (a ratio of sample moments):
    # the correction goes part of the way, on average, and never credits more dof than nu
    assert formula < np.mean(est) < nu - 1 and max(est) <= nu


def test_gaussian_piles_keep_nearly_all_their_dof():
    rng = np.random.default_rng(5)
    nus = []
    for _ in range(300):
        x, g = _groups(rng, lambda r, s: r.standard_normal(s), 6, 4)
        nus.append(G.kurtosis_dof(x, g, 18)[0])
    assert np.median(nus) == 18 and np.mean(nus) > 16


def test_stated_sds_bootstrap_matches_the_analytic_f_reference():
    """With stated SDs the measurement covariance's error is one scale for every observable: the
    bootstrap's goodness-of-fit p then matches F(dof, nu) (here the DEM part is exact: nu = the stated
    SDs' dof), not the lighter tail of independent per-observable scales."""
    rng = np.random.default_rng(2)
    C, m = 10, 3
    y = rng.normal(0, 1, (C, m))
    f = np.zeros((C, m))
    J = np.ones((C, m, 1))
    cd, _ = G.from_rows(y, f, np.arange(C), J, sd_rows=np.ones((C, m)), sd_dem=np.zeros(m))
    assert cd.parts.get("stated")
    w = G.Whitened(cd)
    g = G.gof(w, w.X)
    for F in (2.0, 3.5):
        p_boot = G.bootstrap_p(cd, J, None, F, B=4000, seed=1)
        p_f = stats.f.sf(F, g["dof"], G.STATED_SD_DOF)
        assert p_boot == pytest.approx(p_f, rel=0.25)


def test_reference_piles_at_the_base_spec_add_dof_to_the_dem_covariance_not_to_the_mean():
    """dem_extra (a diagnosis's reference piles, at the base specs) is pooled into S_D only: four
    conditions sharing two base piles have 1 dof, with two reference piles 3; the prediction's pile count
    (the mean's K) stays 2, and the note says what was pooled."""
    rng = np.random.default_rng(4)
    C, n, m = 4, 3, 2
    base = np.repeat(rng.normal(30, 3, (1, m, 2)), C, 0)
    ref = np.repeat(rng.normal(30, 3, (1, m, 2)), C, 0)
    y = rng.normal(30, 1.5, (C * n, m))
    rows = lambda a: np.repeat(a, n, 0)  # noqa: E731
    g = np.repeat(np.arange(C), n)
    J = rows(np.ones((C, m, 1)))
    alone, _ = G.from_rows(y, rows(base.mean(2)), g, J, dem_reps=rows(base))
    pooled, _ = G.from_rows(y, rows(base.mean(2)), g, J, dem_reps=rows(base), dem_extra=rows(ref))
    assert alone.parts["nu_D"] == 1 and pooled.parts["nu_D"] == 3
    assert np.all(pooled.parts["K"] == 2) and np.all(alone.parts["K"] == 2)
    flat = np.concatenate([base[0], ref[0]], axis=1)  # (m, 4): the one distinct set's piles
    assert np.allclose(np.diag(pooled.parts["SD"]), flat.var(axis=1, ddof=1))
    assert any("pools 2 more piles" in s for s in pooled.notes)
