"""The bootstrap's null for covariances whose own piles are too few for their correlations (stated SDs,
variances only): calibrated against the correlation pooled over every replicate pile
(calib.stats.gls._null_correlation), while the tests whiten with the variances only."""

import numpy as np
import pytest

from calib.stats import gls as G


def _set(rng, rho=0.8, C=8, K=4, trend=0.0):
    """One measured pile per condition (stated SDs, exact), two observables correlated rho in measured and
    model piles alike, every condition on one base spec (K model piles: K - 1 dof, too few for a full
    covariance); a trend column on both observables, optionally present in the data."""
    L = np.linalg.cholesky(np.array([[1, rho], [rho, 1]]))
    t = np.linspace(-1, 1, C)
    y = rng.standard_normal((C, 2)) @ L.T + trend * t[:, None]
    reps = np.repeat((rng.standard_normal((K, 2)) @ L.T * 0.5).T[None], C, axis=0)
    cd, _ = G.from_rows(
        y, reps.mean(2), np.arange(C), np.ones((C, 2, 1)), dem_reps=reps, sd_rows=np.ones((C, 2))
    )
    return cd, np.repeat(t[:, None, None], 2, axis=1)


def _p(cd, R, seed):
    w = G.Whitened(cd, cd.d, cd.J)
    t0 = G.nested_test(w, w.X, G.whiten_cols(w, R))
    return G.bootstrap_p(cd, cd.J, R, t0["F"], B=300, seed=seed)


def test_a_column_on_two_correlated_observables_keeps_its_size():
    """Measured: 16 % at 5 % and 6 % at 1 % with the correlation taken as 0 in the null (300 sets);
    with the pooled correlation 6 % and 1 %."""
    rng = np.random.default_rng(1)
    ps = np.array([_p(*_set(rng), seed=i) for i in range(300)])
    se = np.sqrt(0.05 * 0.95 / len(ps))
    assert np.mean(ps < 0.05) < 0.05 + 3.5 * se and np.mean(ps < 0.01) <= 0.03
    cd, _ = _set(rng)
    assert any("pooled (3 dof" in n for n in cd.notes) and "Sw_null" in cd.parts and "SD_null" in cd.parts


def test_the_null_carries_the_pooled_correlation_and_the_whitening_does_not():
    rng = np.random.default_rng(2)
    cd, _ = _set(rng, C=8, K=40)  # 39 dof: the pooled correlation is near 0.8
    assert "SD_null" not in cd.parts  # 39 dof: the model part has its own full covariance
    r = cd.parts["Sw_null"][0, 1] / np.sqrt(cd.parts["Sw_null"][0, 0] * cd.parts["Sw_null"][1, 1])
    assert r == pytest.approx(0.8, abs=0.1)
    assert cd.parts["Sw"][0, 1] == 0.0  # the tests' whitening: variances only
    # the null knows the observables move together: a column on their difference is now the hard one to
    # reach by chance, a column on their sum the easy one
    C = len(cd.labels)
    t = np.linspace(-1, 1, C)
    both = np.repeat(t[:, None, None], 2, axis=1)
    diff = both * np.array([1.0, -1.0])[None, :, None]
    q_both = G.bootstrap_quantile(cd, cd.J, both, level=0.95, B=2000, seed=3)
    q_diff = G.bootstrap_quantile(cd, cd.J, diff, level=0.95, B=2000, seed=3)
    assert q_both > 2 * q_diff


def test_a_trend_is_still_found():
    rng = np.random.default_rng(4)
    ps = np.array([_p(*_set(rng, trend=2.0), seed=i) for i in range(60)])
    assert np.mean(ps < 0.05) > 0.6
