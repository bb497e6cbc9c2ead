"""Sample-efficient calibration against many measured rows: a quadratic surrogate over DEM runs.

Each surrogate point (a parameter vector) is simulated at every measured condition. Per row and
observable the prediction is fitted as a full quadratic in the (scaled) parameters, by least squares
over the surrogate points. The calibrated point minimises chi2(theta) = sum ((y - q(theta)) / sigma)^2
inside the bounds; its uncertainty is the Laplace (inverse-Hessian) covariance of chi2/2 (sigma^2 plus
the surrogate's residual variance), widened by the overdispersion chi2_min / (n - d) when that exceeds 1.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy import optimize, stats
from scipy.stats import qmc


def _features(u: np.ndarray) -> np.ndarray:
    """[1, u_i, u_i u_j (i <= j)] for scaled parameters u (n, d)."""
    u = np.atleast_2d(u)
    n, d = u.shape
    cols = [np.ones(n)] + [u[:, i] for i in range(d)]
    cols += [u[:, i] * u[:, j] for i, j in itertools.combinations_with_replacement(range(d), 2)]
    return np.column_stack(cols)


def n_terms(d: int) -> int:
    return 1 + d + d * (d + 1) // 2


def space_filling(lows, highs, n: int | None = None, seed: int = 0) -> np.ndarray:
    """Surrogate points in the box: centre, axis points, then a scrambled Sobol fill up to n."""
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
        with (
            warnings.catch_warnings()
        ):  # n need not be a power of 2: the fill is a space filler, not a QMC sum
            warnings.simplefilter("ignore", UserWarning)
            extra = qmc.Sobol(d, scramble=True, seed=seed).random(max(2, n - len(pts)))
        pts.extend(extra[: n - len(pts)])
    u = np.array(pts[: max(n, 1)])
    return lo + u * (hi - lo)


def minimise_in_box(f, lows, highs, starts) -> optimize.OptimizeResult:
    """Least f over the box from several starts, searched in unit-box coordinates.

    In raw units one parameter of scale 1e5 beside one of scale 0.05 leaves L-BFGS-B's gradient test met
    along the large one before it moves (X0 stayed at its start); u = (t - lo) / (hi - lo) makes every
    direction the same size. Returns scipy's result with x in raw units (its other fields are in u).
    A parameter with low == high stays there.
    """
    lo, hi = np.asarray(lows, float), np.asarray(highs, float)
    span = np.where(hi > lo, hi - lo, 1.0)
    bounds = [(0.0, 1.0 if h > low else 0.0) for low, h in zip(lo, hi)]
    best = None
    for s0 in starts:
        u0 = np.clip((np.asarray(s0, float) - lo) / span, 0.0, 1.0)
        r = optimize.minimize(lambda u: f(lo + u * span), u0, method="L-BFGS-B", bounds=bounds)
        if best is None or r.fun < best.fun:
            best = r
    best.x = np.clip(lo + best.x * span, lo, hi)
    return best


LOF_ALPHA = 0.05  # lack-of-fit p below which the surrogate's bias enters its prediction variance


@dataclass
class QuadSurrogate:
    lows: np.ndarray
    highs: np.ndarray
    coef: np.ndarray  # (terms, outputs)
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


def invert_wls(sur: QuadSurrogate, y: np.ndarray, sigma: np.ndarray, x0=None) -> dict:
    """Minimise chi2 over the box; Laplace covariance of the parameters."""
    ok = np.isfinite(y) & np.isfinite(sigma) & np.all(np.isfinite(sur.coef), axis=0)
    var = sigma[ok] ** 2 + np.nan_to_num(sur.resid_sd[ok]) ** 2

    def chi2(t):
        return float(np.sum((y[ok] - sur.predict(t)[0, ok]) ** 2 / var))

    d = len(sur.lows)
    starts = [x0] if x0 is not None else []
    starts += list(space_filling(sur.lows, sur.highs, 2 * d + 3, seed=1))
    best = minimise_in_box(chi2, sur.lows, sur.highs, starts)
    t = best.x
    h = 1e-3 * (sur.highs - sur.lows)
    H = np.zeros((d, d))
    for i in range(d):
        for j in range(d):
            ei, ej = np.eye(d)[i] * h[i], np.eye(d)[j] * h[j]
            H[i, j] = (chi2(t + ei + ej) - chi2(t + ei - ej) - chi2(t - ei + ej) + chi2(t - ei - ej)) / (
                4 * h[i] * h[j]
            )
    # overdispersion (Birge ratio): a misfit beyond the stated sigmas widens the uncertainty, never narrows it
    n = int(ok.sum())
    phi = max(1.0, float(best.fun) / (n - d)) if n > d else 1.0
    try:
        cov = phi * np.linalg.inv(0.5 * H)
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        cov, sd = np.full((d, d), np.nan), np.full(d, np.nan)
    at_bound = [bool(np.isclose(t[i], sur.lows[i]) or np.isclose(t[i], sur.highs[i])) for i in range(d)]
    return {
        "theta": t,
        "sd": sd,
        "cov": cov,
        "chi2": float(best.fun),
        "n": n,
        "overdispersion": phi,
        "at_bound": at_bound,
    }


# ---- replicated design runs, outputs that share piles, honest prediction variance ----


@dataclass
class RepSurrogate:
    """Quadratic per output over replicated surrogate points, with the prediction variance of the fit.

    An output is one (condition, observable): every measured row of a condition shares its piles, so
    the surrogate is fitted once per condition, not once per row. `sigma2[o]` is the variance of one
    pile about the surrogate (pooled per observable over conditions and points: pure error of the
    replicates, or the residual mean square when that is larger, i.e. lack of fit); `cov[o]` the
    coefficients' covariance.
    """

    lows: np.ndarray
    highs: np.ndarray
    coef: np.ndarray  # (terms, outputs)
    cov: np.ndarray  # (outputs, terms, terms)
    sigma2: np.ndarray  # (outputs,) one-pile variance about the surrogate
    pe_var: np.ndarray  # (observables,) pooled pure-error variance of one pile
    lof_p: (
        np.ndarray
    )  # (observables,) lack-of-fit p value (F test against pure error); NaN without replicates
    lof_df: tuple  # (df lack of fit, df pure error) of the first observable
    obs: np.ndarray  # (outputs,) observable index of each output
    n_points: int
    group: np.ndarray = None  # (outputs,) condition index: outputs of one condition share their piles
    pe_corr: np.ndarray = None  # (observables, observables) correlation of one pile's observables
    lof_var: np.ndarray = None  # (observables,) squared bias of a quadratic that misses the response:
    #                             (residual mean square - pure error) / piles per point, >= 0,
    #                             where the lack-of-fit test rejects at LOF_ALPHA, else 0

    def pred_cov(self, theta) -> np.ndarray:
        """(outputs, outputs) covariance of the surrogate's predictions at theta: the outputs of one
        condition come from the same piles, so their errors correlate as the piles' observables do."""
        sd = np.sqrt(np.clip(self.pred_var(theta), 0, None))
        if self.group is None or self.pe_corr is None:
            return np.diag(sd**2)
        same = self.group[:, None] == self.group[None, :]
        rho = np.nan_to_num(self.pe_corr[np.ix_(self.obs, self.obs)])
        return np.where(same, rho * np.outer(sd, sd), 0.0)

    def _x(self, theta):
        u = (np.atleast_2d(theta) - self.lows) / (self.highs - self.lows)
        return _features(u)

    def predict(self, theta) -> np.ndarray:
        """(outputs,) for one theta; (points, outputs) for several."""
        out = self._x(theta) @ np.nan_to_num(self.coef)
        out[:, ~np.all(np.isfinite(self.coef), axis=0)] = np.nan
        return out[0] if np.ndim(theta) == 1 else out

    def pred_var(self, theta) -> np.ndarray:
        """(outputs,) variance of the surrogate's mean prediction at one theta (x' C x)."""
        x = self._x(theta)[0]
        v = np.einsum("i,oij,j->o", x, np.nan_to_num(self.cov), x)
        return v + (np.nan_to_num(self.lof_var[self.obs]) if self.lof_var is not None else 0.0)


