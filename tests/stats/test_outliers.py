import numpy as np
import pytest
from scipy import stats

from calib.stats.design import central_composite
from calib.stats.outliers import (
    iterate_outliers,
    kde_quantile,
    paper_rule,
    plotting_positions,
    studentized_outliers,
)
from calib.stats.rsm import QuadraticRSM

F = list("ABCD")
D = central_composite(F, n_centre=14)
X = D[F]
MU = (40 + 2 * X.A - X.B + 0.5 * X.A * X.C + 0.8 * X.D**2).to_numpy()


def _fit(y):
    return QuadraticRSM(F).fit(X, y)


def test_paper_rule_mechanics():
    e = np.array([0.1, -0.2, 0.05, 3.0, -0.1, 0.2, 0.0, -0.05, 0.15, -0.15])
    r = paper_rule(e)
    assert np.allclose(r.z, stats.norm.ppf((np.arange(1, 11) - 0.5) / 10))
    assert np.allclose(r.reference, e.mean() + e.std(ddof=1) * r.z)
    assert np.allclose(r.delta, np.abs(r.reference - np.sort(e)))
    assert stats.gaussian_kde(r.delta).integrate_box_1d(-np.inf, r.threshold) == pytest.approx(0.95)
    # masking: one gross outlier in 10 inflates σ, the reference line steepens, and nothing is flagged
    assert r.flagged == []
    e = np.random.default_rng(0).normal(0, 1, 30)
    e[7] = 6.0
    assert paper_rule(e).flagged == [7]
    assert np.allclose(plotting_positions(4, "blom"), stats.norm.ppf((np.arange(1, 5) - 0.375) / 4.25))
    assert kde_quantile(np.array([1.0, 1.0])) == 1.0


def test_paper_rule_false_flag_rate_is_high():
    """Documents the defect: on clean data the rule flags something in almost every dataset."""
    rng = np.random.default_rng(0)
    hits = [bool(paper_rule(_fit(MU + rng.normal(0, 0.5, 38)).resid_).flagged) for _ in range(200)]
    assert np.mean(hits) > 0.5


def test_studentized_clean_and_planted():
    rng = np.random.default_rng(1)
    clean = [bool(studentized_outliers(_fit(MU + rng.normal(0, 0.5, 38))).flagged) for _ in range(200)]
    assert np.mean(clean) < 0.12  # nominal ≤ 5 % (Bonferroni)
    found = 0
    for _ in range(50):
        y = MU + rng.normal(0, 0.5, 38)
        j = rng.integers(38)
        y[j] += 10 * 0.5
        s = studentized_outliers(_fit(y))
        found += s.flagged == [j]
    assert found >= 40
    m = _fit(MU + rng.normal(0, 0.5, 38))
    s = studentized_outliers(m)
    assert s.bound == pytest.approx(stats.t.ppf(1 - 0.05 / 76, 38 - 15 - 1))
    # deleted residual formula against statsmodels
    import statsmodels.api as sm

    r = sm.OLS(m.y_, m.M_).fit()
    assert np.allclose(s.t, r.get_influence().resid_studentized_external)


def test_iteration_keeps_groups_and_averages():
    rng = np.random.default_rng(2)
    y = MU + rng.normal(0, 0.5, 38)
    y[5] += 6.0
    calls = []

    def rerun(rows):
        calls.append(list(rows.index))
        return [[MU[i] + rng.normal(0, 0.5), MU[i] + rng.normal(0, 0.5)] for i in rows.index]

    rounds = iterate_outliers(X.assign(y=y), F, "y", rerun=rerun, max_reruns=10, rule="studentized")
    assert rounds[0].group == 1 and 5 in rounds[0].flagged
    assert not rounds[-1].flagged
    assert len(rounds) == len(calls) + 1
    assert rounds[1].data.loc[5, "n_rep"] == 3
    assert rounds[1].data.loc[5, "y"] != y[5]
    assert rounds[0].data.loc[5, "y"] == y[5]  # earlier groups are kept unchanged
    assert "A" in rounds[-1].equation
    first = iterate_outliers(X.assign(y=y), F, "y", rerun=None)
    assert len(first) == 1


def test_iteration_cap():
    rng = np.random.default_rng(3)
    y = MU + rng.normal(0, 0.5, 38)
    rounds = iterate_outliers(
        X.assign(y=y), F, "y", max_reruns=2, rerun=lambda rows: list(MU[rows.index] + 5.0)
    )  # re-runs always bad
    assert len(rounds) <= 3
