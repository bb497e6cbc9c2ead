"""A noisy monotone response of one parameter: a local weighted line through every pile, its root ŷ = target
with an uncertainty, and the t interval of a verification mean.

Used by the seek stage: one target angle pins one parameter, so the surrogate is a line in that parameter,
fitted locally (kernel weights around the current root) so that a curved response such as a cohesion cliff
is followed, and pooled over every pile so replicates and verification piles all sharpen it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps


@dataclass(frozen=True)
class LocalLine:
    """ŷ(x) = a + b (x − centre) fitted with kernel weights around `centre`, bandwidth `bandwidth`.
    cov: covariance of (a, b); sigma: pile SD estimated from the weighted residuals; n_eff: Kish's
    effective number of piles; df: n_eff − 2 (at least 1)."""

    a: float
    b: float
    centre: float
    bandwidth: float
    cov: np.ndarray
    sigma: float
    n_eff: float
    df: float

    def predict(self, x) -> np.ndarray:
        return self.a + self.b * (np.asarray(x, float) - self.centre)

    def se_fit(self, x) -> np.ndarray:
        """SE of the fitted mean ŷ(x) (not of one pile)."""
        d = np.asarray(x, float) - self.centre
        v = self.cov[0, 0] + 2 * d * self.cov[0, 1] + d * d * self.cov[1, 1]
        return np.sqrt(np.maximum(v, 0.0))

    def band(self, x, alpha: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """The (1 − alpha) confidence band of the mean response at x."""
        t = sps.t.ppf(1 - alpha / 2, self.df)
        y, se = self.predict(x), self.se_fit(x)
        return y - t * se, y + t * se

    def slope_t(self) -> float:
        """t statistic of the slope (NaN when its variance is zero)."""
        sb = math.sqrt(self.cov[1, 1]) if self.cov[1, 1] > 0 else math.nan
        return self.b / sb if sb else math.nan

    def root(self, target: float) -> float:
        """x with ŷ(x) = target (NaN unless the slope is positive: the response is taken to rise with x)."""
        return self.centre + (target - self.a) / self.b if self.b > 0 else math.nan

    def root_se(self, target: float) -> float:
        """Delta-method SE of the root: Var(a + b d − target) / b² at d = root − centre."""
        r = self.root(target)
        return float(self.se_fit(r) / self.b) if math.isfinite(r) else math.nan


def fit_local_line(x, y, centre: float, bandwidth: float, floor_sigma: float = 0.0) -> LocalLine:
    """Weighted least-squares line with Gaussian kernel weights exp(−½((x − centre)/bandwidth)²).

    The coefficient covariance is the sandwich (X'WX)⁻¹ X'W²X (X'WX)⁻¹ σ², with σ² from the weighted
    residuals scaled to the effective number of piles; `floor_sigma` keeps σ from collapsing when a few
    piles happen to sit on a line. Needs at least two distinct x.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(np.unique(x)) < 2:
        raise ValueError("fit_local_line needs piles at two or more distinct x")
    w = np.exp(-0.5 * ((x - centre) / bandwidth) ** 2)
    w = np.maximum(w, 1e-6)
    X = np.column_stack([np.ones_like(x), x - centre])
    xtwx = X.T @ (w[:, None] * X)
    inv = np.linalg.inv(xtwx)
    beta = inv @ (X.T @ (w * y))
    r = y - X @ beta
    n_eff = float(w.sum() ** 2 / (w**2).sum())
    df = max(n_eff - 2.0, 1.0)
    s2 = float((w * r * r).sum() / w.sum()) * n_eff / df
    s2 = max(s2, floor_sigma**2)
    meat = X.T @ ((w * w)[:, None] * X)
    cov = inv @ meat @ inv * s2
    return LocalLine(
        a=float(beta[0]),
        b=float(beta[1]),
        centre=float(centre),
        bandwidth=float(bandwidth),
        cov=cov,
        sigma=math.sqrt(s2),
        n_eff=n_eff,
        df=df,
    )


def t_interval(values, alpha: float = 0.05) -> dict:
    """n, mean, SD, SEM and the (1 − alpha) t interval [lower, upper] and half-width of a sample mean."""
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    n = len(a)
    if n < 2:
        m = float(a.mean()) if n else math.nan
        return {
            "n": n,
            "mean": m,
            "sd": math.nan,
            "sem": math.nan,
            "ci": [math.nan, math.nan],
            "half": math.inf,
        }
    sd = float(a.std(ddof=1))
    sem = sd / math.sqrt(n)
    h = float(sps.t.ppf(1 - alpha / 2, n - 1) * sem)
    m = float(a.mean())
    return {"n": n, "mean": m, "sd": sd, "sem": sem, "ci": [m - h, m + h], "half": h}


def piles_for_half_width(sd: float, half: float, alpha: float = 0.05) -> int:
    """The fewest piles n whose (1 − alpha) t interval half-width t·sd/√n is at most `half` (given sd)."""
    if not (math.isfinite(sd) and sd > 0 and half > 0):
        return 0
    n = 2
    while sps.t.ppf(1 - alpha / 2, n - 1) * sd / math.sqrt(n) > half and n < 100_000:
        n += 1
    return n
