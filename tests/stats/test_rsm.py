import numpy as np
import pandas as pd
import pytest
import statsmodels.api as sm
import statsmodels.formula.api as smf

from calib.errors import UserError
from calib.stats.design import central_composite
from calib.stats.rsm import QuadraticRSM

F = list("ABCD")


def _ccd(seed=1, sigma=0.5):
    d = central_composite(F, n_centre=14)
    rng = np.random.default_rng(seed)
    X = d[F]
    y = 40 + 2 * X.A - X.B + 0.5 * X.A * X.C + 0.8 * X.D**2 + rng.normal(0, sigma, len(d))
    return X, np.asarray(y)


def _formula(m):
    return "y ~ " + " + ".join(t if "^" not in t else f"I({t[0]} ** 2)" for t in m.term_names[1:])


def test_matches_statsmodels_ols_and_anova_typ3():
    X, y = _ccd()
    m = QuadraticRSM(F).fit(X, y)
    r = smf.ols(_formula(m), X.assign(y=y)).fit()
    assert np.allclose(m.coef_, r.params.values, atol=1e-10)
    assert np.allclose(m.bse(), r.bse.values)
    a = sm.stats.anova_lm(r, typ=3)
    ours = m.anova()
    terms = m.term_names[1:]
    assert np.allclose(ours.loc[terms, "sum_sq"].values, a["sum_sq"].values[1:-1])
    assert np.allclose(ours.loc[terms, "p"].values, a["PR(>F)"].values[1:-1])
    assert ours.loc["Residual", "sum_sq"] == pytest.approx(a.loc["Residual", "sum_sq"])
    assert ours.loc["Model", "F"] == pytest.approx(r.fvalue)
    assert ours.loc["Model", "p"] == pytest.approx(r.f_pvalue)
    s = m.fit_statistics()
    assert s["r2"] == pytest.approx(r.rsquared) and s["adj_r2"] == pytest.approx(r.rsquared_adj)
    infl = r.get_influence()
    press = np.sum((r.resid / (1 - infl.hat_matrix_diag)) ** 2)
    assert s["pred_r2"] == pytest.approx(1 - press / r.centered_tss)
    assert s["cv_pct"] == pytest.approx(100 * np.sqrt(r.mse_resid) / y.mean())
    # adequate precision, Design-Expert definition
    assert s["adeq_precision"] == pytest.approx(np.ptp(r.fittedvalues) / np.sqrt(15 * r.mse_resid / 38))
    pi = m.predict_interval(X.iloc[:3], 0.05)
    sp = r.get_prediction(X.iloc[:3]).summary_frame(alpha=0.05)
    assert np.allclose(pi["lower"], sp["obs_ci_lower"]) and np.allclose(pi["upper"], sp["obs_ci_upper"])


def test_weighted_matches_statsmodels_wls():
    X, y = _ccd(seed=2)
    w = np.random.default_rng(0).integers(1, 4, len(y)).astype(float)
    m = QuadraticRSM(F).fit(X, y, weights=w)
    r = smf.wls(_formula(m), X.assign(y=y), weights=w).fit()
    assert np.allclose(m.coef_, r.params.values)
    a = sm.stats.anova_lm(r, typ=3)
    assert np.allclose(m.anova().loc[m.term_names[1:], "sum_sq"].values, a["sum_sq"].values[1:-1])
    assert m.fit_statistics()["r2"] == pytest.approx(r.rsquared)


def test_lack_of_fit_known_answer():
    # 3x3 grid + 3 extra centre runs; centre values 0, 1, −1, 0 (pure error SS = 2 exactly), a spike of 2 at
    # one corner (lack of fit), zero elsewhere.
    g = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)]
    X = pd.DataFrame(g + [(0, 0)] * 3, columns=["A", "B"])
    base = np.zeros(len(X))
    base[9:] = [1.0, -1.0, 0.0]  # centre replicates scatter: pure error
    base[8] = 2.0  # corner (1,1) deviates: lack of fit
    m = QuadraticRSM(["A", "B"]).fit(X, base)
    an = m.anova()
    # pure error: centre runs (row 4 and 9..11) values 0,1,−1,0 → SS = 2, df = 3
    assert an.loc["Pure Error", "sum_sq"] == pytest.approx(2.0)
    assert an.loc["Pure Error", "df"] == 3
    assert an.loc["Lack of Fit", "df"] == 12 - 6 - 3
    # LOF SS = residual SS of the quadratic fitted to the 9 group means (weights = group size)
    means = base[:9].copy()
    means[4] = 0.0
    wts = np.ones(9)
    wts[4] = 4
    mm = QuadraticRSM(["A", "B"]).fit(X.iloc[:9], means, wts)
    assert an.loc["Lack of Fit", "sum_sq"] == pytest.approx(mm.sse_)
    # a spike of size 2 at one point leaves residual SS 2²·(1 − h) on the group means
    # (h = its weighted leverage)
    assert an.loc["Lack of Fit", "sum_sq"] == pytest.approx(4 * (1 - _lev_corner()), rel=1e-9)
    F_ = (an.loc["Lack of Fit", "sum_sq"] / 3) / (2.0 / 3)
    assert an.loc["Lack of Fit", "F"] == pytest.approx(F_)


def _lev_corner():
    g = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)]
    X = pd.DataFrame(g, columns=["A", "B"])
    w = np.ones(9)
    w[4] = 4
    return QuadraticRSM(["A", "B"]).fit(X, np.arange(9.0), w).leverage_[8]


def test_actual_equation_equals_coded():
    X, y = _ccd()
    r = {"A": (0.1, 0.3), "B": (0.1, 0.2), "C": (0.02, 0.08), "D": (0.1, 0.3)}
    m = QuadraticRSM(F).fit(X, y)
    ac = m.actual_coefficients(r)
    pts = np.random.default_rng(0).uniform(-1.5, 1.5, (5, 4))
    act = {f: (r[f][0] + r[f][1]) / 2 + pts[:, i] * (r[f][1] - r[f][0]) / 2 for i, f in enumerate(F)}
    val = np.full(5, ac["Intercept"])
    for k, v in ac.items():
        if k == "Intercept":
            continue
        if k.endswith("^2"):
            val += v * act[k[:-2]] ** 2
        elif ":" in k:
            a, b = k.split(":")
            val += v * act[a] * act[b]
        else:
            val += v * act[k]
    assert np.allclose(val, m.predict(pts))
    assert m.coded_equation("angle").startswith("angle = ")
    assert "A*C" in m.coded_equation() and "A^2" in m.coded_equation()


def test_too_few_rows_and_rank():
    X, y = _ccd()
    with pytest.raises(UserError, match="at least 16 needed"):
        QuadraticRSM(F).fit(X.iloc[:12], y[:12])
    two_level = central_composite(F, n_centre=0, alpha="face")
    bad = two_level[two_level.point_type == "factorial"][F]
    bad = pd.concat([bad, bad], ignore_index=True)
    with pytest.raises(UserError, match="cannot estimate"):
        QuadraticRSM(F).fit(bad, np.zeros(len(bad)))
