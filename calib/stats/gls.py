"""Condition-level generalised least squares for the diagnosis: tests whose p values mean what they say.

Rows measured under one condition share one model prediction (one cache entry, K replicate piles) and
several observables come from the same pile, so rows are not independent. Everything here works on
condition means instead:
  d_c = mean of the n_c measured piles - model mean,   Var(d_c) = V_c = S_w / n_c + S_D / K_c
with S_w the pooled within-condition covariance of the measured replicate piles (cross-observable,
nu_w = sum(n_c - 1) dof) and S_D the pooled covariance of the model's replicate piles (nu_D dof). Each
d_c is whitened with the Cholesky factor of V_c; the base signatures and candidate signatures with it.
Because V is estimated, every test is an F test whose denominator pools the residual misfit with the
replicate scatter: F = (dQ / q) / ((Q1 + nu) / (dof + nu)) ~ F(q, dof + nu), exact for one observable
with equal n_c (nu: Satterthwaite effective dof of V; each pooled covariance counted at the dof its
scatter is worth, less for heavy-tailed piles: kurtosis_dof).
Goodness of fit (lack of fit): Q / dof ~ F(dof, nu) -- between-condition misfit against replicate scatter.
Bounded strengths: p = 0.5 P(F > f) when the unconstrained estimate is positive, else 1.
Linearisation: with second derivatives of the base response the base is refitted by Gauss-Newton on the
per-condition quadratic before any test, and tested linearised at that refit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, optimize, stats

from calib.stats.multiple import holm, tail_p, westfall_young

MIN_DOF = 2  # fewer residual dof than this and a test says "cannot decide"
STATED_SD_DOF = 10  # stated SDs are estimates: a 1.5x understated SD then keeps the 1 % tests near 2 %
MIN_EIG = 1e-6  # smallest eigenvalue of an estimated correlation matrix before it is shrunk
NULL_MIN_EIG = 0.05  # ... of the bootstrap null's pooled correlation (from a few piles) before it is shrunk
TAIL_DRAWS = 10  # a bootstrap p beyond the draws' reach is redrawn with this many times the draws
TAIL_CELLS = 4e7  # ... as far as the draws' whitening factors (B N^2 numbers) stay below this


@dataclass
class CondData:
    """Condition-level data: d (C, m), V (C, m, m), J (C, m, k), nu; labels for the report."""

    d: np.ndarray
    V: np.ndarray
    J: np.ndarray
    nu: float
    n: np.ndarray  # measured piles per condition
    labels: list = field(default_factory=list)
    J2: np.ndarray | None = None  # (C, m, k) second derivatives of the base response, or None
    notes: list = field(default_factory=list)
    cov_source: str = "replicate piles"
    nu_tests: float | None = None  # nu of the nested tests' scale when it differs from nu (stated SDs: 0)

    def nu_nested(self) -> float:
        """nu in the nested tests' scale phi = (Q1 + nu) / (dof + nu): 0 with stated SDs, so the scale
        comes from the residual alone (a quasi-likelihood F test, robust to SDs stated too small)."""
        return self.nu if self.nu_tests is None else self.nu_tests


def pooled_cov(x: np.ndarray, groups) -> tuple[np.ndarray, int]:
    """Pooled within-group covariance of rows x (n, m) and its dof; NaN rows skipped per pair."""
    groups = np.asarray(groups)
    m = x.shape[1]
    ss = np.zeros((m, m))
    dof = np.zeros((m, m))
    for g in np.unique(groups):
        xg = x[groups == g]
        for a in range(m):
            for b in range(a, m):
                ok = np.isfinite(xg[:, a]) & np.isfinite(xg[:, b])
                if ok.sum() < 2:
                    continue
                u, v = xg[ok, a] - xg[ok, a].mean(), xg[ok, b] - xg[ok, b].mean()
                ss[a, b] += u @ v
                dof[a, b] += ok.sum() - 1
    ss = ss + np.triu(ss, 1).T
    dof = dof + np.triu(dof, 1).T
    with np.errstate(invalid="ignore", divide="ignore"):
        S = np.where(dof > 0, ss / np.maximum(dof, 1), np.nan)
    return S, int(np.min(np.diag(dof))) if m else 0


def pooled_kurtosis(x: np.ndarray, groups) -> float:
    """Excess kurtosis of the pile noise behind rows x (n, m), pooled over groups and observables.

    From the deviations from each group's mean, each observable standardised by its pooled variance:
    a deviation from the mean of n piles has E e^4 = sigma^4 [3 ((n-1)/n)^2 + kappa ((n-1)^4 + n-1)/n^4]
    (kappa the piles' excess kurtosis), solved for kappa. Clipped at 0 (a light tail is not credited);
    NaN with fewer than 10 deviations."""
    groups = np.asarray(groups)
    S, _ = pooled_cov(x, groups)
    num = den = 0.0
    cnt = 0
    for g in np.unique(groups):
        xg = x[groups == g]
        for j in range(x.shape[1]):
            v = xg[np.isfinite(xg[:, j]), j]
            n = len(v)
            if n < 2 or not (np.isfinite(S[j, j]) and S[j, j] > 0):
                continue
            r4 = ((v - v.mean()) ** 4) / S[j, j] ** 2
            num += float(np.sum(r4 - 3.0 * ((n - 1) / n) ** 2))
            den += n * ((n - 1) ** 4 + n - 1) / n**4
            cnt += n
    if cnt < 10 or den <= 0:
        return float("nan")
    return max(num / den, 0.0)


def kurtosis_dof(x: np.ndarray, groups, nu: float) -> tuple[float, float]:
    """The dof a pooled variance of rows x (n, m) is worth when the piles are heavy-tailed: with excess
    kurtosis kappa, Var(s^2) of a group of n is sigma^4 (2 / (n - 1) + kappa / n), so the pooled estimate
    has 2 nu^2 / sum_g (2 (n_g - 1) + kappa (n_g - 1)^2 / n_g) dof (nu for Gaussian piles).
    Returns (that dof, kappa) ((nu, NaN) where kappa cannot be estimated)."""
    kap = pooled_kurtosis(x, groups)
    if not np.isfinite(kap) or kap <= 0:
        return float(nu), kap
    groups = np.asarray(groups)
    ng = np.array([np.sum(groups == g) for g in np.unique(groups)], float)
    ng = ng[ng >= 2]
    den = float(np.sum(2 * (ng - 1) + kap * (ng - 1) ** 2 / ng))
    return (min(float(nu), 2.0 * float(np.sum(ng - 1)) ** 2 / den) if den > 0 else float(nu)), kap


def satterthwaite(parts) -> float:
    """Effective dof of a sum of independent variance estimates [(value, dof), ...]."""
    tot = sum(v for v, _ in parts)
    den = sum(v * v / d for v, d in parts if np.isfinite(d) and d > 0 and v > 0)
    if den == 0:
        return float("inf")
    return float(tot * tot / den)


def from_rows(
    y,
    f,
    groups,
    J_rows,
    dem_reps=None,
    sd_rows=None,
    J2_rows=None,
    min_rep_dof=None,
    sd_dem=None,
    relative=None,
    names=None,
    dem_extra=None,
) -> tuple[CondData, np.ndarray]:
    """Condition means and their covariance from row arrays.

    y, f: (rows, m) measured and predicted (f equal within a condition); J_rows (rows, m, k);
    dem_reps: (rows, m, K) the model's replicate piles behind f (for S_D); sd_rows: stated SDs (rows, m),
    used (as estimates with STATED_SD_DOF dof) when the measured replicates give fewer than 2 dof;
    sd_dem: DEM SD per observable used when dem_reps is missing (taken as exact); relative: per
    observable, whether its scatter scales with its value (heights, masses, times: pooled as relative).
    Full cross-observable covariances need m + 2 dof, else variances only; an observable that is a
    combination of others on every row (redundant_observables) is left out of the tests; names: the
    observables' names for the notes. dem_extra: (rows, m, P) more model piles at each row's base spec
    that f does not average (a diagnosis's reference piles for its probe pairs): pooled into S_D only,
    for its dof.
    Returns (CondData, index of each row's condition).
    """
    y, f = np.asarray(y, float), np.asarray(f, float)
    gi, levels, first, n, d, scale = _condition_means(y, f, groups, relative)
    C, m = len(levels), y.shape[1]
    k = J_rows.shape[2] if J_rows is not None and J_rows.ndim == 3 else 0
    notes = []
    dropped = _drop_redundant(y, d, names, notes)
    keep = np.array([j for j in range(m) if j not in dropped], int)
    need = len(keep) + 2 if min_rep_dof is None else min_rep_dof
    Sw, nu_w, full_w, source = _measured_cov(y, gi, scale, keep, need, sd_rows, notes)
    if full_w:
        Sw = _well_posed(Sw, keep, "measured replicate piles", notes)
    SD, nu_D, full_D, Kc, share = _dem_cov(dem_reps, sd_dem, first, scale, keep, need, notes, dem_extra)
    nn_all = np.maximum(n, 1).astype(float)
    kk_all = np.maximum(Kc, 1).astype(float)
    parts = {
        "Sw": Sw,
        "nu_w": nu_w,
        "full_w": full_w,
        "SD": SD,
        "nu_D": nu_D,
        "full_D": full_D,
        "n": nn_all,
        "K": kk_all,
        "scale": scale,
        "share": share,
        "dropped": sorted(dropped),
    }
    if not (full_w and full_D) and len(keep) > 1:
        parts.update(_null_correlation(y, gi, scale, first, dem_reps, keep, Sw, SD, full_w, full_D, notes))
    V = compose_V(parts)
    J = np.asarray(J_rows, float)[first] if k else np.zeros((C, m, 0))
    J2 = np.asarray(J2_rows, float)[first] if J2_rows is not None else None
    if len(np.unique(share)) < C:
        nu = _shared_dof(parts, d, V, J, [("measured", Sw, nu_w), ("model", SD, nu_D)])
    else:
        nus = [
            satterthwaite([(Sw[j, j] / nn_all[c, j], nu_w), (SD[j, j] / kk_all[c, j], nu_D)])
            for c in range(C)
            for j in keep
            if n[c, j]
        ]
        nu = float(np.min(nus)) if nus else float("inf")
    cd = CondData(d, V, J, nu, n[:, 0] if m else n, levels, J2, notes, source)
    if "stated SDs" in source:
        cd.nu_tests = 0.0
        parts["stated"] = True
    cd.parts = parts
    return cd, gi


def _condition_means(y, f, groups, relative):
    """Each row's condition, the conditions' first rows, measured piles per observable, the condition
    means minus the model (d) and the scale each observable's scatter is pooled on (relative: |f|)."""
    groups = np.asarray(groups)
    levels = list(dict.fromkeys(groups.tolist()))
    gi = np.array([levels.index(g) for g in groups])
    C, m = len(levels), y.shape[1]
    first = np.array([np.flatnonzero(gi == c)[0] for c in range(C)])
    n = np.array([[np.sum(np.isfinite(y[gi == c, j])) for j in range(m)] for c in range(C)])
    with np.errstate(invalid="ignore"):
        ybar = np.array(
            [[np.nanmean(y[gi == c, j]) if n[c, j] else np.nan for j in range(m)] for c in range(C)]
        )
    fc = f[first]
    d = ybar - fc
    rel = np.zeros(m, bool) if relative is None else np.asarray(relative, bool)
    scale = np.where(rel[None, :], np.abs(np.where(np.isfinite(fc), fc, ybar)), 1.0)  # (C, m)
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    return gi, levels, first, n, d, scale


def _drop_redundant(y, d, names, notes) -> dict:
    """Leave out (NaN in d, said in notes) each observable that is a combination of others on every row."""
    m = y.shape[1]
    dropped = redundant_observables(y)
    nm = list(names) if names is not None else [f"observable {j}" for j in range(m)]
    for j, (others, coef) in dropped.items():
        d[:, j] = np.nan  # its rows carry no evidence beyond the observables it is made of
        notes.append(
            f"{nm[j]} is {' + '.join(f'{c:.3g} {nm[o]}' for o, c in zip(others, coef))} on every measured "
            "row: left out of the tests (its evidence is that of the others, counted once)"
        )
    return dropped


def _measured_cov(y, gi, scale, keep, need, sd_rows, notes):
    """The measured replicate piles' pooled covariance: full with `need` dof, variances only with fewer,
    the stated SDs (as estimates with STATED_SD_DOF dof) without 2. Returns (S_w, nu_w, full, source)."""
    m = y.shape[1]
    Sw_k, nu_w = pooled_cov((y / scale[gi])[:, keep], gi)
    Sw = _embed(Sw_k, keep, m)
    source = "replicate piles"
    full_w = True
    if 2 <= nu_w < need and np.all(np.isfinite(np.diag(Sw))):
        Sw = np.diag(np.diag(Sw))  # too few dof for a full covariance: variances only
        full_w = False
        source = "replicate piles (variances only)"
        notes.append(
            f"measured replicate piles give {nu_w} dof: fewer than {need}, so the cross-observable "
            "correlation is not estimated (taken as 0)"
        )
    if nu_w >= 2 and np.all(np.isfinite(np.diag(Sw))):
        nu_w = _heavy_tail_dof((y / scale[gi])[:, keep], gi, nu_w, "measured replicate piles", notes)
    elif nu_w < 2 or not np.all(np.isfinite(np.diag(Sw))):
        if sd_rows is None:
            raise ValueError("no replicate piles and no stated SDs")
        sd = np.asarray(sd_rows, float)
        Sw = np.diag([np.nanmean((sd[:, j] / scale[gi, j]) ** 2) for j in range(m)])
        Sw = _embed(Sw[np.ix_(keep, keep)], keep, m)
        nu_w = STATED_SD_DOF
        full_w = False
        source = f"stated SDs (too few replicate piles to estimate them; taken to have {STATED_SD_DOF} dof)"
        notes.append(
            f"measurement covariance from the stated SDs: the replicate piles give {pooled_cov(y, gi)[1]} "
            f"dof, so the SDs are taken as estimates with {STATED_SD_DOF} dof (an allowance for SDs stated "
            "too small), not as exact; the goodness of fit then tests the scatter against them, and the "
            "candidate and pattern tests take their scale from the residual (F references)"
        )
    return Sw, nu_w, full_w, source


def _null_correlation(y, gi, scale, first, dem_reps, keep, Sw, SD, full_w, full_D, notes) -> dict:
    """The bootstrap's null for a part too few piles' own to estimate its correlations (stated SDs,
    variances only): its variances with the cross-observable correlation pooled over every replicate pile,
    measured and model (a pile's flanks co-vary whichever apparatus made it). The tests still whiten with
    the variances only (working independence: a correlation from a few dof would make the whitening
    erratic); the null they are calibrated against has the correlation, which the variances-only GLS
    ignores and which makes it too liberal for a column on two correlated observables (or too strict for
    their difference). Returns {"Sw_null", "SD_null"} for the parts it changes, or {}."""
    k = len(keep)
    rs, dofs = [], []
    Sm, nu_m = pooled_cov((y / scale[gi])[:, keep], gi)
    if nu_m >= 1 and np.all(np.isfinite(Sm)):
        rs.append(_corr(Sm) * nu_m)
        dofs.append(nu_m)
    if dem_reps is not None:
        reps, _, own = _model_piles(dem_reps, first)
        flat, groups = _pile_rows(reps, own, scale)
        Sd, nu_d = pooled_cov(flat[:, keep], groups)
        if nu_d >= 1 and np.all(np.isfinite(Sd)):
            rs.append(_corr(Sd) * nu_d)
            dofs.append(nu_d)
    dof = int(sum(dofs))
    if dof < 2:
        return {}
    R = sum(rs) / dof
    lo = float(np.linalg.eigvalsh(R).min()) if np.all(np.isfinite(R)) else -1.0
    if lo < NULL_MIN_EIG:  # too few piles for a positive definite correlation: shrunk toward 0 until it is
        lam = (1 - NULL_MIN_EIG) / (1 - lo)
        R = lam * R + (1 - lam) * np.eye(k)
    out = {}
    for S, full, key, what in ((Sw, full_w, "Sw_null", "measured"), (SD, full_D, "SD_null", "model")):
        var = np.diag(S)[keep]
        if full or not np.all(np.isfinite(var)) or not np.any(var > 0):
            continue
        sd = np.sqrt(var)
        out[key] = _embed(R * np.outer(sd, sd), keep, S.shape[0])
        notes.append(
            f"the {what} piles' cross-observable correlation is not their own (too few piles): the tests "
            "whiten with their variances only, and the bootstrap calibrates them against a null with the "
            f"correlation of every replicate pile, measured and model, pooled ({dof} dof; largest |r| "
            f"{np.abs(R - np.eye(k)).max():.2f})"
        )
    return out


def _corr(S: np.ndarray) -> np.ndarray:
    """The correlation matrix of a covariance (a zero variance gives zero correlations)."""
    d = np.sqrt(np.clip(np.diag(S), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        R = S / np.outer(d, d)
    R = np.where(np.isfinite(R), R, 0.0)
    np.fill_diagonal(R, 1.0)
    return R


def _heavy_tail_dof(x, groups, nu, what, notes) -> float:
    """kurtosis_dof of a pooled covariance, said in the notes where the piles' tails cost dof."""
    nu_k, kap = kurtosis_dof(x, groups, nu)
    if nu_k < nu:
        notes.append(
            f"the {what} are heavy-tailed (excess kurtosis {kap:.2g}): their covariance is counted as "
            f"{nu_k:.3g} dof, not {nu} (its own scatter is larger than for Gaussian piles)"
        )
    return nu_k


def residual_dof(pieces, J: np.ndarray) -> float:
    """Satterthwaite dof of the residual variance after a GLS fit of the columns J (N, k), when the
    covariance is a sum of estimated pieces [(V_k (N, N), nu_k)]: each piece weighted by its share of the
    residual's expected square, tr(R V_k) (R the GLS residual-forming matrix). A piece that the fitted
    columns absorb (a prediction error common to conditions whose level the base refits) then costs
    no dof."""
    V = sum(Vk for Vk, _ in pieces)
    Vi = np.linalg.inv(V)
    R = Vi
    if J.shape[1]:
        ViJ = Vi @ J
        R = Vi - ViJ @ np.linalg.pinv(J.T @ ViJ) @ ViJ.T
    return satterthwaite([(float(np.trace(R @ Vk)), nu_k) for Vk, nu_k in pieces])


def _shared_dof(parts, d, V, J, pieces) -> float:
    """residual_dof for a set whose conditions share model piles, on the observed entries. pieces:
    [(kind, S, nu)]: kind "measured" (S_w), "model" (S_D, with its cross-condition covariance) or
    "block" (S a per-condition (C, m, m) covariance, such as a signature's noise)."""
    M = np.isfinite(d) & np.isfinite(np.einsum("cii->ci", V))
    if J.shape[2]:
        M &= np.all(np.isfinite(J), axis=2)
    c, j = np.nonzero(M)
    if len(c) == 0:
        return float("inf")
    zero = np.zeros_like(parts["SD"])
    out = []
    for kind, S, nu_k in pieces:
        if kind == "measured":
            Vk = block_cov(compose_V(parts, Sw=S, SD=zero), c, j)
        elif kind == "model":
            Vk = block_cov(compose_V(parts, Sw=zero, SD=S), c, j) + cross_cov(parts, c, j, S)
        else:
            Vk = block_cov(np.where(np.isfinite(S), S, 0.0), c, j)
        out.append((Vk, nu_k))
    return residual_dof(out, J[M])


def _dem_cov(dem_reps, sd_dem, first, scale, keep, need, notes, dem_extra=None):
    """The model piles' pooled covariance S_D over the distinct sets of piles (conditions whose base spec
    is the same share them), its dof, whether full, the piles per condition (C, m), the sharing index.
    dem_extra: more piles at the same specs, in S_D's pooling only (Kc counts dem_reps, the mean's)."""
    C, m = scale.shape
    full_D = False
    share = np.arange(C)
    if dem_reps is not None:
        reps, share, own = _model_piles(dem_reps, first)
        Kc = np.sum(np.isfinite(reps), axis=2)  # (C, m)
        if dem_extra is not None:
            extra = np.asarray(dem_extra, float)[first]
            n_extra = int(np.sum(np.isfinite(extra[own]).any(axis=1)))
            reps = np.concatenate([reps, extra], axis=2)
            if n_extra:
                notes.append(
                    f"the DEM covariance pools {n_extra} more piles at the base specs (the probe pairs' "
                    "reference piles) beside the piles the prediction averages, for its dof"
                )
        if len(own) < C:  # own: one condition per distinct set of model piles
            notes.append(
                f"{C} conditions share {len(own)} distinct sets of model piles (the base model reads "
                "nothing that tells them apart): the DEM covariance is pooled over the distinct piles "
                "only, and the bootstrap draws one DEM error per shared set"
            )
        flat, groups = _pile_rows(reps, own, scale)
        SD_k, nu_D = pooled_cov(flat[:, keep], groups)
        SD = _embed(SD_k, keep, m)
        if not np.all(np.isfinite(np.diag(SD))) or nu_D < 1:
            raise ValueError("model replicate piles give no DEM covariance (K = 1?)")
        full_D = nu_D >= need
        nu_D = _heavy_tail_dof(flat[:, keep], groups, nu_D, "model replicate piles", notes)
        if not full_D:
            SD = np.diag(np.diag(SD))
            if len(keep) > 1:
                notes.append(
                    f"the model's replicate piles give {nu_D} dof: DEM cross-observable correlation "
                    "taken as 0"
                )
        else:
            SD = _well_posed(SD, keep, "model replicate piles", notes)
    else:
        SD = (
            np.diag((np.asarray(sd_dem, float) / np.nanmean(scale, 0)) ** 2)
            if sd_dem is not None
            else np.zeros((m, m))
        )
        nu_D = float("inf")
        Kc = np.ones((C, m))
    return SD, nu_D, full_D, Kc, share


def redundant_observables(y: np.ndarray, tol: float = 1e-3) -> dict:
    """Observables that are a non-negative combination of the others on every measured row (a photo's
    angle_deg is the mean of its two flank angles): {index: (others, coefficients)}.

    Found from the rows themselves (intercept included; 1 - R^2 < tol on at least m + 3 complete rows,
    rounding of the CSV allowed for), and only where the observable is never measured without them.
    Such an observable adds no evidence, and with few replicates its correlation with its parts would be
    taken as 0: it would count the same evidence again.
    """
    y = np.asarray(y, float)
    m = y.shape[1]
    out: dict = {}
    live = list(range(m))
    for j in range(m):
        others = [o for o in live if o != j]
        if not others:
            continue
        fin = np.isfinite(y[:, j])
        ok = fin & np.all(np.isfinite(y[:, others]), axis=1)
        if ok.sum() < m + 3 or ok.sum() < fin.sum():
            continue
        A = np.column_stack([np.ones(ok.sum()), y[ok][:, others]])
        yj = y[ok, j]
        tot = float(np.sum((yj - yj.mean()) ** 2))
        if tot <= 0:
            continue
        b, *_ = np.linalg.lstsq(A, yj, rcond=None)
        if float(np.sum((yj - A @ b) ** 2)) / tot < tol and np.all(b[1:] > -tol):
            out[j] = (others, b[1:])
            live.remove(j)
    return out


def shared_piles(reps: np.ndarray) -> np.ndarray:
    """For model piles (C, m, K) per condition: the index of the first condition with the very same piles
    (conditions whose base spec is the same share one cache entry, so one DEM error)."""
    keys = [np.nan_to_num(r, nan=np.inf).tobytes() for r in np.asarray(reps, float)]
    first: dict = {}
    return np.array([first.setdefault(k, c) for c, k in enumerate(keys)], int)


def _model_piles(dem_reps, first):
    """Each condition's model piles (C, m, K), the index of the first condition with the very same piles,
    and the conditions that are their own first (one per distinct set of piles)."""
    reps = np.asarray(dem_reps, float)[first]
    share = shared_piles(reps)
    return reps, share, np.flatnonzero(share == np.arange(len(first)))


def _pile_rows(reps, own, scale):
    """The distinct sets' piles as rows (piles, m) on their pooling scale, and each row's set: what a pooled
    covariance of the model piles reads."""
    flat = (reps[own] / scale[own, :, None]).transpose(0, 2, 1).reshape(-1, reps.shape[1])
    return flat, np.repeat(np.arange(len(own)), reps.shape[2])


def _embed(S_k: np.ndarray, keep: np.ndarray, m: int) -> np.ndarray:
    """An (m, m) covariance with S_k on the kept observables, unit variance and no correlation elsewhere
    (the dropped observables' d are NaN, so these entries are never used)."""
    S = np.eye(m)
    S[np.ix_(keep, keep)] = S_k
    return S


def _well_posed(S: np.ndarray, keep: np.ndarray, what: str, notes: list) -> np.ndarray:
    """A full covariance estimate made positive definite: shrunk toward its diagonal just enough that its
    correlation matrix has eigenvalues >= MIN_EIG (a rank-deficient estimate would make V singular)."""
    Sk = S[np.ix_(keep, keep)]
    sd = np.sqrt(np.diag(Sk))
    if len(keep) < 2 or not np.all(sd > 0):
        return S
    R = Sk / np.outer(sd, sd)
    lo = float(np.linalg.eigvalsh(R)[0])
    if lo >= MIN_EIG:
        return S
    lam = (MIN_EIG - lo) / (1.0 - lo)
    out = S.copy()
    out[np.ix_(keep, keep)] = (1 - lam) * Sk + lam * np.diag(np.diag(Sk))
    notes.append(
        f"the {what} give a singular cross-observable covariance: shrunk toward its diagonal "
        f"(weight {lam:.3g} on the diagonal) to make it positive definite"
    )
    return out


def psd_factor(S: np.ndarray) -> np.ndarray:
    """A factor L with L L' = S for a symmetric positive semi-definite S (negative rounding clipped)."""
    w, U = np.linalg.eigh(0.5 * (S + np.swapaxes(S, -1, -2)))
    return U * np.sqrt(np.clip(w, 0.0, None))[..., None, :]


def _factor(S: np.ndarray) -> np.ndarray:
    """Cholesky factor of S (as before: the same draws where it exists), else the PSD factor."""
    try:
        return np.linalg.cholesky(S + 1e-15 * np.eye(S.shape[-1]))
    except np.linalg.LinAlgError:
        return psd_factor(S)


def compose_V(parts, Sw=None, SD=None) -> np.ndarray:
    """V_c = D_c (S_w / n_c + S_D / K_c) D_c for every condition (optionally with other S_w, S_D)."""
    Sw = parts["Sw"] if Sw is None else Sw
    SD = parts["SD"] if SD is None else SD
    n, K, D = parts["n"], parts["K"], parts["scale"]
    inv_n = 1.0 / np.sqrt(n[:, :, None] * n[:, None, :])
    inv_k = 1.0 / np.sqrt(K[:, :, None] * K[:, None, :])
    Dm = D[:, :, None] * D[:, None, :]
    if Sw.ndim == 2:
        return Dm * (Sw[None] * inv_n + SD[None] * inv_k)
    return Dm[None] * (Sw[:, None] * inv_n[None] + SD[:, None] * inv_k[None])  # (B, C, m, m)


def block_cov(V: np.ndarray, c: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The covariance (N, N) (or (B, N, N)) of the stacked entries (c, j) from per-condition blocks V
    (C, m, m) (or (B, C, m, m)): zero between different conditions."""
    same = c[:, None] == c[None, :]
    return np.where(same, V[..., c[:, None], j[:, None], j[None, :]], 0.0)


def cross_cov(parts: dict | None, c: np.ndarray, j: np.ndarray, SD: np.ndarray | None = None):
    """The covariance between stacked entries of different conditions that share their model piles: the
    same K piles are their prediction, so its error D S_D D / K is common to them (0 where none share)."""
    share = None if parts is None else parts.get("share")
    if share is None or len(np.unique(share)) == len(share) or len(c) == 0:
        return 0.0
    share = np.asarray(share)
    same = (share[c][:, None] == share[c][None, :]) & (c[:, None] != c[None, :])
    if not same.any():
        return 0.0
    D, K = parts["scale"][c, j], parts["K"][c, j]
    fac = np.where(same, D[:, None] * D[None, :] / np.sqrt(K[:, None] * K[None, :]), 0.0)
    SD = parts["SD"] if SD is None else SD
    return fac * SD[..., j[:, None], j[None, :]]


def stacked_cov(cd: CondData, M: np.ndarray, V: np.ndarray | None = None) -> np.ndarray:
    """The covariance of the observed condition means d[M], stacked condition by condition: the blocks
    V_c and, between conditions that share their model piles, the common prediction error."""
    c, j = np.nonzero(M)
    return block_cov(cd.V if V is None else V, c, j) + cross_cov(getattr(cd, "parts", None), c, j)


class Whitened:
    """The stacked whitened system of a CondData: z (N), X (N, k), a whitening map for other columns.

    Stacked condition by condition; whitened with the Cholesky factor of the whole covariance, which is
    block diagonal unless conditions share their model piles (stacked_cov)."""

    def __init__(self, cd: CondData, d: np.ndarray | None = None, J: np.ndarray | None = None):
        self.cd = cd
        d = cd.d if d is None else d
        J = cd.J if J is None else J
        M = np.isfinite(d) & np.isfinite(np.einsum("cii->ci", cd.V))
        if J.shape[2]:
            M &= np.all(np.isfinite(J), axis=2)
        self.M = M
        self.cond = np.nonzero(M)[0].astype(int)
        N = len(self.cond)
        self.L = np.linalg.cholesky(stacked_cov(cd, M)) if N else np.zeros((0, 0))
        self._Linv_nz = None
        self.z = self._solve(d[M]) if N else np.zeros(0)
        self.X = self._solve(J[M]) if N else np.zeros((0, J.shape[2]))

    def _solve(self, b: np.ndarray) -> np.ndarray:
        return linalg.solve_triangular(self.L, b, lower=True)

    def col(self, s: np.ndarray) -> np.ndarray:
        """Whiten a (C, m) column; NaN where the column is missing, and on every whitened entry that
        depends on a missing one."""
        v = np.asarray(s, float)[self.M]
        bad = ~np.isfinite(v)
        out = self._solve(np.where(bad, 0.0, v)) if self.N else np.zeros(0)
        if bad.any():
            if self._Linv_nz is None:
                self._Linv_nz = np.abs(self._solve(np.eye(self.N))) > 0
            out[(self._Linv_nz.astype(int) @ bad.astype(int)) > 0] = np.nan
        return out

    @property
    def N(self) -> int:
        return len(self.z)


def _lstsq(z, X):
    if X.shape[1] == 0:
        return np.zeros(0), float(z @ z)
    b, *_ = np.linalg.lstsq(X, z, rcond=None)
    e = z - X @ b
    return b, float(e @ e)


def f_sf(F: float, q: float, dof2: float) -> float:
    if not np.isfinite(F):
        return float("nan")
    return float(_f_sf_array(F, q, dof2))


def nested_test(
    w: Whitened, X0: np.ndarray, add: np.ndarray, bounded: bool = False, level: float = 0.90
) -> dict:
    """F test of the columns `add` (N, q) beyond X0; bounded: the single added coefficient is >= 0."""
    nu = w.cd.nu_nested()
    add = add.reshape(w.N, -1)
    ok = np.all(np.isfinite(add), axis=1)
    z, A, B = w.z[ok], X0[ok], add[ok]
    q = B.shape[1]
    X1 = np.column_stack([A, B])
    dof = len(z) - X1.shape[1]
    rank = np.linalg.matrix_rank(X1) if X1.size else 0
    out = {"q": q, "dof": dof, "nu": nu, "n": len(z)}
    if dof < MIN_DOF or rank < X1.shape[1]:
        out.update(
            F=float("nan"),
            p_value=float("nan"),
            estimate=np.full(q, np.nan),
            se=np.full(q, np.nan),
            undecidable=(
                f"too few conditions: {len(z)} whitened residuals for {X1.shape[1]} coefficients"
                if dof < MIN_DOF
                else "the added column is collinear with the base signatures"
            ),
        )
        return out
    _, Q0 = _lstsq(z, A)
    b, Q1 = _lstsq(z, X1)
    dof2 = dof + nu
    phi = (Q1 + nu) / dof2 if np.isfinite(nu) else 1.0
    F = max(Q0 - Q1, 0.0) / q / phi
    p = f_sf(F, q, dof2)
    cov = np.linalg.inv(X1.T @ X1) * phi
    se = np.sqrt(np.diag(cov)[-q:])
    est = b[-q:]
    if bounded and q == 1:
        p = 1.0 if est[0] <= 0 else 0.5 * p
    t = stats.t.ppf(0.5 + level / 2, dof2) if np.isfinite(dof2) else stats.norm.ppf(0.5 + level / 2)
    out.update(
        F=float(F),
        p_value=float(p),
        estimate=est,
        se=se,
        ci=np.column_stack([est - t * se, est + t * se]),
        Q0=Q0,
        Q1=Q1,
        phi=float(phi),
        coef=b,
        undecidable=None,
    )
    return out


def signature_parts(s_reps: np.ndarray, scale: np.ndarray, need: int | None = None) -> dict | None:
    """Sampling covariance of a mean signature from its probe replicates, and its pieces; None where
    there is no noise estimate (one replicate, or fewer than 1 dof).

    s_reps (C, m, R): the signature of each probe replicate pair, (probe_r - reference_r) / step. Their
    scatter within a condition is the DEM noise the mean signature carries (pooled over conditions, as
    relative scatter where `scale` is not 1, like V). Full cross-observable covariance with m + 2 dof
    (or `need`), else variances only. Returns "S" (m, m), the pooled relative covariance of one pair's
    signature, its "dof", "full", and "factor" (C, m, m): the covariance is mean_signature_cov(parts).
    """
    s_reps = np.asarray(s_reps, float)
    C, m, R = s_reps.shape
    if R < 2:
        return None
    flat = (s_reps / scale[:, :, None]).transpose(0, 2, 1).reshape(-1, m)
    S, dof = pooled_cov(flat, np.repeat(np.arange(C), R))
    if dof < 1 or not np.all(np.isfinite(np.diag(S))):
        return None
    full = dof >= (m + 2 if need is None else need)
    if not full:
        S = np.diag(np.diag(S))
    Rc = np.maximum(np.sum(np.isfinite(s_reps), axis=2), 1).astype(float)  # (C, m)
    inv_r = 1.0 / np.sqrt(Rc[:, :, None] * Rc[:, None, :])
    factor = scale[:, :, None] * scale[:, None, :] * inv_r
    return {"S": S, "dof": int(dof), "full": bool(full), "factor": factor}


def mean_signature_cov(parts: dict) -> np.ndarray:
    """(C, m, m) sampling covariance of the mean signature from signature_parts: factor * S."""
    return parts["factor"] * parts["S"][None]


def restore_pd(W: np.ndarray) -> np.ndarray:
    """W = V + a^2 S_s (V positive definite, S_s semi-definite) as it is in exact arithmetic: where a^2 S_s
    is so large that a rank-deficient S_s swamps V in rounding, V's share is restored on the diagonal."""
    return _pd_factor(W)[0]


def _pd_factor(W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(restore_pd(W), its lower Cholesky factor): the factorisation that tests W is the one used."""
    try:
        return W, np.linalg.cholesky(W)
    except np.linalg.LinAlgError:
        W = W + 1e-12 * float(np.max(np.abs(np.diag(W)))) * np.eye(len(W))
        return W, np.linalg.cholesky(W)


def strength_interval(
    cd: CondData,
    d: np.ndarray,
    J: np.ndarray,
    s: np.ndarray,
    S_s: np.ndarray,
    level: float = 0.90,
    start: tuple | None = None,
    crit: float | None = None,
) -> dict:
    """Interval for a candidate's strength a when its signature is itself a noisy estimate (errors in
    variables): d_c = J_c b + a s_c + e_c, the signature observed as s_c + eta_c, Var(e_c) = V_c,
    Var(eta_c) = S_s,c (from the probe replicates).

    Estimate: the minimum of the profile (true signatures profiled out, as in Deming regression)
      Q(a) = min_b sum_c r_c' W_c^-1 r_c,   r_c = d_c - a s_c - J_c b,   W_c = V_c + a^2 S_s,c.
    Interval: the values a0 that a test of a = a0 accepts (Fieller's construction for a ratio, as a
    score test). Under a = a0, r(a0) = d - a0 s has covariance W(a0) and s~ = s + a0 S_s W^-1 r(a0) is
    uncorrelated with it (independent for Gaussian noise), so the F test of s~ beyond J on r(a0), whitened
    with W(a0), is the same F test as nested_test (F(1, dof + nu), phi from the replicate scatter) and
    exact for known covariances. The interval is the connected set around the estimate where F stays
    below its 1 - level quantile; a side where it never rises that far is unbounded (inf). With S_s = 0
    it is the GLS interval. The profile's likelihood ratio is not used: it is anti-conservative here
    (its minimum over a also inflates W).
    d (C, m), J (C, m, k), s (C, m), S_s (C, m, m). start: (estimate, se) of the plain GLS fit.
    crit: the critical F (default the F(1, dof + nu) quantile; bootstrap_quantile calibrates it for the
    estimated V, as the p values are).
    """
    M = np.isfinite(d) & np.isfinite(np.einsum("cii->ci", cd.V)) & np.isfinite(s)
    if J.shape[2]:
        M &= np.all(np.isfinite(J), axis=2)
    M &= np.isfinite(np.einsum("cii->ci", S_s))
    N, k = int(M.sum()), J.shape[2]
    dof = N - k - 1
    nan = {"estimate": float("nan"), "ci": [float("nan")] * 2, "dof": dof}
    if dof < MIN_DOF:
        return nan
    ci_, cj_ = np.nonzero(M)
    Vf = stacked_cov(cd, M)
    Ssf = block_cov(np.where(np.isfinite(S_s), S_s, 0.0), ci_, cj_)
    dm, sm = d[M], s[M]
    Jm = J[M] if k else np.zeros((N, 0))
    nu = cd.nu_nested()
    dof2 = dof + nu

    def Q(a):
        _, L = _pd_factor(Vf + a * a * Ssf)
        r = dm - a * sm
        Wr = linalg.cho_solve((L, True), r)
        q = float(r @ Wr)
        if k:
            H = Jm.T @ linalg.cho_solve((L, True), Jm)
            g = Jm.T @ Wr
            q -= float(g @ np.linalg.lstsq(H, g, rcond=None)[0])
        return q

    def F(a):
        _, L = _pd_factor(Vf + a * a * Ssf)
        r = dm - a * sm
        st = sm + a * (Ssf @ linalg.cho_solve((L, True), r))
        z = linalg.solve_triangular(L, r, lower=True)
        X = linalg.solve_triangular(L, Jm, lower=True) if k else np.zeros((N, 0))
        x = linalg.solve_triangular(L, st, lower=True)
        _, Q0 = _lstsq(z, X)
        _, Q1 = _lstsq(z, np.column_stack([X, x]))
        phi = (Q1 + nu) / dof2 if np.isfinite(nu) else 1.0
        return max(Q0 - Q1, 0.0) / phi

    a0, se0 = start if start is not None else (0.0, 1.0)
    if not (np.isfinite(a0) and np.isfinite(se0) and se0 > 0):
        return nan
    grid = a0 + se0 * np.linspace(-8, 8, 65)
    qs = np.array([Q(a) for a in grid])
    i = int(np.argmin(qs))
    lo_b, hi_b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    res = optimize.minimize_scalar(Q, bounds=(lo_b, hi_b), method="bounded", options={"xatol": 1e-6 * se0})
    a_hat = float(res.x) if res.fun <= qs[i] else float(grid[i])
    if crit is None or not np.isfinite(crit):
        crit = stats.f.ppf(level, 1, dof2) if np.isfinite(dof2) else stats.chi2.ppf(level, 1)
    f = lambda a: F(a) - crit
    ends = []
    for sign in (-1.0, 1.0):
        step, inner, end = 0.25 * se0, a_hat, float("inf") * sign
        for _ in range(80):  # outward in growing steps: the first point beyond the critical level
            outer = inner + sign * step
            if f(outer) > 0:
                end = optimize.brentq(f, inner, outer, xtol=1e-8 * se0) if f(inner) < 0 else outer
                break
            inner, step = outer, step * 1.5
            if abs(inner - a_hat) > 1e6 * (abs(a_hat) + se0):
                break
        ends.append(float(end))
    return {"estimate": a_hat, "ci": ends, "dof": dof, "F_at_estimate": F(a_hat)}


def gof(w: Whitened, X: np.ndarray, alpha: float = 0.01) -> dict:
    """Lack of fit: between-condition misfit after fitting X, against the replicate scatter (F(dof, nu)).

    Also per condition: its share of the misfit, leverage-corrected, against F(m_c - h_c, nu); the
    conditions whose own p < alpha / C (Bonferroni) are named as where the model fails.
    """
    ok = np.all(np.isfinite(X), axis=1) if X.size else np.ones(w.N, bool)
    z, A, cond = w.z[ok], X[ok], w.cond[ok]
    dof = len(z) - (np.linalg.matrix_rank(A) if A.size else 0)
    nu = w.cd.nu
    if dof < 1:
        return {
            "Q": float("nan"),
            "dof": dof,
            "nu": nu,
            "F": float("nan"),
            "p_value": float("nan"),
            "undecidable": "too few conditions to test the fit",
            "conditions": [],
        }
    b, Q = _lstsq(z, A)
    e = z - (A @ b if A.shape[1] else 0)
    H = A @ np.linalg.pinv(A) if A.shape[1] else np.zeros((len(z), len(z)))
    F = Q / dof
    p = f_sf(F, dof, nu)
    per = []
    C = len(w.cd.labels)
    for c in np.unique(cond):
        mc = cond == c
        df_c = float(mc.sum() - np.trace(H[np.ix_(mc, mc)]))
        qc = float(e[mc] @ e[mc])
        pc = f_sf(qc / df_c, df_c, nu) if df_c > 0.05 else float("nan")
        per.append(
            {
                "condition": w.cd.labels[c],
                "index": int(c),
                "chi2": qc,
                "dof": df_c,
                "p_value": pc,
                "fails": bool(np.isfinite(pc) and pc < alpha / max(C, 1)),
            }
        )
    return {
        "Q": Q,
        "dof": dof,
        "nu": nu,
        "F": float(F),
        "p_value": p,
        "undecidable": None,
        "conditions": per,
        "coef": b,
    }


def noisy_cd(cd: CondData, d: np.ndarray, sig: dict, a: float) -> CondData:
    """cd with V replaced by W = V + a^2 S_s: the residual's covariance once a candidate whose signature
    is a noisy estimate (sig = signature_parts) is in at strength a; nu the Satterthwaite dof of W, and
    the bootstrap parts extended so that S_s is redrawn (Wishart at its dof) beside S_w and S_D."""
    a2 = float(a) ** 2 if np.isfinite(a) else 0.0
    Ss = mean_signature_cov(sig)
    W = cd.V + a2 * np.where(np.isfinite(Ss), Ss, 0.0)
    nu = cd.nu
    parts = getattr(cd, "parts", None)
    if parts is not None and a2 > 0:
        C, m = d.shape
        share = parts.get("share")
        if share is not None and len(np.unique(share)) < C:
            nu = _shared_dof(
                parts,
                d,
                W,
                cd.J,
                [("measured", parts["Sw"], parts["nu_w"]), ("model", parts["SD"], parts["nu_D"])]
                + [("block", a2 * Ss, sig["dof"])],
            )
        else:
            nus = []
            for c in range(C):
                for j in range(m):
                    if j in parts.get("dropped", []):
                        continue
                    dd = parts["scale"][c, j] ** 2
                    nus.append(
                        satterthwaite(
                            [
                                (dd * parts["Sw"][j, j] / parts["n"][c, j], parts["nu_w"]),
                                (dd * parts["SD"][j, j] / parts["K"][c, j], parts["nu_D"]),
                                (a2 * Ss[c, j, j], sig["dof"]),
                            ]
                        )
                    )
            nu = float(np.min(nus)) if nus else nu
    cdW = CondData(cd.d, W, cd.J, nu, cd.n, cd.labels, cd.J2, cd.notes, cd.cov_source, cd.nu_tests)
    if parts is not None:
        cdW.parts = {**parts, "Ss": sig["S"], "nu_s": sig["dof"], "full_s": sig["full"]}
        cdW.parts["Ss_factor"] = a2 * sig["factor"]
    return cdW


def eiv_gof(
    cd: CondData,
    d: np.ndarray,
    J: np.ndarray,
    s: np.ndarray,
    sig: dict,
    a: float,
    alpha: float = 0.01,
    B: int = 0,
    seed: int = 0,
) -> dict:
    """Lack of fit after a candidate whose signature is itself a noisy estimate (errors in variables).

    Under the candidate at strength a the residual d - a s - J b has covariance W = V + a^2 S_s (S_s the
    mean signature's covariance from the probe replicates, sig = signature_parts), not V: gof, whitened
    with W at the fitted strength a (the errors-in-variables estimate of strength_interval), on [J, s].
    The reference: F(dof, nu_W), nu_W the Satterthwaite dof of V + a^2 S_s; with B > 0 the parametric
    bootstrap of bootstrap_p, which also redraws S_s (Wishart at its dof) beside S_w and S_D.
    With S_s = 0 (or a = 0) it is gof on V. d (C, m), J (C, m, k), s (C, m).
    """
    cdW = noisy_cd(cd, d, sig, a)
    parts = getattr(cd, "parts", None)
    w = Whitened(cdW, d, J)
    g = gof(w, np.column_stack([w.X, w.col(np.asarray(s, float))]), alpha)
    g["strength"] = float(a)
    g["covariance"] = "V + a^2 S_s: the signature's probe-replicate noise at the fitted strength"
    if B and not g["undecidable"] and parts is not None:
        g["p_analytic"] = g["p_value"]
        g["p_value"] = bootstrap_p(
            cdW, np.concatenate([J, np.asarray(s, float)[:, :, None]], axis=2), None, g["F"], B=B, seed=seed
        )
    return g


def gauss_newton(cd: CondData, iters: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refit the base on the per-condition quadratic d - J b - J2 b^2 / 2 (GLS); returns (b, d_new, J_new).

    Without J2 this is the linear fit (one step). The tests then run linearised at the refit: the
    residual d_new and the local Jacobian J + J2 b.
    """
    k = cd.J.shape[2]
    b = np.zeros(k)
    if k == 0:
        return b, cd.d, cd.J
    J2 = cd.J2 if cd.J2 is not None else np.zeros_like(cd.J)
    J2 = np.where(np.isfinite(J2), J2, 0.0)
    for _ in range(iters if cd.J2 is not None else 1):
        dn = cd.d - np.einsum("cmk,k->cm", cd.J, b) - 0.5 * np.einsum("cmk,k->cm", J2, b * b)
        Jn = cd.J + J2 * b
        w = Whitened(cd, dn, Jn)
        step, _ = _lstsq(w.z, w.X)
        b = b + step
        if np.linalg.norm(step) < 1e-10 * (1 + np.linalg.norm(b)):
            break
    dn = cd.d - np.einsum("cmk,k->cm", cd.J, b) - 0.5 * np.einsum("cmk,k->cm", J2, b * b)
    return b, dn, cd.J + J2 * b


def pattern_columns(values: dict, C: int, m: int, observables) -> dict:
    """Regressors (C, m, q) for residual-pattern tests: a numeric column's centred value on one observable
    (q = 1), or a label column's level indicators (q = levels - 1). values: column -> per-condition value."""
    out = {}
    for name, vals in values.items():
        v = list(vals)
        num = np.array(
            [x if isinstance(x, (int, float)) and not isinstance(x, bool) else np.nan for x in v], float
        )
        for j, obs in enumerate(observables):
            if np.all(np.isfinite(num)) and len(np.unique(num)) >= 3:
                col = np.zeros((C, m, 1))
                col[:, j, 0] = num - num.mean()
                out[(name, obs, "numeric")] = col
            else:
                labs = [str(x) for x in v]
                levels = sorted(set(labs))
                if 1 < len(levels) < C:
                    col = np.zeros((C, m, len(levels) - 1))
                    for q, lev in enumerate(levels[1:]):
                        col[[i for i, x in enumerate(labs) if x == lev], j, q] = 1.0
                    out[(name, obs, "categorical")] = col
    return out


def whiten_cols(w: Whitened, cols: np.ndarray) -> np.ndarray:
    """Whiten (C, m, q) regressors to (N, q)."""
    return np.column_stack([w.col(cols[:, :, q]) for q in range(cols.shape[2])])


# ---- parametric bootstrap of the covariance estimation ---------------------------------------------


def _draw_cov(rng, S, nu, full, B, common=False):
    """B draws of a covariance estimate with nu dof around S (Wishart; variances only: scaled chi2).
    common: one chi2 scale per draw for every observable (stated SDs: their error is one allowance for
    SDs stated too small together, as the analytic F(dof, nu) reference has it)."""
    m = S.shape[0]
    if not np.isfinite(nu):
        return np.repeat(S[None], B, axis=0)
    nu_i = max(int(round(nu)), 1)
    if common:
        return S[None] * (rng.chisquare(nu_i, B) / nu_i)[:, None, None]
    if full:
        Lc = _factor(S)
        Xd = rng.standard_normal((B, nu_i, m)) @ Lc.T
        return np.einsum("bni,bnj->bij", Xd, Xd) / nu_i
    out = np.zeros((B, m, m))
    idx = np.arange(m)
    out[:, idx, idx] = np.diag(S)[None] * rng.chisquare(nu_i, (B, m)) / nu_i
    return out


def _masked(V, M):
    """Covariances with the unobserved entries made independent unit variances (they then carry nothing)."""
    V = np.where(M[..., :, None] & M[..., None, :], V, 0.0)
    eye = np.eye(V.shape[-1], dtype=bool)
    return np.where(eye & ~M[..., :, None], 1.0, V)


def _rss(z, X):
    """Batched residual sum of squares of z (B, N) on X (B, N, p) and the last coefficient."""
    if X.shape[-1] == 0:
        return np.einsum("bn,bn->b", z, z), np.zeros(z.shape[0])
    Xt = X.transpose(0, 2, 1)
    G = Xt @ X
    r = (Xt @ z[..., None])[..., 0]
    p = G.shape[-1]
    coef = np.linalg.solve(
        G + 1e-12 * np.trace(G, axis1=1, axis2=2)[:, None, None] * np.eye(p), r[..., None]
    )[..., 0]
    e = z - (X @ coef[..., None])[..., 0]
    return np.sum(e * e, axis=1), coef[:, -1]


def _null_errors(rng, cd, M, B):
    """B null draws of the condition-mean errors (B, C, m): the measured part per condition, the DEM part
    once per set of conditions that share their model piles (parts["share"]), so it is common to them."""
    parts = cd.parts
    C, m = cd.d.shape
    share = parts.get("share", np.arange(C))
    SDn = parts.get("SD_null", parts["SD"])
    V = cd.V
    if "Sw_null" in parts or "SD_null" in parts:
        # the null's V: the tests' own, with the correlations its parts' piles could not give
        V = V + compose_V(parts, parts.get("Sw_null"), SDn) - compose_V(parts)
    if len(np.unique(share)) == C:
        Lt = _factor(_masked(V, M))
        return np.einsum("cij,bcj->bci", Lt, rng.standard_normal((B, C, m))) * M[None]
    K = parts["K"]
    SDk = SDn[None] / np.sqrt(K[:, :, None] * K[:, None, :])  # (C, m, m) relative, per condition
    Dm = parts["scale"][:, :, None] * parts["scale"][:, None, :]
    Vw = V - Dm * SDk  # every part of V but the model piles' (the measured, a signature's noise)
    Lw = _factor(_masked(Vw, M))
    e = np.einsum("cij,bcj->bci", Lw, rng.standard_normal((B, C, m)))
    LD = _factor(SDk)
    eps = np.einsum("cij,bcj->bci", LD, rng.standard_normal((B, C, m)))[:, share]  # one per shared set
    return (e + parts["scale"][None] * eps) * M[None]


def _boot_draws(cd, M, B, seed):
    """Null data and inverse Cholesky factors of re-estimated covariances (cached: common random numbers).
    Both on the observed entries, stacked as Whitened stacks them."""
    cache = cd.__dict__.setdefault("_boot", {})
    key = (M.tobytes(), B, seed)
    if key not in cache:
        parts = cd.parts
        rng = np.random.default_rng(seed)
        e = _null_errors(rng, cd, M, B)
        SDb = _draw_cov(rng, parts["SD"], parts["nu_D"], parts["full_D"], B)
        Swb = _draw_cov(rng, parts["Sw"], parts["nu_w"], parts["full_w"], B, parts.get("stated", False))
        Vs = compose_V(parts, Swb, SDb)
        if "Ss" in parts:  # errors in variables (eiv_gof): the signature's covariance is an estimate too
            Ss = _draw_cov(rng, parts["Ss"], parts["nu_s"], parts["full_s"], B)
            Vs = Vs + parts["Ss_factor"][None] * Ss[:, None]
        c, j = np.nonzero(M)
        Vf = block_cov(Vs, c, j) + cross_cov(parts, c, j, SDb)
        Li = np.linalg.inv(np.linalg.cholesky(Vf))
        z = (Li @ e[:, c, j][..., None])[..., 0]
        for old in [k for k in cache if k[1] == B]:
            del cache[old]  # one set of draws per size: the tests of one diagnosis share them
        cache[key] = (Li, z)
    return cache[key]


def _white(Li, M, R):
    """Whiten raw regressors R (C, m, q) on the observed entries with every draw's factors: (B, N, q)."""
    return Li @ R[M]


def bootstrap_p(
    cd: CondData,
    A_raw: np.ndarray,
    add_raw: np.ndarray | None,
    observed: float,
    bounded: bool = False,
    B: int = 1000,
    seed: int = 0,
) -> float:
    """p value of a test statistic calibrated by parametric bootstrap (the null with the estimated V).

    The data are redrawn from N(0, V) and the covariances S_w, S_D re-estimated (Wishart at their dof),
    then whitened and tested exactly as the data were. add_raw None: the goodness-of-fit statistic
    Q / dof; else the nested F of the added columns (C, m, q) beyond A_raw (C, m, k).
    Not floored at 1 / (B + 1): where fewer than 10 draws reach the observed value, the draws are redrawn
    TAIL_DRAWS times as many (memory allowing), and where still fewer reach it the analytic F tail is
    used, scaled to equal the draws' own tail at their 10th-largest value (calib.stats.multiple.tail_p),
    so that Holm over many tests can still reach a small level. (The F tail is lighter than the
    bootstrap's: extrapolated from the 10th of 300 draws to a Holm level it made p values too small.)
    With stated SDs a nested test's p is the larger of this and the residual-scaled F reference's.
    """
    if not np.isfinite(observed):
        return float("nan")
    if bounded and observed <= 0:
        return 1.0
    out = _boot_stats(cd, A_raw, add_raw, bounded, B, seed)
    if out is None:
        return float("nan")
    stat, q, dof2 = out
    p, how = tail_p(stat, observed, lambda x: f_sf(x, q, dof2))
    N = int(np.sum(np.isfinite(cd.d)))
    B_hi = int(min(TAIL_DRAWS * B, max(B, TAIL_CELLS / max(N, 1) ** 2)))
    if how == "tail" and B_hi > B:
        stat = _boot_stats(cd, A_raw, add_raw, bounded, B_hi, seed)[0]
        p = tail_p(stat, observed, lambda x: f_sf(x, q, dof2))[0]
    if add_raw is not None and cd.nu_tests == 0.0:
        # stated SDs: the bootstrap trusts their size relative to the DEM part, the quasi-likelihood F
        # does not; the larger of the two p values holds when the stated SDs are too small
        p = max(p, (0.5 if bounded else 1.0) * f_sf(observed, q, dof2))
    return p


def bootstrap_quantile(
    cd: CondData, A_raw: np.ndarray, add_raw: np.ndarray, level: float = 0.90, B: int = 1000, seed: int = 0
) -> float:
    """The level quantile of the (two-sided) nested F of add_raw beyond A_raw under the null, by the
    parametric bootstrap of bootstrap_p: the critical value of an interval that inverts that test."""
    out = _boot_stats(cd, A_raw, add_raw, False, B, seed)
    return float("nan") if out is None else float(np.quantile(out[0], level))


def bootstrap_family_p(
    cd: CondData,
    A_raw: np.ndarray,
    adds: list,
    observed: list,
    p_marginal: list,
    B: int = 1000,
    seed: int = 0,
) -> tuple[np.ndarray, str]:
    """Family-wise adjusted p values of the nested F tests of each adds[j] (C, m, q) beyond A_raw.

    Westfall-Young step-down minP over the parametric bootstrap's draws, which every test shares (the same
    null data and re-estimated covariances), with each test's analytic F p as its pivot: tests as
    correlated as a column's effect on the two flank angles then cost less than Holm's m-fold. Where the
    first step's p rests on fewer than 10 draws they are redrawn TAIL_DRAWS times as many (memory allowing).
    Never above Holm's over p_marginal (each test's own bootstrap_p, not floored at 1 / (B + 1)), never
    below a test's own p. Holm alone with stated SDs (their quasi-likelihood F guard is per test), with
    fewer than two finite tests, or where the tests do not share their observed entries.
    Returns (adjusted p, "westfall-young" or "holm").
    """
    p_marg = np.asarray(p_marginal, float)
    h = holm(p_marg)
    ok = [j for j in range(len(adds)) if np.isfinite(observed[j]) and np.isfinite(p_marg[j])]
    if getattr(cd, "parts", None) is None or cd.nu_tests == 0.0 or len(ok) < 2:
        return h, "holm"
    masks = [_boot_mask(cd, A_raw, adds[j]) for j in ok]
    if any(not np.array_equal(masks[0], Mj) for Mj in masks[1:]):
        return h, "holm"

    def step(Bn):
        u_obs, u_draws = [], []
        for j in ok:
            stat, q, dof2 = _boot_stats(cd, A_raw, adds[j], False, Bn, seed)
            u_draws.append(_f_sf_array(stat, q, dof2))
            u_obs.append(f_sf(float(observed[j]), q, dof2))
        return westfall_young(np.array(u_obs), np.column_stack(u_draws))

    adj, first = step(B)
    N = int(masks[0].sum())
    B_hi = int(min(TAIL_DRAWS * B, max(B, TAIL_CELLS / max(N, 1) ** 2)))
    if first < 10 and B_hi > B:
        adj, _ = step(B_hi)
    out = np.full(len(adds), np.nan)
    out[ok] = np.maximum(np.minimum(adj, h[ok]), p_marg[ok])
    return out, "westfall-young"


def _f_sf_array(F: np.ndarray, q: float, dof2: float) -> np.ndarray:
    """The F(q, dof2) upper tail of statistics F (chi2 / q with infinite dof2); f_sf for one value."""
    if not np.isfinite(dof2):
        return stats.chi2.sf(F * q, q)
    return stats.f.sf(F, q, dof2)


def _boot_mask(cd, A_raw, add_raw):
    """The entries a bootstrap test uses: observed, with a finite variance and finite regressors."""
    M = np.isfinite(cd.d) & np.isfinite(np.einsum("cii->ci", cd.V))
    if A_raw.shape[2]:
        M &= np.all(np.isfinite(A_raw), axis=2)
    if add_raw is not None:
        M &= np.all(np.isfinite(add_raw), axis=2)
    return M


def _boot_stats(cd, A_raw, add_raw, bounded, B, seed):
    """Bootstrap draws of the goodness-of-fit (add_raw None) or nested F statistic under the null, with
    the dofs (q, dof2) of its analytic F reference."""
    if getattr(cd, "parts", None) is None:
        return None
    M = _boot_mask(cd, A_raw, add_raw)
    Li, z = _boot_draws(cd, M, B, seed)
    A = _white(Li, M, A_raw) if A_raw.shape[2] else np.zeros((B, z.shape[1], 0))
    N = int(M.sum())
    Q0, _ = _rss(z, A)
    kA = np.linalg.matrix_rank(A_raw[M]) if A_raw.shape[2] else 0
    if add_raw is None:
        stat = Q0 / max(N - kA, 1)
        ref = (max(N - kA, 1), cd.nu)
    else:
        q = add_raw.shape[2]
        Q1, last = _rss(z, np.concatenate([A, _white(Li, M, add_raw)], axis=2))
        dof = N - kA - q
        nu = cd.nu_nested()
        phi = (Q1 + nu) / (dof + nu) if np.isfinite(nu) else 1.0
        stat = np.maximum(Q0 - Q1, 0.0) / q / phi
        if bounded:
            stat = np.where(last > 0, stat, 0.0)
        ref = (q, dof + nu)
    return stat, ref[0], ref[1]
