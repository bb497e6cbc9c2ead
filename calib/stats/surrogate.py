"""Sample-efficient calibration against many measured rows: a quadratic surrogate over DEM runs.

Each design point (a parameter vector) is simulated at every measured condition. Per row and
observable the prediction is fitted as a full quadratic in the (scaled) parameters, by least squares
over the design points. The calibrated point minimises chi2(theta) = sum ((y - q(theta)) / sigma)^2
inside the bounds; its uncertainty is the Laplace (inverse-Hessian) covariance of chi2/2 (sigma^2 plus
the surrogate's residual variance), widened by the overdispersion chi2_min / (n - d) when that exceeds 1.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy import optimize


def _features(u: np.ndarray) -> np.ndarray:
    """[1, u_i, u_i u_j (i <= j)] for scaled parameters u (n, d)."""
    u = np.atleast_2d(u)
    n, d = u.shape
    cols = [np.ones(n)] + [u[:, i] for i in range(d)]
    cols += [u[:, i] * u[:, j] for i, j in itertools.combinations_with_replacement(range(d), 2)]
    return np.column_stack(cols)


def n_terms(d: int) -> int:
    return 1 + d + d * (d + 1) // 2


def design(lows, highs, n: int | None = None, seed: int = 0) -> np.ndarray:
    """Design points in the box: centre, axis points, then a scrambled Sobol fill up to n."""
    lo, hi = np.asarray(lows, float), np.asarray(highs, float)
    d = len(lo)
    n = n or n_terms(d) + 1
    pts = [np.full(d, 0.5)]
    for i in range(d):
        for v in (0.0, 1.0):
            p = np.full(d, 0.5)
            p[i] = v
            pts.append(p)
    if len(pts) < n:
        from scipy.stats import qmc

        extra = qmc.Sobol(d, scramble=True, seed=seed).random(max(2, n - len(pts)))
        pts.extend(extra[: n - len(pts)])
    u = np.array(pts[:max(n, 1)])
    return lo + u * (hi - lo)


@dataclass
class QuadSurrogate:
    lows: np.ndarray
    highs: np.ndarray
    coef: np.ndarray      # (terms, outputs)
    resid_sd: np.ndarray  # per output

    def _u(self, theta):
        return (np.atleast_2d(theta) - self.lows) / (self.highs - self.lows)

    def predict(self, theta) -> np.ndarray:
        return _features(self._u(theta)) @ self.coef


def fit(thetas: np.ndarray, Y: np.ndarray, lows, highs) -> QuadSurrogate:
    """Quadratic (or linear, with too few points) fit of every output column of Y (points, outputs)."""
    thetas = np.atleast_2d(np.asarray(thetas, float))
    lows, highs = np.asarray(lows, float), np.asarray(highs, float)
    u = (thetas - lows) / (highs - lows)
    d = u.shape[1]
    F = _features(u)
    if len(u) < n_terms(d) + 1:
        F = F[:, : 1 + d]
    coef = np.zeros((F.shape[1], Y.shape[1]))
    sd = np.zeros(Y.shape[1])
    for j in range(Y.shape[1]):
        m = np.isfinite(Y[:, j])
        if m.sum() < F.shape[1]:
            coef[:, j] = np.nan
            sd[j] = np.nan
            continue
        c, *_ = np.linalg.lstsq(F[m], Y[m, j], rcond=None)
        coef[:, j] = c
        dof = m.sum() - F.shape[1]
        sd[j] = np.sqrt(np.sum((Y[m, j] - F[m] @ c) ** 2) / dof) if dof > 0 else 0.0
    if coef.shape[0] < n_terms(d):
        coef = np.vstack([coef, np.zeros((n_terms(d) - coef.shape[0], coef.shape[1]))])
    return QuadSurrogate(lows, highs, coef, sd)


def calibrate(sur: QuadSurrogate, y: np.ndarray, sigma: np.ndarray, x0=None) -> dict:
    """Minimise chi2 over the box; Laplace covariance of the parameters."""
    ok = np.isfinite(y) & np.isfinite(sigma) & np.all(np.isfinite(sur.coef), axis=0)
    var = sigma[ok] ** 2 + np.nan_to_num(sur.resid_sd[ok]) ** 2

    def chi2(t):
        return float(np.sum((y[ok] - sur.predict(t)[0, ok]) ** 2 / var))

    d = len(sur.lows)
    starts = [x0] if x0 is not None else []
    starts += list(design(sur.lows, sur.highs, 2 * d + 3, seed=1))
    best = None
    for s in starts:
        r = optimize.minimize(chi2, np.clip(s, sur.lows, sur.highs), method="L-BFGS-B",
                              bounds=list(zip(sur.lows, sur.highs)))
        if best is None or r.fun < best.fun:
            best = r
    t = best.x
    h = 1e-3 * (sur.highs - sur.lows)
    H = np.zeros((d, d))
    for i in range(d):
        for j in range(d):
            ei, ej = np.eye(d)[i] * h[i], np.eye(d)[j] * h[j]
            H[i, j] = (chi2(t + ei + ej) - chi2(t + ei - ej) - chi2(t - ei + ej) + chi2(t - ei - ej)) / (4 * h[i] * h[j])
    # overdispersion (Birge ratio): a misfit beyond the stated sigmas widens the uncertainty, never narrows it
    n = int(ok.sum())
    phi = max(1.0, float(best.fun) / (n - d)) if n > d else 1.0
    try:
        cov = phi * np.linalg.inv(0.5 * H)
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        cov, sd = np.full((d, d), np.nan), np.full(d, np.nan)
    at_bound = [bool(np.isclose(t[i], sur.lows[i]) or np.isclose(t[i], sur.highs[i])) for i in range(d)]
    return {"theta": t, "sd": sd, "cov": cov, "chi2": float(best.fun), "n": n, "overdispersion": phi,
            "at_bound": at_bound}
