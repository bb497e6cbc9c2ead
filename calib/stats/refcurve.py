"""The mean response along one parameter from every pile run along it, and calibrators' errors read off it.

A handful of verification piles at an answer measures |mean − target| with an SEM near the pile SD over
√n, which on noisy piles is as large as the errors to be compared. Piles at many parameter values pool
into one curve whose SE at a point is several times smaller. The curve is a polynomial fitted by least
squares with a heteroscedasticity-robust (HC3) covariance. Its degree is the lowest (at least
`min_degree`, 3: a quadratic under-covers a sigmoid cohesion response) whose lack of fit against
replicate groups is not significant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps


@dataclass(frozen=True)
class RefCurve:
    """ŷ(x) = Σ coef_k u^k with u = (x − centre)/scale; cov: HC3 covariance of coef; lack_of_fit_p: the
    pure-error F test's p (nan without replicate groups); lo, hi: the span of the piles it was fitted on."""

    coef: np.ndarray
    cov: np.ndarray
    degree: int
    centre: float
    scale: float
    n: int
    sigma: float
    lack_of_fit_p: float
    lo: float
    hi: float

    def rows(self, x) -> np.ndarray:
        u = (np.atleast_1d(np.asarray(x, float)) - self.centre) / self.scale
        return np.vander(u, self.degree + 1, increasing=True)

    def predict(self, x) -> np.ndarray:
        return self.rows(x) @ self.coef

    def se(self, x) -> np.ndarray:
        """SE of the fitted mean ŷ(x) (not of one pile)."""
        r = self.rows(x)
        return np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", r, self.cov, r), 0.0))


def _hc3(X: np.ndarray, resid: np.ndarray) -> np.ndarray:
    """MacKinnon-White HC3 covariance of OLS coefficients: robust to a pile SD that varies along x."""
    bread = np.linalg.pinv(X.T @ X)
    h = np.einsum("ij,jk,ik->i", X, bread, X)
    w = (resid / np.clip(1.0 - h, 1e-6, None)) ** 2
    return bread @ (X.T * w) @ X @ bread


def lack_of_fit_p(x, y, fitted, n_params: int) -> float:
    """Pure-error F test of a fit: groups of piles at one x give the pile variance free of the model."""
    x, y, fitted = (np.asarray(v, float) for v in (x, y, fitted))
    keys, inverse = np.unique(x, return_inverse=True)
    means = np.bincount(inverse, y) / np.bincount(inverse)
    pure = float(((y - means[inverse]) ** 2).sum())
    df_pure, df_lof = len(y) - len(keys), len(keys) - n_params
    if df_pure < 1 or df_lof < 1 or pure <= 0:
        return math.nan
    lof = float(((y - fitted) ** 2).sum()) - pure
    return float(sps.f.sf(max(lof, 0.0) / df_lof / (pure / df_pure), df_lof, df_pure))


def fit_ref_curve(x, y, min_degree: int = 3, max_degree: int = 5, alpha: float = 0.05) -> RefCurve:
    """The lowest degree in [min_degree, max_degree] whose lack-of-fit p is at least `alpha` (max_degree
    when none passes; the p is kept on the curve so a caller can say so)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    if len(np.unique(x)) < min_degree + 2:
        raise ValueError(f"a reference curve of degree {min_degree} needs piles at {min_degree + 2} values")
    centre, scale = float(x.mean()), float(x.std()) or 1.0
    u = (x - centre) / scale
    for degree in range(min_degree, max_degree + 1):
        X = np.vander(u, degree + 1, increasing=True)
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        fitted = X @ coef
        p = lack_of_fit_p(x, y, fitted, degree + 1)
        if not p < alpha or degree == max_degree or len(np.unique(x)) < degree + 3:
            break
    resid = y - fitted
    sigma = float(math.sqrt(resid @ resid / max(len(y) - degree - 1, 1)))
    return RefCurve(
        coef, _hc3(X, resid), degree, centre, scale, len(y), sigma, p, float(x.min()), float(x.max())
    )


def _root(cov: np.ndarray) -> np.ndarray:
    """A square root L (L L' = cov) that a covariance with a zero eigenvalue does not break."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    return V * np.sqrt(np.clip(w, 0, None))


def error_difference(a, b, target: float, n_boot: int = 20000, seed: int = 1, level: float = 0.95) -> dict:
    """Mean |ŷ(answer) − target| of two methods and their difference, with a bootstrap CI that resamples
    each method's repeats and draws the curve from its coefficients' covariance.

    a, b: one (answer, RefCurve) per repeat; each answer may have its own curve (one fitted without that
    repeat's own piles). One curve draw is shared by every answer in a bootstrap replicate, because a
    curve that is off is off for all of them. Each method's resampled means are spread about their mean by
    √(n/(n−1)), the variance a plain bootstrap of n repeats loses (at 10 repeats it under-covered by about
    4 points on the tests' worlds; with Hesterberg's further t(n−1)/z it over-covered and lost power).
    """
    rng = np.random.default_rng(seed)
    sides = []
    for pairs in (a, b):
        pred = np.array([c.predict(x)[0] for x, c in pairs])
        se = np.array([c.se(x)[0] for x, c in pairs])
        sides.append((pred, se, [c.rows(x)[0] @ _root(c.cov) for x, c in pairs]))
    p = max(len(g) for _, _, gs in sides for g in gs)
    z = rng.standard_normal((n_boot, p))
    means = []
    for pred, _, gains in sides:
        draws = np.stack([pred[i] + z[:, : len(g)] @ g for i, g in enumerate(gains)], axis=1)
        pick = rng.integers(0, len(pred), size=(n_boot, len(pred)))
        m = np.abs(np.take_along_axis(draws, pick, axis=1) - target).mean(axis=1)
        n = len(pred)
        expand = math.sqrt(n / (n - 1)) if n > 1 else 1.0
        means.append(m.mean() + expand * (m - m.mean()))
    tail = 100 * (1 - level) / 2
    lo, hi = np.percentile(means[0] - means[1], [tail, 100 - tail])
    err = [np.abs(pred - target) for pred, _, _ in sides]
    return {
        "errors_a": err[0],
        "errors_b": err[1],
        "se_a": sides[0][1],
        "se_b": sides[1][1],
        "mean_a": float(err[0].mean()),
        "mean_b": float(err[1].mean()),
        "difference": float(err[0].mean() - err[1].mean()),
        "ci": (float(lo), float(hi)),
    }