def replicate_mean(Y, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Mean over the piles along `axis` and how many there were; NaN = failed pile, and an entry whose
    piles all failed has a NaN mean (without numpy's empty-slice warning)."""
    Y = np.asarray(Y, float)
    fin = np.isfinite(Y)
    cnt = fin.sum(axis=axis)
    total = np.where(fin, Y, 0.0).sum(axis=axis)
    return np.where(cnt > 0, total / np.maximum(cnt, 1), np.nan), cnt


def fit_replicated(points, Yrep, lows, highs, obs=None, group=None) -> RepSurrogate:
    """Fit every output of Yrep (points, outputs, replicates; NaN = failed pile) on the point means.

    Weighted by the number of piles a mean holds. Quadratic when there are at least terms + 2 points
    with a value, else linear. Pure error and lack of fit are pooled per observable (`obs`).
    """
    P = np.atleast_2d(np.asarray(points, float))
    Yrep = np.asarray(Yrep, float)
    if Yrep.ndim == 2:
        Yrep = Yrep[..., None]
    n, m, _ = Yrep.shape
    lows, highs = np.asarray(lows, float), np.asarray(highs, float)
    d = P.shape[1]
    obs = np.zeros(m, int) if obs is None else np.asarray(obs, int)
    Fq = _features((P - lows) / (highs - lows))
    p_full = n_terms(d)
    mean, cnt = replicate_mean(Yrep, axis=2)
    coef = np.full((p_full, m), np.nan)
    cov_unit = np.full((m, p_full, p_full), np.nan)
    ss_res, df_res = np.zeros(m), np.zeros(m)
    ss_pe = np.nansum((Yrep - mean[..., None]) ** 2, axis=(0, 2))
    df_pe = np.sum(np.maximum(cnt - 1, 0), axis=0).astype(float)
    for o in range(m):
        ok = cnt[:, o] > 0
        k = p_full if ok.sum() >= p_full + 2 else 1 + d
        if ok.sum() < k + 1:
            continue
        F, w = Fq[ok, :k], cnt[ok, o].astype(float)
        A = F.T @ (F * w[:, None])
        try:
            Ainv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            Ainv = np.linalg.pinv(A)
        c = Ainv @ (F.T @ (w * mean[ok, o]))
        coef[:, o] = 0.0
        coef[:k, o] = c
        cov_unit[o] = 0.0
        cov_unit[o, :k, :k] = Ainv
        ss_res[o] = float(np.sum(w * (mean[ok, o] - F @ c) ** 2))
        df_res[o] = ok.sum() - k
    J = int(obs.max()) + 1 if m else 0
    pe_var, lof_p, sig_j = np.full(J, np.nan), np.full(J, np.nan), np.full(J, np.nan)
    lof_var = np.zeros(J)
    lof_df = (0.0, 0.0)
    for j in range(J):
        sel = (obs == j) & np.isfinite(coef[0])
        dr, dp = df_res[sel].sum(), df_pe[sel].sum()
        ms_res = ss_res[sel].sum() / dr if dr > 0 else np.nan
        pe_var[j] = ss_pe[sel].sum() / dp if dp > 0 else np.nan
        if dr > 0 and dp > 0 and pe_var[j] > 0:
            lof_p[j] = float(stats.f.sf(ms_res / pe_var[j], dr, dp))
        if j == 0:
            lof_df = (float(dr), float(dp))
        cands = [v for v in (ms_res, pe_var[j]) if np.isfinite(v)]
        sig_j[j] = max(cands) if cands else np.nan
        # only where the lack-of-fit test sees a bias: without one, the positive part of a noisy
        # (MS_res - PE) would inflate every prediction variance (measured: SD of z 0.77 instead of 1)
        if np.isfinite(ms_res) and np.isfinite(pe_var[j]) and lof_p[j] < LOF_ALPHA:
            wbar = float(np.mean(cnt[:, sel][cnt[:, sel] > 0])) if np.any(cnt[:, sel] > 0) else 1.0
            lof_var[j] = max(0.0, ms_res - pe_var[j]) / wbar
    sigma2 = sig_j[obs] if m else np.zeros(0)
    cov = cov_unit * np.nan_to_num(sigma2)[:, None, None]
    group = np.arange(m) if group is None else np.asarray(group, int)
    return RepSurrogate(
        lows,
        highs,
        coef,
        cov,
        sigma2,
        pe_var,
        lof_p,
        lof_df,
        obs,
        n,
        group,
        pile_correlation(Yrep, obs, group),
        lof_var,
    )


def pile_correlation(Yrep, obs, group) -> np.ndarray:
    """Pooled correlation between the observables of one pile (replicate deviations, same condition)."""
    Yrep = np.asarray(Yrep, float)
    obs, group = np.asarray(obs, int), np.asarray(group, int)
    J = int(obs.max()) + 1 if len(obs) else 0
    if Yrep.shape[2] > 1:
        dev = Yrep - replicate_mean(Yrep, axis=2)[0][..., None]
    else:
        dev = np.full_like(Yrep, np.nan)
    S, N = np.zeros((J, J)), np.zeros((J, J))
    for g in np.unique(group):
        idx = np.flatnonzero(group == g)
        for a in idx:
            for b in idx:
                prod = dev[:, a, :] * dev[:, b, :]
                ok = np.isfinite(prod)
                S[obs[a], obs[b]] += prod[ok].sum()
                N[obs[a], obs[b]] += ok.sum()
    with np.errstate(invalid="ignore", divide="ignore"):
        C = np.where(N > 0, S / np.maximum(N, 1), np.nan)
        sd = np.sqrt(np.diag(C))
        R = C / np.outer(sd, sd)
    R = np.where(np.isfinite(R), R, 0.0)
    np.fill_diagonal(R, 1.0)
    return R


def jacobian(sur: RepSurrogate, theta) -> np.ndarray:
    """(outputs, d) derivative of the surrogate at theta (central differences, 1e-4 of the box)."""
    theta = np.asarray(theta, float)
    h = 1e-4 * (sur.highs - sur.lows)
    cols = []
    for i in range(len(theta)):
        e = np.zeros_like(theta)
        e[i] = h[i]
        cols.append((sur.predict(theta + e) - sur.predict(theta - e)) / (2 * h[i]))
    return np.column_stack(cols)


IDENT_WIDTHS = 10.0  # an SD beyond this many box widths: the data do not pin the parameter down
LEVEL_SET_POINTS = 2048


def level_set(chi2, lows, highs, t, c2, phi, q: int, level: float) -> dict:
    """Where the fit is a level set (fewer informative observations than parameters, or a flat
    direction): the box's points whose chi2 is within the `level` quantile of chi2(q) (times the
    overdispersion) of the minimum; the range of each parameter along them, and the point picked (the
    minimum the search reached from the box's centre and its space-filling starts)."""
    pts = np.vstack([t[None], space_filling(lows, highs, LEVEL_SET_POINTS, seed=7)])
    vals = np.array([chi2(x) for x in pts])
    thr = c2 + phi * float(stats.chi2.ppf(level, max(q, 1)))
    keep = pts[vals <= thr]
    return {
        "ranges": np.column_stack([keep.min(axis=0), keep.max(axis=0)]).tolist(),
        "n_points": int(len(keep)),
        "of_points": int(len(pts)),
        "threshold_chi2": thr,
        "picked": "the chi2 minimum the search reached from the box's centre and space-filling starts",
    }


def _measured(sur: RepSurrogate, ybar, S) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ybar, S as a full matrix with NaN set to 0, the outputs usable: a finite mean, a finite variance
    and a fitted surrogate)."""
    ybar = np.asarray(ybar, float)
    S = np.asarray(S, float)
    S = np.diag(S) if S.ndim == 1 else S
    ok = np.isfinite(ybar) & np.isfinite(np.diag(S)) & np.all(np.isfinite(sur.coef), axis=0)
    return ybar, np.nan_to_num(S), ok


def invert_gls(
    sur: RepSurrogate, ybar, S, lows=None, highs=None, level: float = 0.90, x0=None, exclude=None
) -> dict:
    """Generalised least squares of condition means on the surrogate; uncertainty with every error in it.

    chi2(theta) = r' V^-1 r, r = ybar - q(theta), V = S (the measured means' covariance: a vector is
    its diagonal, a matrix carries the correlation of the observables of one pile) + the surrogate's
    prediction covariance at the optimum (fixed-point iteration). Covariance of theta: Gauss-Newton
    (J' V^-1 J)^-1, times the overdispersion phi = max(1, chi2 / (M - d)) (model discrepancy the fit
    leaves, at condition level); the interval uses t(M - d).
    `exclude`: boolean mask of outputs left out (leave-one-condition-out).
    """
    lows = sur.lows if lows is None else np.asarray(lows, float)
    highs = sur.highs if highs is None else np.asarray(highs, float)
    ybar, S, ok = _measured(sur, ybar, S)
    if exclude is not None:
        ok &= ~np.asarray(exclude, bool)
    d = len(lows)

    def weight(t):
        V = (S + sur.pred_cov(t))[np.ix_(ok, ok)]
        return np.linalg.pinv(V, hermitian=True), V

    W, V = weight(0.5 * (lows + highs))

    def chi2(t, W):
        r = ybar[ok] - sur.predict(t)[ok]
        return float(r @ W @ r)

    starts = ([np.asarray(x0, float)] if x0 is not None else []) + list(
        space_filling(lows, highs, 2 * d + 3, seed=1)
    )
    t = None
    for _ in range(4):
        # global search once, then from the last optimum
        best = minimise_in_box(partial(chi2, W=W), lows, highs, [t] if t is not None else starts)
        t_new = best.x
        W, V = weight(t_new)
        done = t is not None and np.allclose(t, t_new, atol=1e-6 * (highs - lows).max())
        t = t_new
        if done:
            break
    c2 = chi2(t, W)
    M = int(ok.sum())
    dof = M - d
    phi_hat = c2 / dof if dof > 0 else np.nan
    phi = max(1.0, phi_hat) if np.isfinite(phi_hat) else 1.0
    Jm = jacobian(sur, t)[ok]
    try:
        cov = phi * np.linalg.inv(Jm.T @ W @ Jm)
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        cov, sd = np.full((d, d), np.nan), np.full(d, np.nan)
    # t(M - d) always: the measured covariance and the surrogate's variance are estimated, not known
    q = stats.t.ppf(0.5 + level / 2, dof) if dof > 0 else stats.norm.ppf(0.5 + level / 2)
    tol = 1e-3 * (highs - lows)
    at_low = t <= lows + tol
    at_high = t >= highs - tol
    identified = np.isfinite(sd) & (sd <= IDENT_WIDTHS * (highs - lows)) & (M >= d)
    interval = np.column_stack([t - q * sd, t + q * sd])
    lset = None
    if not identified.all():
        lset = level_set(partial(chi2, W=W), lows, highs, t, c2, phi, min(M, d), level)
        interval[~identified] = np.asarray(lset["ranges"])[~identified]
    return {
        "theta": t,
        "sd": sd,
        "cov": cov,
        "identified": identified.tolist(),
        "level_set": lset,
        "chi2": c2,
        "n": M,
        "dof": dof,
        "overdispersion": phi,
        "overdispersion_estimate": phi_hat,
        "quantile": float(q),
        "level": level,
        "interval": interval,
        "at_low": at_low.tolist(),
        "at_high": at_high.tolist(),
        "at_bound": (at_low | at_high).tolist(),
    }


PROFILE_REACH = 0.5  # box widths searched beyond the fitted box on each side
PROFILE_STEPS = 20  # grid steps from the optimum to each end of the profile's range


def _profile_end(prof, start: float, end: float, thr: float, xtol: float):
    """Where prof first crosses thr on the way from start to end (grid, then Brent), or None."""
    prev = start
    for v in np.linspace(start, end, PROFILE_STEPS + 1)[1:]:
        if prof(v) > thr:
            try:
                return optimize.brentq(lambda x: prof(x) - thr, prev, v, xtol=xtol)
            except ValueError:  # not monotone within the step: keep its far end
                return v
        prev = v
    return None


def profile_interval(sur: RepSurrogate, ybar, S, fit: dict, limit_lo, limit_hi) -> dict:
    """Profile intervals with the surrogate's error taken where each value is tried, not at the optimum.

    theta_i = v is kept while the best fit with theta_i fixed there, chi2(t) = r' (S + PC(t))^-1 r with
    PC the surrogate's prediction covariance at t itself, stays within phi F(1, M - d) of the fitted chi2.
    At the truth, ybar - q(theta0) has covariance S + PC(theta0): the surrogate's error there. Gauss-Newton
    takes PC and the surrogate's slopes at the optimum, which a loop stopping at its first interior
    optimum puts inside the box while the truth may lie outside it (measured on an exactly quadratic
    world: 90 % coverage 0.56, mean z +1.6). Searched over the fitted box widened by PROFILE_REACH of its
    width on each side, within the physical limits (a quadratic's error grows fast beyond its points:
    at 1.0 the intervals were 1.7x wider again for 0.00-0.10 more coverage, at 0.0 they met the box
    edge in 40-80 % of repeats); an end that reaches that range is left there and flagged `open`.
    Returns {"interval": (d, 2), "open": (d, 2) bool}."""
    lows, highs = sur.lows, sur.highs
    w = highs - lows
    elo = np.maximum(lows - PROFILE_REACH * w, limit_lo)
    ehi = np.minimum(highs + PROFILE_REACH * w, limit_hi)
    ybar, S, ok = _measured(sur, ybar, S)
    S = S[np.ix_(ok, ok)]
    t0 = np.clip(np.asarray(fit["theta"], float), elo, ehi)
    d = len(t0)

    def chi2(t):
        r = ybar[ok] - sur.predict(t)[ok]
        return float(r @ np.linalg.lstsq(S + sur.pred_cov(t)[np.ix_(ok, ok)], r, rcond=None)[0])

    def prof(i, v):
        others = [j for j in range(d) if j != i]
        if not others:
            return chi2(np.array([v]))

        def g(u):
            t = t0.copy()
            t[i], t[others] = v, u
            return chi2(t)

        return float(minimise_in_box(g, elo[others], ehi[others], [t0[others]]).fun)

    dof = int(ok.sum()) - d
    q = stats.f.ppf(fit["level"], 1, dof) if dof > 0 else stats.chi2.ppf(fit["level"], 1)
    thr = chi2(t0) + fit["overdispersion"] * q
    out = np.column_stack([elo, ehi])
    open_ = np.ones((d, 2), bool)
    for i in range(d):
        for side, end in ((0, elo[i]), (1, ehi[i])):
            v = _profile_end(partial(prof, i), t0[i], end, thr, 1e-4 * w[i])
            if v is not None:
                out[i, side], open_[i, side] = v, False
    return {"interval": out, "open": open_}
