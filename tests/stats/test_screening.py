import numpy as np
import pandas as pd
import pytest
import statsmodels.formula.api as smf

from calib.stats.design import plackett_burman
from calib.stats.screening import analyze_pb

F = [f"X{i}" for i in range(7)]


def _data(seed=0, noise=0.3):
    d = plackett_burman(F)
    rng = np.random.default_rng(seed)
    d["y"] = 40 + 3 * d.X0 - 2 * d.X2 + 1.5 * d.X5 + rng.normal(0, noise, 12)
    return d


def test_effects_ss_contribution():
    d = _data()
    r = analyze_pb(d, "y", F, dummies=["d1", "d2", "d3", "d4"])
    t = r.table
    assert t.loc["X0", "effect"] == pytest.approx(d.y[d.X0 > 0].mean() - d.y[d.X0 < 0].mean())
    assert t.loc["X0", "ss"] == pytest.approx(12 * t.loc["X0", "effect"] ** 2 / 4)
    # saturated design: factor SS + dummy SS = total SS
    assert t["ss"].sum() + r.dummy_table["ss"].sum() == pytest.approx(r.total_ss)
    assert t["contribution_pct"].sum() < 100
    assert t.loc["X0", "rank"] == 1
    assert r.error_source == "dummy columns" and r.error_df == 4
    assert set(r.significant) == {"X0", "X2", "X5"}
    assert r.effects()["X2"] < 0


def test_t_p_match_main_effects_ols():
    d = _data(seed=3)
    r = analyze_pb(d, "y", F, dummies=["d1", "d2", "d3", "d4"])
    ols = smf.ols("y ~ " + " + ".join(F), d).fit()  # residual = the dummy columns
    assert np.allclose(r.table["t"], ols.tvalues[F])
    assert np.allclose(r.table["p"], ols.pvalues[F])


def test_replicates_error():
    d = pd.concat([_data(1), _data(2)], ignore_index=True)
    r = analyze_pb(d, "y", F, error="replicates")
    assert r.error_source == "replicates" and r.error_df == 12
    r2 = analyze_pb(d, "y", F, dummies=["d1", "d2", "d3", "d4"])
    assert r2.error_source == "dummy columns + replicates" and r2.error_df == 16
    ols = smf.ols("y ~ " + " + ".join(F), d).fit()
    assert np.allclose(r2.table["p"], ols.pvalues[F])


def test_pareto_plot(tmp_path):
    from calib.viz.plots_stats import pareto_effects

    r = analyze_pb(_data(), "y", F, dummies=["d1", "d2", "d3", "d4"])
    assert pareto_effects(r, tmp_path / "pareto.png").stat().st_size > 1000
