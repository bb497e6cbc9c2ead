"""Outlier screening of RSM residuals: the paper's Q–Q/KDE rule, a Bonferroni studentised test, and the
re-run loop.

Paper rule (section 3.4.1), with the choices the paper's lost formulas leave open stated here:
plotting position Z(i) = Φ⁻¹((i − 0.5)/n) (Hazen; 'blom' = (i − 3/8)/(n + 1/4) selectable),
μ, σ = sample mean and standard deviation (ddof=1) of the residuals, reference line y(i) = μ + σZ(i),
Δi = |y(i) − u(i)|, Gaussian KDE of Δ with scipy's default Scott bandwidth ('silverman' selectable),
Δq solves F(Δq) = level where F is the KDE's CDF integrated from −∞, flag Δi ≥ Δq.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import optimize, stats

from calib.stats.rsm import QuadraticRSM


@dataclass
class QQResult:
    """The paper rule on one residual vector. Arrays in sorted order except `flags` (original order)."""

    order: np.ndarray  # original positions of the sorted residuals
    sorted_resid: np.ndarray  # u(i)
    z: np.ndarray  # Z(i)
    reference: np.ndarray  # y(i) = μ + σ Z(i)
    delta: np.ndarray  # Δi (sorted order)
    threshold: float  # Δq
    flags: np.ndarray  # bool, original order
    plotting_position: str
    bandwidth: str

    @property
    def flagged(self) -> list[int]:
        """0-based positions (original order) flagged as outliers."""
        return [int(i) for i in np.flatnonzero(self.flags)]


def plotting_positions(n: int, kind: str = "hazen") -> np.ndarray:
    """Z(i) = Φ⁻¹(p_i); 'hazen' p=(i−0.5)/n, 'blom' p=(i−3/8)/(n+1/4)."""
    i = np.arange(1, n + 1)
    if kind == "hazen":
        p = (i - 0.5) / n
    elif kind == "blom":
        p = (i - 0.375) / (n + 0.25)
    else:
        raise ValueError("plotting position must be 'hazen' or 'blom'")
    return stats.norm.ppf(p)


def kde_quantile(x: np.ndarray, level: float = 0.95, bandwidth: str = "scott") -> float:
    """x such that the Gaussian-KDE CDF (from −∞) equals level."""
    x = np.asarray(x, float)
    if np.ptp(x) == 0:
        return float(x[0])
    kde = stats.gaussian_kde(x, bw_method=bandwidth)
    sd = float(np.sqrt(kde.covariance[0, 0]))
    lo, hi = x.min() - 10 * sd, x.max() + 10 * sd
    return float(optimize.brentq(lambda t: kde.integrate_box_1d(-np.inf, t) - level, lo, hi, xtol=1e-12))


def paper_rule(residuals, level: float = 0.95, plotting: str = "hazen", bandwidth: str = "scott") -> QQResult:
    """The paper's Q–Q/KDE rule: flag residuals whose distance Δ from the Q–Q reference line is ≥ the KDE
    95 % point."""
    e = np.asarray(residuals, float)
    order = np.argsort(e, kind="stable")
    u = e[order]
    z = plotting_positions(len(e), plotting)
    ref = e.mean() + e.std(ddof=1) * z
    delta = np.abs(ref - u)
    dq = kde_quantile(delta, level, bandwidth)
    flags = np.zeros(len(e), bool)
    flags[order] = delta >= dq
    return QQResult(order, u, z, ref, delta, dq, flags, plotting, bandwidth)


@dataclass
class StudentizedResult:
    """Externally studentised residuals against the two-sided Bonferroni bound t(1 − α/(2n), n − p − 1)."""

    t: np.ndarray
    bound: float
    flags: np.ndarray
    alpha: float

    @property
    def flagged(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(self.flags)]


def studentized_outliers(model: QuadraticRSM, alpha: float = 0.05) -> StudentizedResult:
    """Bonferroni outlier test on externally studentised (deleted) residuals of a fitted model (weights
    honoured)."""
    n, p = model.n_, model.p_
    h = model.leverage_
    e = np.sqrt(model.w_) * model.resid_
    s2 = model.mse_
    s2_del = ((n - p) * s2 - e**2 / (1 - h)) / (n - p - 1)
    t = e / np.sqrt(np.maximum(s2_del, 1e-300) * (1 - h))
    bound = float(stats.t.ppf(1 - alpha / (2 * n), n - p - 1))
    return StudentizedResult(t, bound, np.abs(t) > bound, alpha)


@dataclass
class OutlierRound:
    """One group of the paper's iteration: the data fitted, the model, and what was flagged."""

    group: int
    data: pd.DataFrame  # factor columns, response (averaged), n_rep
    coefficients: dict[str, float]
    equation: str
    flagged: list[int]  # 0-based row positions flagged in this group
    qq: QQResult | StudentizedResult
    stats: dict[str, float] = field(default_factory=dict)
    model: QuadraticRSM | None = None


def screen(model: QuadraticRSM, rule: str = "paper", **kw) -> QQResult | StudentizedResult:
    """Apply 'paper' (Q–Q/KDE) or 'studentized' (Bonferroni) to a fitted model."""
    if rule == "paper":
        return paper_rule(model.resid_, **kw)
    if rule == "studentized":
        return studentized_outliers(model, **kw)
    raise ValueError("rule must be 'paper' or 'studentized'")


def iterate_outliers(
    data: pd.DataFrame,
    factors: list[str],
    response: str,
    rerun: Callable[[pd.DataFrame], Sequence] | None = None,
    max_reruns: int = 10,
    rule: str = "paper",
    weighted: bool = True,
    replicates: str = "n_rep",
    **rule_kw,
) -> list[OutlierRound]:
    """Fit, flag, re-run flagged rows via `rerun(rows) -> new values`, average with earlier replicates,
    refit; repeat.

    `rerun` gets the flagged rows (factor columns in coded units, index = row position) and returns one item
    per row: a float or a sequence of floats (several seeds). Stops when nothing is flagged, after
    max_reruns re-runs, or at once when rerun is None (first pass only). Group 1 is the original data.
    """
    cur = data.reset_index(drop=True).copy()
    if replicates not in cur.columns:
        cur[replicates] = 1.0
    cur[replicates] = cur[replicates].astype(float)
    cur[response] = cur[response].astype(float)
    rounds: list[OutlierRound] = []
    for g in range(1, max_reruns + 2):
        w = cur[replicates].to_numpy(float) if weighted else None
        model = QuadraticRSM(factors).fit(cur[factors], cur[response].to_numpy(float), w)
        res = screen(model, rule, **rule_kw)
        rounds.append(
            OutlierRound(
                g,
                cur.copy(),
                model.coefficients,
                model.coded_equation(response),
                res.flagged,
                res,
                model.fit_statistics(),
                model,
            )
        )
        if not res.flagged or rerun is None or g == max_reruns + 1:
            break
        rows = cur.iloc[res.flagged]
        new = list(rerun(rows))
        if len(new) != len(rows):
            raise ValueError(f"rerun returned {len(new)} items for {len(rows)} rows")
        cur = cur.copy()
        for pos, v in zip(res.flagged, new):
            vals = np.atleast_1d(np.asarray(v, float))
            n_old = float(cur.at[pos, replicates])
            cur.at[pos, response] = (cur.at[pos, response] * n_old + vals.sum()) / (n_old + len(vals))
            cur.at[pos, replicates] = n_old + len(vals)
    return rounds
