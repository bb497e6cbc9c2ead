"""Plackett–Burman screening analysis: effects, sums of squares, contribution %, t and p values.

PB12 is a resolution III design: every two-factor interaction is partially aliased (±1/3) with the main
effects of the other factors, so a "significant" main effect may partly be an interaction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from calib.errors import UserError


@dataclass
class PBResult:
    """PB analysis. `table` has one row per factor: effect, coefficient, ss, contribution_pct, rank, t, p,
    significant."""

    table: pd.DataFrame
    error_source: str  # "dummy columns", "replicates", "dummy columns + replicates" or "none"
    error_df: int
    ms_error: float
    alpha: float
    significant: list[str]
    total_ss: float
    n_runs: int = 0
    dummy_table: pd.DataFrame = field(default_factory=pd.DataFrame)

    def effects(self) -> dict[str, float]:
        """Signed effects by factor (what ascent_path takes)."""
        return self.table["effect"].to_dict()


def _column_stats(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Effect mean(+) − mean(−) and its SS = N·effect²/4."""
    eff = y[x > 0].mean() - y[x < 0].mean()
    return float(eff), float(len(y) * eff**2 / 4)


def analyze_pb(
    data: pd.DataFrame,
    response: str,
    factors: list[str],
    dummies: list[str] | None = None,
    error: str = "auto",
    alpha: float = 0.05,
) -> PBResult:
    """Analyse a (possibly replicated) two-level screening design in coded ±1 units.

    error: 'dummy' (SS of the dummy columns), 'replicates' (pure error of repeated runs),
    'pooled' (both), or 'auto' (pooled when both exist, otherwise whichever exists).
    """
    for c in [response, *factors, *(dummies or [])]:
        if c not in data.columns:
            raise UserError(
                f"column {c!r} missing from the screening data; "
                f"columns are {', '.join(map(str, data.columns))}"
            )
    dummies = list(dummies or [])
    y = data[response].to_numpy(float)
    N = len(y)
    if np.isnan(y).any():
        raise UserError(f"column {response!r} has missing values; re-run or drop those runs")
    rows = []
    for f in factors + dummies:
        x = data[f].to_numpy(float)
        if not set(np.unique(x)) <= {-1.0, 1.0}:
            raise UserError(f"column {f!r} must be coded −1/+1 for PB analysis")
        eff, ss = _column_stats(x, y)
        rows.append((f, eff, ss))
    tab = pd.DataFrame(rows, columns=["factor", "effect", "ss"]).set_index("factor")
    total_ss = float(((y - y.mean()) ** 2).sum())

    # pure error: replicated runs with identical settings of all design columns
    keys = data[factors + dummies].astype(float).round(9).apply(tuple, axis=1)
    groups = pd.Series(y).groupby(keys.values)
    ss_pe = float(groups.apply(lambda g: ((g - g.mean()) ** 2).sum()).sum())
    df_pe = int(N - groups.ngroups)
    ss_dum, df_dum = float(tab.loc[dummies, "ss"].sum()), len(dummies)

    mode = error
    if mode == "auto":
        mode = "pooled" if (df_pe and df_dum) else ("replicates" if df_pe else "dummy")
    if mode == "dummy":
        ss_e, df_e, src = ss_dum, df_dum, "dummy columns"
    elif mode == "replicates":
        ss_e, df_e, src = ss_pe, df_pe, "replicates"
    elif mode == "pooled":
        ss_e, df_e, src = ss_dum + ss_pe, df_dum + df_pe, "dummy columns + replicates"
    else:
        raise ValueError("error must be auto, dummy, replicates or pooled")
    if df_e == 0:
        src = "none"

    out = tab.loc[factors].copy()
    out["coefficient"] = out["effect"] / 2
    out["contribution_pct"] = 100 * out["ss"] / total_ss if total_ss > 0 else np.nan
    out["rank"] = out["ss"].rank(ascending=False, method="min").astype(int)
    ms_e = ss_e / df_e if df_e else np.nan
    if df_e and ms_e > 0:
        se = 2 * np.sqrt(ms_e / N)
        out["t"] = out["effect"] / se
        out["p"] = 2 * stats.t.sf(np.abs(out["t"]), df_e)
    else:
        out["t"], out["p"] = np.nan, np.nan
    out["significant"] = out["p"] < alpha
    out = out[["effect", "coefficient", "ss", "contribution_pct", "rank", "t", "p", "significant"]]
    sig = out[out["significant"]].sort_values("rank").index.tolist()
    return PBResult(
        table=out,
        error_source=src,
        error_df=int(df_e),
        ms_error=float(ms_e),
        alpha=alpha,
        significant=sig,
        total_ss=total_ss,
        n_runs=N,
        dummy_table=tab.loc[dummies].copy(),
    )


def analyze_dsd(data: pd.DataFrame, response: str, factors: list[str], alpha: float = 0.05) -> PBResult:
    """Main-effects OLS for a definitive screening design (main effects are orthogonal to 2FI and quadratics);
    error = residual of that fit (its df also carry the 2FI/quadratic terms, so p values are conservative)."""
    X = np.column_stack([np.ones(len(data)), data[factors].to_numpy(float)])
    y = data[response].to_numpy(float)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    df_e = len(y) - X.shape[1]
    ms_e = float(resid @ resid / df_e) if df_e > 0 else math.nan
    inv = np.linalg.inv(X.T @ X)
    total = float(((y - y.mean()) ** 2).sum())
    rows = []
    for j, f in enumerate(factors, 1):
        ss = float(coef[j] ** 2 / inv[j, j])
        t = coef[j] / math.sqrt(ms_e * inv[j, j]) if df_e > 0 and ms_e > 0 else math.nan
        p = float(2 * stats.t.sf(abs(t), df_e)) if math.isfinite(t) else math.nan
        rows.append((f, 2 * coef[j], coef[j], ss, 100 * ss / total if total > 0 else math.nan, t, p))
    tab = pd.DataFrame(
        rows, columns=["factor", "effect", "coefficient", "ss", "contribution_pct", "t", "p"]
    ).set_index("factor")
    tab.insert(4, "rank", tab["ss"].rank(ascending=False, method="min").astype(int))
    tab["significant"] = tab["p"] < alpha
    sig = tab[tab["significant"]].sort_values("rank").index.tolist()
    # PBResult's t-critical line uses 2·sqrt(MS/N) as the effect SE; for a DSD the SE of a main effect is
    # 2·sqrt(MS/(N−1)) (the centre run has x = 0), so n_runs is stored as N − 1 for the plot.
    return PBResult(
        table=tab,
        error_source="residual of the main-effects fit",
        error_df=int(df_e),
        ms_error=ms_e,
        alpha=alpha,
        significant=sig,
        total_ss=total,
        n_runs=len(y) - 1,
    )
