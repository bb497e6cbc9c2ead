"""The mapped fit's loop: joint fit, profile intervals, piles where the surrogate limits the strength,
verification of the extended model at the fit (calib.validate.mapped holds the model and the data)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
from scipy import optimize, stats

from calib.model.effects import get_effect
from calib.model.study import Study
from calib.sim.conditions import spec_for
from calib.stats.surrogate import minimise_in_box, space_filling
from calib.validate import mapped as MP
from calib.validate import signatures as S

ALPHA = 0.01  # verification p below this: the surrogate does not stand for the piles at the fit


def build(setup: MP.Setup, piles: MP.Piles, t, cubic: bool | None = None) -> MP.Joint | None:
    """The joint system over the piles inside the window around the mapped values at t (a cubic term
    where the piles' F test asks for one, or as `cubic` says); None where some (group, observable) has
    too few piles for its polynomial."""
    Z = setup.z_conditions(t)
    lo, hi = Z.min(axis=0), Z.max(axis=0)
    h = np.maximum(0.5 * (hi - lo), MP.MIN_WINDOW)
    sub, wants, sigma, dof = MP.pile_fit(piles, setup, (lo - h, hi + h))
    cubic = wants if cubic is None else cubic
    usable = np.isfinite(sigma) & (sigma > 0)  # an observable no pile gives is left out of the fit
    if not usable.any():
        return None
    sigma = np.where(usable, sigma, 1.0)
    P = MP.features(sub.z[:1] if len(sub.z) else np.zeros((1, len(setup.keys))), setup.mapped, cubic).shape[1]
    m, G = len(setup.observables), len(setup.group_specs)
    F = MP.features(sub.z, setup.mapped, cubic)
    rows, b = [], []
    for i, j in zip(*np.nonzero(np.isfinite(sub.Y) & usable[None, :])):
        a = np.zeros(G * m * P)
        k = (sub.g[i] * m + j) * P
        a[k : k + P] = F[i] / sigma[j]
        rows.append(a)
        b.append(sub.Y[i, j] / sigma[j])
    ok = np.isfinite(setup.ybar) & np.isfinite(np.diag(setup.S)) & usable[setup.obs]
    lo_g, hi_g = np.zeros((G, len(setup.keys))), np.zeros((G, len(setup.keys)))
    for g in range(G):
        zg = sub.z[sub.g == g]
        if len(np.unique(np.round(zg, 9), axis=0)) < P + 1:
            return None  # this group's response cannot be fitted yet
        lo_g[g], hi_g[g] = zg.min(axis=0), zg.max(axis=0)
    j = MP.Joint(setup, sub, sigma, dof, cubic, ok, MP.whitening(np.nan_to_num(setup.S), ok),
                 np.array(rows).reshape(-1, G * m * P), np.array(b), P, support=(lo_g, hi_g))  # fmt: skip
    return j


def fit(joint: MP.Joint, start, lows, highs) -> np.ndarray:
    """The least weighted RSS over the box, from `start` and a space-filling set of starts."""
    d = len(lows)
    starts = [np.clip(start, lows, highs)] + list(space_filling(lows, highs, 2 * d + 3, seed=1))
    best = min(starts, key=joint.rss)  # the best start, then a local search from it
    return minimise_in_box(joint.rss, lows, highs, [best]).x


def coef_cov(joint: MP.Joint, t) -> np.ndarray:
    _, _, A, _ = joint.solve(t)
    return np.linalg.pinv(A.T @ A)


def sd_ratio(joint: MP.Joint, t) -> float:
    """SD of the strength from the joint fit over its SD were the surrogate exact (Gauss-Newton, in
    unit-box coordinates): how much the surrogate's own error limits the strength."""
    st = joint.setup
    span = st.highs - st.lows
    _, beta, A, _ = joint.solve(t)
    keep = joint.ok
    Wm = joint.Wh

    def means(u):
        return Wm @ (joint.mean_design(st.lows + u * span)[keep] @ beta)

    u0 = (t - st.lows) / span
    h = 1e-5
    Jt = np.column_stack([(means(u0 + h * e) - means(u0 - h * e)) / (2 * h) for e in np.eye(len(t))])
    n_p = len(joint.bp)
    J = np.hstack([np.vstack([np.zeros((n_p, len(t))), Jt]), A])
    full = np.linalg.pinv(J.T @ J)[len(t) - 1, len(t) - 1]
    exact = np.linalg.pinv(Jt.T @ Jt)[-1, -1]
    # a strength the measured means cannot see at all (its map is the same at every condition): no pile helps
    return float(np.sqrt(full / exact)) if exact > 1e-12 * max(full, 1e-300) and exact > 0 else 1.0


def misfit(joint: MP.Joint, t) -> tuple[float, int]:
    """chi2 of the measured means about the fit (with the surrogate's prediction covariance) and dof."""
    st = joint.setup
    _, beta, _, _ = joint.solve(t)
    Am = joint.mean_design(t)[joint.ok]
    r = st.ybar[joint.ok] - Am @ beta
    V = st.S[np.ix_(joint.ok, joint.ok)] + Am @ coef_cov(joint, t) @ Am.T
    c2 = float(r @ np.linalg.pinv(V, hermitian=True) @ r)
    return c2, int(joint.ok.sum()) - len(t)


def profile(joint: MP.Joint, t_hat, lows, highs, level: float) -> tuple[np.ndarray, float]:
    """Profile intervals of every fitted parameter: where min over the others of the weighted RSS rises
    by phi t(nu)^2 above its least (nu: the pile SD's dof; phi: the means' significant misfit)."""
    # the penalty keeps the fit near its piles; an interval's end may need mapped values further out
    # (with the fit's own margin the intervals were cut: 83 % instead of 97 % coverage on the same sets;
    # 0.5 covers as 1.0 did there, with narrower intervals: bench/extend_power.md)
    joint = dataclasses.replace(joint, margin=MP.PROFILE_MARGIN)
    rss0 = joint.rss(t_hat)
    c2, dof = misfit(joint, t_hat)
    phi = max(1.0, c2 / dof) if dof > 0 and stats.chi2.sf(c2, dof) < MP.MISFIT_P else 1.0
    nu = max(joint.sigma_dof, 1)
    thr = phi * stats.t.ppf(0.5 + level / 2, nu) ** 2
    out = np.zeros((len(t_hat), 2))
    for i in range(len(t_hat)):

        def g(v, i=i):
            lo, hi = lows.copy(), highs.copy()
            lo[i] = hi[i] = v
            t0 = np.array(t_hat, float)
            t0[i] = v
            val = joint.rss(t0) if len(t_hat) == 1 else least(joint.rss, lo, hi, t0)[1]
            return val - rss0 - thr

        for side, end in ((0, lows[i]), (1, highs[i])):
            out[i, side] = _root_towards(g, float(t_hat[i]), float(end))
    return out, phi


def least(f, lows, highs, x0) -> tuple[np.ndarray, float]:
    """(argmin, min) of f over the box from x0: Brent's method where one coordinate is free (no BLAS:
    a threaded BLAS on a loaded machine made each L-BFGS-B step 5x slower), else L-BFGS-B."""
    free = np.flatnonzero(highs > lows)
    if len(free) != 1:
        r = minimise_in_box(f, lows, highs, [x0])
        return r.x, float(r.fun)
    i = int(free[0])
    x = np.array(x0, float)

    def g(v):
        x[i] = v
        return f(x)

    start = float(np.clip(x0[i], lows[i], highs[i]))
    f0 = g(start)
    r = optimize.minimize_scalar(g, bounds=(lows[i], highs[i]), method="bounded",
                                 options={"xatol": 1e-7 * (highs[i] - lows[i])})  # fmt: skip
    # bounded Brent is local and never evaluates a bound: a least at the start (a strength at its null
    # bound) it can miss for an interior dip, which made a profile interval a single point
    best, fbest = (r.x, float(r.fun)) if r.fun <= f0 else (start, f0)
    x[i] = best
    return x.copy(), fbest


def _root_towards(g, x0: float, end: float) -> float:
    """The first crossing of g (negative at x0) on the way from x0 to end; `end` when none."""
    if end == x0:
        return end
    prev = x0
    for f in (0.01, 0.03, 0.07, 0.15, 0.3, 0.5, 0.75, 1.0):
        x = x0 + f * (end - x0)
        if g(x) > 0:
            return optimize.brentq(g, prev, x, xtol=1e-6 * abs(end - x0)) if g(prev) < 0 else prev
        prev = x
    return end


def run_specs(pred: S.Predictor, specs: list) -> int:
    """Run specs through the predictor's run function; the new piles among them."""
    return sum(1 for r in pred.run_specs(specs) if not r.cached)


SPREAD = (-0.14, -0.05, 0.05, 0.14)  # offsets (scaled, inside MIN_WINDOW) of a first design: piles too few


def design(study: Study, pred: S.Predictor, setup: MP.Setup, meas, first: list, t, first_rep: int, R: int,
           spread: bool = False):  # fmt: skip
    """Base-model piles at every condition's mapped values at t (R each, seeds of their own); with
    `spread`, one pile at each SPREAD offset of the mapped parameters instead (a response to fit)."""
    vals, eff = setup.values_at(t)
    mod = get_effect(setup.effect)
    specs, k = [], first_rep
    for c, sp in enumerate(setup.cond_specs):
        mapped = mod.base_map(eff[setup.effect], dataclasses.replace(sp, values=vals))
        cond = MP.given_conditions(meas.rows[first[c]].conditions)
        for u in SPREAD if spread else [0.0] * R:
            at = {key: setup.shifted(key, v, u) for key, v in mapped.items()}
            specs.append(spec_for(study, cond, {**vals, **at}, setup.base_effects, replicate=k))
            k += 1
    return run_specs(pred, specs), k


def verify(pred: S.Predictor, joint: MP.Joint, t, first: list, reps) -> dict:
    """Piles of the extended model at t (these replicates) against the joint fit's prediction there
    (verification_test); the piles' count, failures and how many were new."""
    st = joint.setup
    vals, eff = st.values_at(t)
    n0 = pred.n_new_runs
    req = pred.request(vals, eff, tuple(reps))
    pred.run()
    piles = pred.values(req)[first]  # (conditions, observables, K)
    out = verification_test(joint, t, piles)
    out.update(
        piles=len(tuple(reps)), failed=int(np.sum(~np.isfinite(piles))), new_piles=pred.n_new_runs - n0
    )
    return out


def verification_test(joint: MP.Joint, t, piles: np.ndarray) -> dict:
    """Hotelling-type test of the verification piles' condition means (piles: conditions x observables x
    replicates) against the joint fit's prediction at t: r' V^-1 r / k on an F reference.

    V = the pile means' covariance + the prediction's (the fit's coefficient covariance, full).
    Replicate r has one seed at every condition, so pile means of one replicate correlate by a seed
    share the piles cannot tell: V takes the bound that holds for every share in [0, 1]. The pile SD
    and the prediction's pile part are estimated (sigma_dof): the F's denominator dof is the
    Satterthwaite share of that estimated part in V, nu / w^2 (w = tr(V^-1 V_est) / k)."""
    st = joint.setup
    mean = S.nanmean(piles, 2)
    _, beta, A, _ = joint.solve(t)
    Am = joint.mean_design(t)
    q = Am @ beta
    mo = mean[st.grp, st.obs]
    ok = np.isfinite(mo) & np.isfinite(q)
    if not ok.any():
        nan = float("nan")
        return {"chi2": nan, "df": 0, "dof_var": nan, "p": nan, "max_abs_z": nan}
    C = np.linalg.pinv(A.T @ A)
    Cp = C @ joint.Ap.T @ joint.Ap @ C  # the coefficient covariance's part from the piles (sigma-scaled)
    Vp = seed_bound_cov(piles, st.grp, st.obs, joint.sigma, pile_correlation(joint, beta))
    Vest = (Vp + Am @ Cp @ Am.T)[np.ix_(ok, ok)]
    V = (Vp + Am @ C @ Am.T)[np.ix_(ok, ok)]
    return band_test((mo - q)[ok], Vest, V - Vest, joint.sigma_dof)


def band_test(r, V_est, V_known, dof: int) -> dict:
    """r' V^-1 r / k against F(k, nu) for V = V_est + V_known, V_est estimated on `dof` dof (scaled by
    one variance estimate): nu = dof / w^2, w = tr(V^-1 V_est) / k its share of V (Satterthwaite)."""
    V = V_est + V_known
    w_, U = np.linalg.eigh(0.5 * (V + V.T))
    keep = w_ > 1e-10 * max(w_.max(), 1e-300)
    Vi = (U[:, keep] / w_[keep]) @ U[:, keep].T
    k = int(keep.sum())
    c2 = float(r @ Vi @ r)
    share = float(np.clip(np.trace(Vi @ V_est) / max(k, 1), 1e-9, 1.0))
    nu = max(dof, 1) / share**2
    return {
        "chi2": c2,
        "df": k,
        "dof_var": float(nu),
        "p": float(stats.f.sf(c2 / k, k, nu)) if k else float("nan"),
        "max_abs_z": float(np.max(np.abs(r) / np.sqrt(np.diag(V)))),
    }


def seed_bound_cov(piles: np.ndarray, grp, obs, sigma, R) -> np.ndarray:
    """Covariance of the outputs' pile means (output o: condition grp[o], observable obs[o]) that bounds
    every seed share rho in [0, 1]: with V0 (independent piles) and V1 (one seed per replicate, rho 1),
    V0 + (1 - 1/C) V1 dominates both (V1 <= C V0), hence every rho V1 + (1 - rho) V0."""
    fin = np.isfinite(piles[grp, obs])  # (outputs, K)
    n = np.maximum(fin.sum(axis=1), 1)
    m = fin.astype(float) @ fin.T.astype(float)  # replicates both outputs have
    same = grp[:, None] == grp[None, :]
    V1 = m / np.outer(n, n)
    V0 = np.where(same, V1, 0.0)
    nc = len(np.unique(grp))
    scale = np.outer(sigma[obs], sigma[obs]) * R[np.ix_(obs, obs)]
    return scale * (V0 + (1.0 - 1.0 / nc) * V1)


def pile_correlation(joint: MP.Joint, beta) -> np.ndarray:
    """Correlation between the observables of one pile: the piles' residuals about the surrogate (the
    identity where fewer than 4 piles give two observables)."""
    st, P = joint.setup, joint.P
    m = len(st.observables)
    if m == 1:
        return np.ones((1, 1))
    F = MP.features(joint.piles.z, st.mapped, joint.cubic)
    E = np.full(joint.piles.Y.shape, np.nan)
    for j in range(m):
        b = beta.reshape(-1, m, P)[joint.piles.g, j]  # (piles, P) the coefficients of each pile's group
        E[:, j] = joint.piles.Y[:, j] - np.sum(F * b, axis=1)
    R = np.eye(m)
    for a, b in itertools.combinations(range(m), 2):
        both = np.isfinite(E[:, a]) & np.isfinite(E[:, b])
        if both.sum() >= 4:
            R[a, b] = R[b, a] = float(np.corrcoef(E[both, a], E[both, b])[0, 1])
    w, U = np.linalg.eigh(R)  # pairwise estimates: clip to a correlation matrix
    R = (U * np.maximum(w, 1e-6)) @ U.T
    d = np.sqrt(np.diag(R))
    return R / np.outer(d, d)


def inflate_to_scatter(Smat, y, groups, obs, names) -> tuple[np.ndarray, list]:
    """The measured means' covariance, scaled per observable up to the rows' own pooled scatter where
    that exceeds the stated SDs (at least 4 dof): never narrower than either."""
    Smat = np.array(Smat, float)
    G = int(np.max(groups)) + 1
    scale, notes = np.ones(y.shape[1]), []
    for j in range(y.shape[1]):
        ss, dof, stated = 0.0, 0, []
        for g in range(G):
            v = y[groups == g, j]
            v = v[np.isfinite(v)]
            if len(v) > 1:
                ss += float(np.sum((v - v.mean()) ** 2))
                dof += len(v) - 1
            o = np.flatnonzero((np.arange(len(obs)) // y.shape[1] == g) & (obs == j))
            if len(v) and len(o):
                stated.append(Smat[o[0], o[0]] * len(v))
        if dof >= 4 and stated and ss / dof > np.mean(stated):
            scale[j] = ss / dof / np.mean(stated)
            notes.append(
                f"{names[j]}: the measured rows scatter {np.sqrt(scale[j]):.2f}x their stated SD; "
                "their own scatter is used"
            )
    f = np.sqrt(scale[obs])
    return Smat * np.outer(f, f), notes


def fit_mapped(study, meas, pred, setup: MP.Setup, first, start, replicates=2, verify_k=2, max_rounds=8,
               max_piles=60, level=0.90) -> dict:  # fmt: skip
    """Rounds of: collect every pile, joint fit, design piles at the mapped values while the surrogate
    limits the strength (SD ratio > SD_RATIO) or the fit needs values outside the piles; then verify."""
    rounds, k_design, spent, ver, joint, reasons = [], MP.DESIGN_REPLICATE, 0, None, None, []
    t = np.clip(np.asarray(start, float), setup.lows, setup.highs)
    for rnd in range(max_rounds):
        piles = MP.collect_piles(setup, study)
        joint = build(setup, piles, t)
        rec = {"round": rnd + 1, "points": len(piles.z), "box_low": setup.lows.tolist(),
               "box_high": setup.highs.tolist()}  # fmt: skip
        if joint is not None:
            t = fit(joint, t, setup.lows, setup.highs)
            joint = build(setup, piles, t) or joint  # the window around the fitted mapped values
            t = fit(joint, t, setup.lows, setup.highs)
            joint, t = _degree(setup, piles, joint, t)
            ratio = sd_ratio(joint, t)
            rec.update(
                theta=t.tolist(), sd_ratio=ratio, piles_in_window=len(joint.piles.z), cubic=joint.cubic
            )
            need = ratio > MP.SD_RATIO or _outside(joint, t)
        else:
            need = True
        budget = max_piles - spent >= len(setup.cond_specs) * (len(SPREAD) if joint is None else replicates)
        if need and budget and rnd + 1 < max_rounds:
            n_new, k_design = design(study, pred, setup, meas, first, t, k_design, replicates, joint is None)
            spent += n_new
            rec.update(action="piles at the mapped values" + ("" if joint else " (too few piles to fit)"),
                       piles=n_new)  # fmt: skip
            rounds.append(rec)
            continue
        if joint is None:
            reasons.append("too few piles of the base response to fit it")
            rec.update(action="stopped", piles=0)
            rounds.append(rec)
            break
        reps = range(verify_k) if ver is None else range(
            VERIFY_BASE + 10 * rnd, VERIFY_BASE + 10 * rnd + verify_k)  # fmt: skip
        ver = verify(pred, joint, t, first, reps) if verify_k > 0 else None
        spent += ver["new_piles"] if ver else 0
        rec.update(piles=ver["new_piles"] if ver else 0, verification_p=ver["p"] if ver else None)
        if ver is None or ver["p"] >= ALPHA:
            rec["action"] = "converged" if ver else "fitted (no verification piles)"
            rounds.append(rec)
            break
        rec["action"] = "verification outside its band: its piles join the surrogate"
        rounds.append(rec)
        if need and not budget:
            break
    return _result(setup, joint, t, rounds, ver, spent, level, reasons, need, budget)


VERIFY_BASE = MP.VERIFY_REPLICATE


def _degree(setup: MP.Setup, piles: MP.Piles, joint: MP.Joint, t):
    """(joint, t) with the cubic term kept only where it predicts each measured condition, left out of
    the fit, at least as well as the quadratic: the piles' F test sees curvature over the whole window,
    and a cubic fitted there can bend where one condition's mapped values lie (live piles: the slope
    halved, the leave-one-condition-out error doubled)."""
    if not joint.cubic:
        return joint, t
    quad = build(setup, piles, t, cubic=False)
    if quad is None:
        return joint, t
    tq = fit(quad, t, setup.lows, setup.highs)
    return (quad, tq) if loo_score(quad, tq) <= loo_score(joint, t) else (joint, t)


def loo_score(joint: MP.Joint, t) -> float:
    """Sum over the measured condition means of their squared leave-one-condition-out error in units of
    their SD (each condition's means predicted by the joint fit without them)."""
    st = joint.setup
    sd = np.sqrt(np.maximum(np.diag(st.S), 1e-300))
    total = 0.0
    for c, q in held_out(joint, t, st.lows, st.highs):
        sel = (st.grp == c) & joint.ok
        total += float(np.sum(((st.ybar[sel] - q[sel]) / sd[sel]) ** 2))
    return total


def held_out(joint: MP.Joint, t, lows, highs):
    """Per measured condition c: (c, the predicted means of every output) by the joint fit over the box
    with c's outputs left out, from t."""
    st = joint.setup
    t0 = np.clip(t, lows, highs)
    for c in range(len(st.cond_specs)):
        j2 = dataclasses.replace(joint, exclude=st.grp == c)
        tc = least(j2.rss, lows, highs, t0)[0]
        _, beta, _, _ = j2.solve(tc)
        yield c, joint.mean_design(tc) @ beta


def _outside(joint: MP.Joint, t) -> bool:
    """Whether a mapped value the fit needs lies beyond the piles of its group (no extrapolation)."""
    st = joint.setup
    Z = st.z_conditions(t)
    for c, g in enumerate(st.cond_group):
        zg = joint.piles.z[joint.piles.g == g]
        if not len(zg) or np.any(Z[c] < zg.min(axis=0) - 1e-9) or np.any(Z[c] > zg.max(axis=0) + 1e-9):
            return True
    return False


def _result(setup, joint, t, rounds, ver, spent, level, reasons, need, budget) -> dict:
    d = len(t)
    if joint is None:
        nan = np.full(d, np.nan)
        return {"theta": t, "sd": nan, "interval": np.column_stack([nan, nan]), "converged": False,
                "reasons": reasons, "rounds": rounds, "verification": ver, "piles_spent": spent,
                "piles_used": 0, "chi2": np.nan, "dof": 0, "overdispersion": np.nan, "joint": None,
                "at_bound": [False] * d, "at_low": [False] * d, "notes": []}  # fmt: skip
    iv, phi = profile(joint, t, setup.lows, setup.highs, level)
    q = stats.t.ppf(0.5 + level / 2, max(joint.sigma_dof, 1)) * np.sqrt(phi)
    sd = (iv[:, 1] - iv[:, 0]) / (2 * q)
    tol = 1e-3 * (setup.highs - setup.lows)
    at_low, at_high = t <= setup.lows + tol, t >= setup.highs - tol
    if ver is not None and not ver["p"] >= ALPHA:
        reasons.append(f"verification piles at the optimum outside their band (p = {ver['p']:.2g})")
    notes = []
    if need:
        notes.append(
            f"the surrogate's own error still widens the strength's interval ({sd_ratio(joint, t):.2f}x the "
            "SD of an exact base response) after " + ("the pile budget" if not budget else "the last round")
        )  # fmt: skip
    if ver is None:
        reasons.append("no verification piles (--verify 0)")
    c2, dof = misfit(joint, t)
    return {
        "theta": t, "sd": sd, "interval": iv, "converged": not reasons, "reasons": reasons,
        "rounds": rounds, "verification": ver, "piles_spent": spent, "piles_used": len(joint.piles.z),
        "piles_mapped": joint.piles.n_mapped, "chi2": c2, "dof": dof, "overdispersion": phi, "joint": joint,
        "at_bound": (at_low | at_high).tolist(), "at_low": at_low.tolist(), "cubic": joint.cubic,
        "pile_sd": joint.sigma.tolist(), "notes": notes,
    }  # fmt: skip


def loo(joint: MP.Joint, t, groups, y, fix_strength=None) -> dict:
    """Leave-one-condition-out RMSE per observable on the joint model (the strength fixed at
    `fix_strength`: the base model refitted the same way)."""
    st = joint.setup
    lows, highs = st.lows.copy(), st.highs.copy()
    if fix_strength is not None:
        lows[-1] = highs[-1] = fix_strength
    errs = {o: [] for o in st.observables}
    for c, q in held_out(joint, t, lows, highs):
        for jj, o in enumerate(st.observables):
            sel = (st.grp == c) & (st.obs == jj)
            e = y[groups == c, jj] - q[sel][0]
            errs[o].extend(e[np.isfinite(e)].tolist())
    return {o: float(np.sqrt(np.mean(np.square(e)))) if e else float("nan") for o, e in errs.items()}


def base_fit(joint: MP.Joint, t, null: float) -> np.ndarray:
    """The base model (strength at its null) refitted on the same joint model."""
    st = joint.setup
    lows, highs = st.lows.copy(), st.highs.copy()
    lows[-1] = highs[-1] = null
    return least(joint.rss, lows, highs, np.clip(t, lows, highs))[0]
