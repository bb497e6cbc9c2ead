"""Statistics of the diagnosis: which missing effect explains a calibrated model's misfit.

Everything here works on arrays, so it is tested on a cheap stand-in response model:
  r      weighted residuals (measured - predicted) / sigma, flattened over rows x observables
  J      base-parameter signatures / sigma (columns), linearised around the current calibration
  s      a candidate's signature / sigma
Nested candidate (strength >= null): likelihood ratio LR = chi2(base fit) - chi2(base + candidate fit)
with the candidate's coefficient constrained >= 0; under the null LR ~ 0.5 chi2_0 + 0.5 chi2_1 (Self &
Liang 1987), so p = 0.5 P(chi2_1 > LR) for LR > 0 and 1 for LR = 0. Two-sided strengths use chi2_1.
Holm's step-down correction over the candidates. Non-nested (alternative contact laws): BIC and a
leave-one-condition-out prediction error.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from calib.errors import UserError
from calib.measure import measurements as M
from calib.model.effects import CATALOGUE, get_effect
from calib.model.study import PARAM_KEYS
from calib.stats import gls as G
from calib.stats.metrics import rmse
from calib.stats.multiple import MAX_COS, cosine, holm
from calib.stats.multiple import cos_to_span as cosine_to_span
from calib.validate import compare as C
from calib.validate import signatures as S
from calib.validate import structural as ST
from calib.validate.results import DiagnosisResult, PlanResult
from calib.viz.plots_diag import diagnosis_plot


def lstsq(r: np.ndarray, J: np.ndarray | None, nonneg_last: bool = False) -> tuple[np.ndarray, float]:
    """Least squares r ~ J @ b; with nonneg_last the last coefficient is constrained >= 0."""
    if J is None or J.size == 0:
        return np.zeros(J.shape[1] if J is not None and J.ndim == 2 else 0), float(r @ r)
    b, *_ = np.linalg.lstsq(J, r, rcond=None)
    if nonneg_last and b[-1] < 0:
        if J.shape[1] > 1:
            b0, *_ = np.linalg.lstsq(J[:, :-1], r, rcond=None)
            b = np.append(b0, 0.0)
        else:
            b = np.zeros(1)
    res = r - J @ b
    return b, float(res @ res)


def lr_test(
    r: np.ndarray, J: np.ndarray | None, s: np.ndarray, bounded: bool = True, overdispersion: bool = True
) -> dict:
    """Likelihood-ratio test of one extra regressor s (strength >= 0 if bounded).

    With overdispersion, LR is divided by phi = max(1, chi2_with / (n - k)) and referred to F(1, n - k):
    the sigmas are estimates (few DEM replicates). Row-level: rows sharing a prediction are treated as
    independent here; run_diagnosis uses the condition-level diagnose_conditions instead.
    """
    Jb = J if J is not None else np.zeros((len(r), 0))
    _, chi0 = lstsq(r, Jb)
    b, chi1 = lstsq(r, np.column_stack([Jb, s]), nonneg_last=bounded)
    dof = len(r) - Jb.shape[1] - 1
    phi = max(1.0, chi1 / dof) if overdispersion and dof > 0 else 1.0
    lr = max(0.0, chi0 - chi1) / phi
    # phi estimated from the residuals: the reference is F(1, dof), not chi2_1
    sf = (
        (lambda x: float(stats.f.sf(x, 1, dof)))
        if overdispersion and dof > 0
        else (lambda x: float(stats.chi2.sf(x, 1)))
    )
    if bounded:
        p = 1.0 if lr <= 1e-12 else 0.5 * sf(lr)
    else:
        p = sf(lr)
    return {
        "lr": lr,
        "p_value": p,
        "strength": float(b[-1]),
        "base_shift": b[:-1],
        "chi2_base": chi0,
        "chi2_with": chi1,
        "dispersion": phi,
    }


def bic(chi2: float, k: int, n: int) -> float:
    """BIC with known sigmas: chi2 + k ln n (constants common to every model dropped)."""
    return float(chi2 + k * math.log(max(n, 1)))


def loo_rmse(
    y: np.ndarray, f: np.ndarray, X: np.ndarray | None, sigma: np.ndarray, groups, nonneg_last: bool = False
) -> float:
    """Leave-one-group-out RMSE (unweighted units) of the linearised model y ~ f + X b, fitted weighted."""
    groups = np.asarray(groups)
    err = []
    for g in np.unique(groups):
        te = groups == g
        tr = ~te
        if X is not None and X.size and tr.sum() < X.shape[1]:
            continue  # nothing left to fit on without this group: it has no out-of-group prediction
        if X is None or X.size == 0:
            pred = f[te]
        else:
            b, _ = lstsq((y[tr] - f[tr]) / sigma[tr], X[tr] / sigma[tr, None], nonneg_last)
            pred = f[te] + X[te] @ b
        err.extend((y[te] - pred).tolist())
    return rmse(err, skipna=False)


def _rmse_by(e, labels) -> dict:
    return {str(k): rmse(e[labels == k]) for k in np.unique(labels)}


def diagnose_arrays(
    y,
    f,
    sigma,
    J_base,
    candidates: dict,
    groups,
    alpha: float = 0.01,
    max_cos: float = MAX_COS,
    overdispersion: bool = True,
    labels=None,
) -> dict:
    """The whole diagnosis on flat arrays (unweighted signatures; weights applied here).

    candidates: name -> {"s": signature, "nested": bool, "bounded": bool, "shift": array or None}
    """
    y, f, sigma = (np.asarray(a, float) for a in (y, f, sigma))
    ok0 = np.isfinite(y) & np.isfinite(f) & np.isfinite(sigma) & (sigma > 0)
    if J_base is not None and J_base.size:
        ok0 &= np.all(np.isfinite(J_base), axis=1)
    J_all = J_base if J_base is not None and J_base.size else np.zeros((len(y), 0))
    lab_all = np.asarray(labels) if labels is not None else np.zeros(len(y), int)
    data = _Rows(y, f, sigma, np.asarray(groups), J_all, lab_all)
    y, f, sigma, g, J, lab, r, Jw = data.subset(ok0)
    n = len(y)
    k0 = J.shape[1]
    b0, chi0 = lstsq(r, Jw)
    base = {
        "n": n,
        "chi2": chi0,
        "bic": bic(chi0, k0, n),
        "rmse_now": rmse(y - f),
        "rmse_refit": rmse(y - f - J @ b0) if k0 else rmse(y - f),
        "loo_rmse": loo_rmse(y, f, J, sigma, g),
        "rmse_now_by_observable": _rmse_by(y - f, lab),
        "rmse_refit_by_observable": _rmse_by(y - f - (J @ b0 if k0 else 0), lab),
    }

    def usable(c):
        """The rows where the candidate's probe runs succeeded (the base is refitted on the same rows)."""
        ok = ok0 & np.isfinite(np.asarray(c["s"], float))
        if c.get("shift") is not None:
            ok &= np.isfinite(np.asarray(c["shift"], float))
        return ok

    rows_of = {name: usable(c) for name, c in candidates.items()}
    # nothing left to test a candidate on where its probes failed wherever there are data
    left_out = [name for name, ok in rows_of.items() if ok.sum() <= k0 + 1]
    names = [name for name in candidates if name not in left_out]
    rows = [
        _row_entry(data, name, candidates, names, rows_of[name], max_cos, overdispersion) for name in names
    ]
    _rank_rows(rows, alpha)
    _given_best(rows, candidates, ok0, data.y, data.f, data.sigma, J_all, alpha)
    return {"base": base, "effects": rows, "left_out": left_out, "mask": ok0}


@dataclass
class _Rows:
    """The flat arrays of a row-level diagnosis."""

    y: np.ndarray
    f: np.ndarray
    sigma: np.ndarray
    groups: np.ndarray
    J: np.ndarray
    labels: np.ndarray

    def subset(self, ok):
        """(y, f, sigma, groups, J, labels, weighted residual, weighted J) on the rows ok."""
        yy, ff, ss = self.y[ok], self.f[ok], self.sigma[ok]
        JJ = self.J[ok]
        w = 1.0 / ss
        return yy, ff, ss, self.groups[ok], JJ, self.labels[ok], (yy - ff) * w, JJ * w[:, None]


def _row_entry(data: _Rows, name, candidates, names, ok, max_cos, overdispersion) -> dict:
    """One candidate's row-level test on the rows where its probes succeeded (the base refitted on the
    same rows): LR test and Holm input when nested, BIC and leave-one-condition-out RMSE otherwise."""
    c = candidates[name]
    y, f, sigma, g, J, lab, r, Jw = data.subset(ok)
    w = 1.0 / sigma
    n = len(y)
    k0 = J.shape[1]
    b0, chi0 = lstsq(r, Jw)
    bic0 = bic(chi0, k0, n)
    loo0 = loo_rmse(y, f, J, sigma, g)
    s = np.asarray(c["s"], float)[ok]
    entry = {
        "name": name,
        "nested": bool(c["nested"]),
        "cos_base_span": cosine_to_span(s * w, Jw),
        "cos_other": {},
    }
    entry["n"] = n
    entry["rmse_base_same_rows"] = rmse(y - f - J @ b0) if k0 else rmse(y - f)
    entry["loo_rmse_base_same_rows"] = loo0
    for other in names:
        if other != name:
            so = np.asarray(candidates[other]["s"], float)[ok]
            m = np.isfinite(so)
            entry["cos_other"][other] = cosine(s[m] * w[m], so[m] * w[m]) if m.any() else float("nan")
    entry["distinguishable"] = bool(entry["cos_base_span"] < max_cos)
    X = np.column_stack([J, s])
    if c["nested"]:
        t = lr_test(r, Jw, s * w, bounded=c.get("bounded", True), overdispersion=overdispersion)
        entry["dispersion"] = t["dispersion"]
        bb, chi1 = lstsq(r, X * w[:, None], nonneg_last=c.get("bounded", True))
        entry.update(lr=t["lr"], p_value=t["p_value"], strength_change=t["strength"])
        pred = f + X @ bb
        loo_after = loo_rmse(y, f, X, sigma, g, nonneg_last=c.get("bounded", True))
    else:
        fa = f + np.asarray(c["shift"], float)[ok]
        bb, chi1 = lstsq((y - fa) * w, X * w[:, None])
        pred = fa + X @ bb
        entry.update(lr=float("nan"), p_value=float("nan"), strength_change=float(bb[-1]))
        loo_after = loo_rmse(y, fa, X, sigma, g)
    entry["rmse_after"] = rmse(y - pred)
    entry["rmse_after_by_observable"] = _rmse_by(y - pred, lab)
    entry["bic"] = bic(chi1, k0 + 1, n)
    entry["loo_rmse_after"] = loo_after
    entry["delta_bic"] = entry["bic"] - bic0
    return entry


def _rank_rows(rows: list, alpha: float) -> None:
    """Holm over the nested candidates, BIC and leave-one-out for the others; best first (in place)."""
    nested = [e for e in rows if e["nested"]]
    if nested:
        adj = holm([e["p_value"] for e in nested])
        for e, a in zip(nested, adj):
            e["p_holm"] = float(a)
            e["significant"] = bool(a < alpha and e["distinguishable"])
    for e in rows:
        if not e["nested"]:
            e["p_holm"] = float("nan")
            e["significant"] = bool(
                e["delta_bic"] < -6
                and e["loo_rmse_after"] < e["loo_rmse_base_same_rows"]
                and e["distinguishable"]
            )
    rows.sort(key=lambda e: (not e["significant"], e["p_holm"] if e["nested"] else 2.0, e["delta_bic"]))


def _given_best(rows, candidates, ok0, y, f, sigma, J, alpha):
    """Forward step: once the best effect is in, is any other still needed? (LR given the best, Holm.)

    Two candidates that each explain the same misfit are both significant alone; only one that adds
    to the best is evidence of a second missing effect.
    """
    if not rows or not rows[0]["significant"] or not rows[0]["nested"]:
        return
    best = rows[0]["name"]
    sb = np.asarray(candidates[best]["s"], float)
    others = [e for e in rows[1:] if e["nested"]]
    ps = []
    for e in others:
        se = np.asarray(candidates[e["name"]]["s"], float)
        ok = ok0 & np.isfinite(sb) & np.isfinite(se)
        w = 1.0 / sigma[ok]
        X = np.column_stack([J[ok], sb[ok]]) * w[:, None]
        t = lr_test((y[ok] - f[ok]) * w, X, se[ok] * w, bounded=candidates[e["name"]].get("bounded", True))
        ps.append(t["p_value"])
    for e, a in zip(others, holm(ps) if ps else []):
        e["given_best"] = best
        e["p_given_best"] = float(a)
        e["significant_given_best"] = bool(a < alpha and e["distinguishable"])


# ---- the fast stand-in response model (for tests and docs; NOT physics) ---------------------------


def standin_response(
    theta: float, temperature_c, platform_mm, strength: float = 0.0, kind: str = "sintering"
):
    """A cheap analytic 'repose angle' of a base parameter theta and conditions, with a hidden effect.

    base: 30 + 12 theta + 0.4 (platform - 7); sintering: + 25 strength (T + 10) theta-independent;
    offset (confounded with theta): + 8 strength everywhere. Stated as a stand-in, not a pile.
    """
    T = np.asarray(temperature_c, float)
    P = np.asarray(platform_mm, float)
    base = 30.0 + 12.0 * theta + 0.4 * (P - 7.0)
    if kind == "sintering":
        return base + 25.0 * strength * (T + 10.0)
    if kind == "offset":
        return base + 8.0 * strength
    raise ValueError(kind)


# ---- the diagnosis on a study and its measurements (real DEM runs) ---------------------------------

DEFAULT_FREE = ("X0",)


def candidate_effects(study, exclude=()) -> list[str]:
    have = set(S.study_effects(study)) | set(exclude)
    return [e for e in CATALOGUE if e not in have]


def run_diagnosis(
    study,
    meas,
    free=DEFAULT_FREE,
    replicates: int = 2,
    candidates=None,
    alpha: float = 0.01,
    probe_replicates: int = 2,
    jobs=None,
    progress=None,
    curvature: bool = False,
    bootstrap: int = 1000,
    probe_rel_se: float = 0.25,
    probe_budget: int | None = None,
    check_structural: bool = False,
    structural: bool = True,
    write: bool = False,
    **batch,
) -> DiagnosisResult:
    """Probe runs at the measured conditions, signatures, the tests; a DiagnosisResult.

    The statistics run on condition means (diagnose_conditions, calib.stats.gls). curvature: one more
    probe per free base parameter (a step down), so the base is refitted by Gauss-Newton on a per-condition
    quadratic before the tests; without it the refit is linear in the secant signatures.
    A candidate with a parameter map gets its structural signature (calib.validate.structural: no probe
    piles; check_structural also runs its probes and reports how they agree). Other candidates' probe
    pairs are added, `probe_replicates` at a time, until the signature's SE is at most probe_rel_se of its
    size or it has probe_budget replicates (default probe_replicates: no piles beyond the first pairs).
    structural False: every candidate by its probe pairs (the method before structural signatures).
    write: the result goes to `results/diagnose/<measurements stem>/` (diagnosis.json, diagnosis.png).
    """
    unknown = [k for k in free if k not in PARAM_KEYS]
    if unknown:
        raise UserError(f"free {','.join(unknown)}: unknown parameter (known: {', '.join(PARAM_KEYS)})")
    t0 = time.perf_counter()
    pred = S.Predictor(study, meas, jobs=jobs, progress=progress, **batch)
    cands = list(candidates) if candidates is not None else candidate_effects(study)
    free = [k for k in free]
    reqs, down, ev, psig, csig = _probe_runs(
        study,
        meas,
        pred,
        free,
        cands,
        replicates=replicates,
        probe_replicates=probe_replicates,
        probe_rel_se=probe_rel_se,
        probe_budget=probe_budget,
        curvature=curvature,
        check_structural=check_structural,
        structural=structural,
    )
    groups = C.condition_groups(meas)
    J_rows, J2_rows = _base_signature_rows(pred, reqs, psig, down, curvature, ev["y"].shape)
    cd, gi, first, varied = _condition_data(meas, pred, reqs, ev, groups, J_rows, J2_rows)
    pats = G.pattern_columns(
        {c: [meas.column_values(c)[i] for i in first] for c in varied},
        len(first),
        ev["y"].shape[1],
        pred.observables,
    )
    spec_groups = C.spec_groups(pred, reqs["base"])
    res = diagnose_conditions(
        cd,
        _condition_candidates(csig, first),
        alpha=alpha,
        patterns=pats,
        bootstrap=bootstrap,
        spec_groups=[spec_groups[i] for i in first],
    )
    hint = _row_hint(ev, psig, csig, groups, alpha)
    by_name = {c.name: c for c in csig}
    skipped = []
    for name in res["left_out"]:
        c = by_name[name]
        why = ("probe runs failed: " + c.failures[0]) if c.failures else "no measured row left to test it on"
        skipped.append({"name": name, "reason": why})
    base, effects = _effects_report(res, by_name, hint, pred.observables, ev, gi, first)
    out = _report(
        study, meas, pred, free, replicates, bootstrap, cd, ev, psig, res, base, effects, skipped, t0
    )
    if write:
        write_diagnosis(out, C.folder_for(study, meas, "diagnose"))
    return out


def write_diagnosis(res: DiagnosisResult, folder) -> DiagnosisResult:
    """diagnosis.json and the ranking plot (diagnosis.png) in `folder`."""
    Path(folder).mkdir(parents=True, exist_ok=True)
    res.plots = [str(diagnosis_plot(res, Path(folder) / "diagnosis.png"))]
    res.save_in(folder)
    return res


def _probe_runs(
    study,
    meas,
    pred,
    free,
    cands,
    *,
    replicates,
    probe_replicates,
    probe_rel_se,
    probe_budget,
    curvature,
    check_structural,
    structural,
):
    """The diagnosis's piles: base, parameter probes, candidates' probe pairs (adaptive) or structural
    signatures, a step down per parameter with curvature. Returns (requests, the steps down, the
    evaluation at the base, parameter signatures, candidate signatures)."""
    vals = study.values()
    base_eff = S.study_effects(study)
    structural = S.structural_candidates(study, pred, vals, base_eff, cands) if structural else []
    reqs = S.compute(
        study,
        pred,
        vals,
        base_eff,
        free,
        [c for c in cands if c not in structural or check_structural],
        K=replicates,
        probe_replicates=tuple(range(probe_replicates)),
    )
    stops = S.adaptive_probes(
        study, pred, reqs, vals, base_eff, probe_rel_se, probe_budget or probe_replicates, probe_replicates
    )
    down = []
    if curvature:
        reps = tuple(replicates + r for r in range(probe_replicates))
        for key, h, _req in reqs["params"]:
            down.append(pred.request({**vals, key: vals[key] - h}, base_eff, reps))
        pred.run()
    ev = C.evaluate(study, meas, pred, reqs["base"])
    psig, csig = S.signatures(study, pred, reqs)
    csig = _with_structural(study, pred, vals, base_eff, csig, structural, stops, replicates)
    return reqs, down, ev, psig, csig


def _base_signature_rows(pred, reqs, psig, down, curvature: bool, shape):
    """The base parameters' signatures per row (rows, m, k): secants, or with curvature central
    differences and second derivatives (J2)."""
    n_rows, n_obs = shape
    J_rows = np.stack([p.values for p in psig], axis=2) if psig else np.zeros((n_rows, n_obs, 0))
    J2_rows = None
    if curvature and psig:
        ref = S.nanmean(pred.values(reqs["ref"]), axis=2)
        Jc, J2 = [], []
        for p, req in zip(psig, down):
            up = p.values * p.step
            dn = S.nanmean(pred.values(req), axis=2) - ref
            Jc.append((up - dn) / (2 * p.step))
            J2.append((up + dn) / p.step**2)
        J_rows, J2_rows = np.stack(Jc, axis=2), np.stack(J2, axis=2)
    return J_rows, J2_rows


def _condition_data(meas, pred, reqs, ev, groups, J_rows, J2_rows):
    """Condition means and their covariance (gls.from_rows), labelled by the varied columns. Returns
    (CondData, each row's condition, each condition's first row, the varied columns)."""
    relative = [not o.endswith("_deg") for o in pred.observables]
    cd, gi = G.from_rows(
        ev["y"],
        ev["f"],
        groups,
        J_rows,
        dem_reps=pred.values(reqs["base"]),
        dem_extra=pred.values(reqs["ref"]),
        sd_rows=ev["sd"],
        J2_rows=J2_rows,
        relative=relative,
        names=pred.observables,
    )
    first = [int(np.flatnonzero(gi == c)[0]) for c in range(len(cd.labels))]
    varied = [c for c in meas.varied_columns()]
    cd.labels = [
        ", ".join(f"{c}={meas.column_values(c)[i]}" for c in varied) or meas.rows[i].experiment for i in first
    ]
    return cd, gi, first, varied


def _condition_candidates(csig, first) -> dict:
    """The candidates' signatures at the conditions, as diagnose_conditions takes them."""
    return {
        c.name: {
            "s": c.values[first],
            "nested": c.kind == "effect",
            "bounded": c.bounded,
            "shift": c.shift[first] if c.shift is not None else None,
            "s_reps": c.per_replicate[first] if c.per_replicate is not None else None,
            "reads": tuple(get_effect(c.name).CONDITIONS),
            "source": c.source,
            "unresolved_slope": [k for k, v in c.info.get("design_stop", {}).items() if v != "resolved"],
        }
        for c in csig
    }


def _row_hint(ev, psig, csig, groups, alpha) -> dict:
    """The row-level linearised strength of the earlier diagnosis: extend centres its design on it, and the
    recorded worlds hold exactly those design runs (kept as `strength_estimate` until extend re-records)."""
    n_rows, n_obs = ev["y"].shape
    flat = lambda a: np.asarray(a, float).reshape(-1)  # noqa: E731
    old = diagnose_arrays(
        flat(ev["y"]),
        flat(ev["f"]),
        flat(ev["sigma"]),
        np.column_stack([flat(p.values) for p in psig]) if psig else np.zeros((n_rows * n_obs, 0)),
        {
            c.name: {
                "s": flat(c.values),
                "nested": c.kind == "effect",
                "bounded": c.bounded,
                "shift": flat(c.shift) if c.shift is not None else None,
            }
            for c in csig
        },
        np.repeat(groups, n_obs),
        alpha,
    )
    return {e["name"]: e["strength_change"] for e in old["effects"]}


def _effects_report(res, by_name, hint, observables, ev, gi, first):
    """The base and the candidates as reported: strengths in the effect's own units (null added), RMSE per
    observable before and after, the signatures and what they cost."""
    y_rows, f_rows = ev["y"], ev["f"]

    def rmse_obs(change):
        e = y_rows - f_rows - np.asarray(change, float)[gi]
        return {o: rmse(e[:, j]) for j, o in enumerate(observables)}

    base = dict(res["base"])
    base["rmse_now_by_observable"] = {o: rmse(y_rows[:, j] - f_rows[:, j]) for j, o in enumerate(observables)}
    base["rmse_refit_by_observable"] = rmse_obs(base["fit_change"])
    base["n_rows"] = y_rows.shape[0]
    head = observables[0]
    effects = []
    for e in res["effects"]:
        c = by_name[e["name"]]
        mod = get_effect(e["name"])
        d = {k: v for k, v in e.items()}
        d["explanation"] = mod.EXPLANATION
        d["strength_param"] = mod.STRENGTH
        d["strength_unit"] = c.unit
        d["strength_null"] = c.base_value
        d["strength_gls"] = c.base_value + e["strength_change"]
        d["strength_ci90"] = [c.base_value + x for x in e["strength_ci"]]
        if "strength_eiv" in e:
            d["strength_eiv"] = c.base_value + e["strength_eiv"]
        d["strength_estimate"] = c.base_value + hint.get(e["name"], e["strength_change"])
        d["probe_step"] = c.step
        d["signature"] = {obs: c.values[:, j].tolist() for j, obs in enumerate(observables)}
        d["failures"] = c.failures
        d.update(_signature_fields(c, e, observables, first))
        _widen_for_scale(d, c.base_value)
        d["rmse_after_by_observable"] = rmse_obs(e["fit_change"]) if "fit_change" in e else {}
        d["rmse_after"] = d["rmse_after_by_observable"].get(head, float("nan"))
        d["rmse_after_observable"] = head
        effects.append(d)
    return base, effects


def _report(study, meas, pred, free, replicates, bootstrap, cd, ev, psig, res, base, effects, skipped, t0):
    """The diagnosis as a DiagnosisResult; t0: when it started (wall_s)."""
    obs = pred.observables
    resid = (ev["y"] - ev["f"]) / ev["sigma"]
    return DiagnosisResult.from_json(
        {
            "study": study.name,
            "measurements": str(meas.path),
            "n_rows": ev["y"].shape[0],
            "observables": obs,
            "free_parameters": free,
            "replicates": replicates,
            "method": {
                "unit": "condition means (GLS, covariance from replicate piles)",
                "refit": base["refit"],
                "p_values": f"parametric bootstrap, {bootstrap} draws" if bootstrap else "analytic F",
                "covariance": cd.cov_source,
                "nu": cd.nu,
            },
            "base": base,
            "conditions": cd.labels,
            "dem_sd": {o: float(ev["dem_sd"][j]) for j, o in enumerate(obs)},
            "parameter_signatures": {
                p.name: {o: p.values[:, j].tolist() for j, o in enumerate(obs)} for p in psig
            },
            "effects": effects,
            "skipped": skipped,
            "residual_patterns": res["patterns"],
            "patterns_unexplained": res["patterns_unexplained"],
            "unexplained": res["unexplained"],
            "gof_after": res["gof_after"],
            "gof_after_exact_signature": res["gof_after_exact_signature"],
            "best": res["best"],
            "cannot_decide": res["cannot_decide"],
            "notes": res["notes"] + [_piles_note(effects)],
            "would_decide": res["would_decide"],
            "piles_by_candidate": {e["name"]: e["piles"] for e in effects},
            "n_runs": pred.n_runs,
            "n_new_runs": pred.n_new_runs,
            "wall_s": time.perf_counter() - t0,
            "rows": [{"line": r.line, "experiment": r.experiment, **r.conditions} for r in meas.rows],
            "residual_z": resid.tolist(),
        }
    )


def _with_structural(study, pred, vals, base_eff, csig, structural, stops, K) -> list:
    """The candidates' signatures: structural ones in place of (or, checked, beside) their probes; the
    probe candidates with their stopping rule."""
    by = {c.name: c for c in csig}
    out = []
    for c in csig:
        c.info.update(stops.get(c.name, {}))
        if c.name not in structural:
            out.append(c)
    for name in structural:
        st = S.structural_signature(study, pred, vals, base_eff, name, K)
        probe = by.get(name)
        if probe is not None:  # the optional check: how the probe pairs agree with the structural signature
            a, b = st.values.reshape(-1), probe.values.reshape(-1)
            ok = np.isfinite(a) & np.isfinite(b)
            st.info["probe_check"] = {
                "cosine": cosine(a[ok], b[ok]) if ok.any() else float("nan"),
                "probe_over_structural": float(b[ok] @ a[ok] / (a[ok] @ a[ok]))
                if ok.any() and a[ok].any()
                else float("nan"),
                "probe_piles": probe.info.get("probe_piles", 0),
                "probe_signature": probe.values.tolist(),
            }
        out.append(st)
    return out


def _signature_fields(c, e: dict, observables, first) -> dict:
    """Where a candidate's signature came from and the piles it cost, for the report."""
    info = dict(c.info)
    d = {
        "signature_source": c.source,
        "piles": {
            "probe": int(info.get("probe_piles", 0)),
            "design": int(info.get("design_piles", 0)),
            "probe_replicates": int(info.get("probe_replicates", 0)),
        },
        "probe_stop": info.get("stop"),
        "probe_relative_se": info.get("relative_se"),
        "pair_correlation": info.get("pair_correlation"),
    }
    if c.se is not None:
        d["signature_se"] = {o: c.se[:, j].tolist() for j, o in enumerate(observables)}
        keep = ("response", "parameters", "probe_check", "design_rounds", "design_stop")
        d["structural"] = {k: v for k, v in info.items() if k in keep}
        d["structural"]["base_spec_groups"] = info.get("base_spec_groups")
        # the shape is exact within a base-spec group; the scale's SE widens the strength's SE
        rel = _scale_rel_se(c, first)
        if np.isfinite(rel) and np.isfinite(e.get("strength_se", np.nan)):
            est = e["strength_change"]
            d["strength_se_with_scale"] = float(np.hypot(e["strength_se"], est * rel))
        d["signature_scale_rel_se"] = rel
    return d


def _widen_for_scale(d: dict, null: float) -> None:
    """A structural signature's shape is exact but its scale (the response's gradient) is an estimate:
    the GLS interval, which takes the signature as exact, is widened to the SE with the scale's relative
    SE (delta method, the same t); the exact-signature interval is kept beside it."""
    sew, se, ci = d.get("strength_se_with_scale"), d.get("strength_se"), d.get("strength_ci90")
    if sew is None or not (np.isfinite(sew) and np.isfinite(se) and se > 0 and np.all(np.isfinite(ci))):
        return
    if not str(d.get("strength_interval", "")).startswith("GLS"):
        return
    mid, t = 0.5 * (ci[0] + ci[1]), 0.5 * (ci[1] - ci[0]) / se
    d["strength_ci90_signature_exact"] = list(ci)
    d["strength_ci90"] = [mid - t * sew, mid + t * sew]
    d["strength_ci"] = [x - null for x in d["strength_ci90"]]
    d["strength_interval"] = "GLS, widened by the structural signature's scale SE (delta method)"


def _scale_rel_se(c, first) -> float:
    """The structural signature's relative SE (its scale) on its first observable, largest over rows."""
    v, se = np.abs(c.values[first, 0]), c.se[first, 0]
    ok = np.isfinite(v) & np.isfinite(se) & (v > 0)
    return float(np.max(se[ok] / v[ok])) if ok.any() else float("nan")


def _piles_note(effects: list) -> str:
    parts = []
    for e in effects:
        p = e["piles"]
        if e["signature_source"] == "structural":
            parts.append(f"{e['name']} 0 (structural signature; {p['design']} design piles)")
        else:
            stop = {"se": "SE rule met", "budget": "budget spent", "failed": "probe piles failed"}.get(
                e.get("probe_stop"), "?"
            )
            parts.append(f"{e['name']} {p['probe']} ({p['probe_replicates']} pairs per spec, {stop})")
    return "probe piles per candidate: " + "; ".join(parts)


PLAN_OBSERVABLES = ("angle_deg", "height_mm", "mass_g", "bulk_density_kg_m3", "discharge_s")


def plan(
    study, meas, free=DEFAULT_FREE, candidates=None, jobs=None, progress=None, write: bool = False, **batch
) -> PlanResult:
    """Which conditions / observables separate the candidates: per row, signature contrast (no data needed).

    Without observation columns every observable the model gives is considered. Signatures are divided
    by each observable's default SD (the study's sd_deg for angles, 5 % of the value otherwise) so that
    degrees, millimetres and grams weigh alike; `cos_base_span_by_observable` says what each alone can tell.
    write: the result goes to `results/plan/<conditions stem>/plan.json` (for `snowcal report`).
    """
    pred = S.Predictor(
        study,
        meas,
        observables=meas.observables or list(PLAN_OBSERVABLES),
        jobs=jobs,
        progress=progress,
        **batch,
    )
    vals = study.values()
    cands = list(candidates) if candidates is not None else candidate_effects(study)
    # the same replicates as run_diagnosis, so a plan after a diagnosis (or before it) shares its runs
    reqs = S.compute(
        study, pred, vals, S.study_effects(study), list(free), cands, K=2, probe_replicates=(0, 1)
    )
    psig, csig = S.signatures(study, pred, reqs)
    n_rows, n_obs = len(meas.rows), len(pred.observables)
    base = S.nanmean(pred.values(reqs["base"]), axis=2)
    scale = np.array(
        [
            M.default_sd(
                o, float(np.nanmean(np.abs(base[:, j]))) if np.isfinite(base[:, j]).any() else 1.0, study
            )
            for j, o in enumerate(pred.observables)
        ]
    )
    w = np.tile(1.0 / scale, n_rows)
    J = np.column_stack([p.values.reshape(-1) * w for p in psig]) if psig else np.zeros((n_rows * n_obs, 0))
    obs_of = np.tile(np.arange(n_obs), n_rows)
    out = []
    for c in csig:
        s = c.values.reshape(-1) * c.step * w  # change at the probe strength, in SDs
        m = np.isfinite(s) & np.all(np.isfinite(J), axis=1)
        if not m.any():
            out.append({"name": c.name, "note": "probe runs failed"})
            continue
        b, *_ = np.linalg.lstsq(J[m], s[m], rcond=None) if J.shape[1] else (np.zeros(0),)
        resid = np.full_like(s, np.nan)
        resid[m] = s[m] - (J[m] @ b if J.shape[1] else 0)
        R = resid.reshape(n_rows, n_obs)
        k = np.nanargmax(np.abs(R).reshape(-1))
        i, j = divmod(int(k), n_obs)
        by_obs = {}
        for jj, o in enumerate(pred.observables):
            mj = m & (obs_of == jj)
            by_obs[o] = cosine_to_span(s[mj], J[mj]) if mj.sum() > J.shape[1] else None
        out.append(
            {
                "name": c.name,
                "cos_base_span": cosine_to_span(s[m], J[m]),
                "cos_base_span_by_observable": by_obs,
                "unexplained_change_sd": {o: R[:, jj].tolist() for jj, o in enumerate(pred.observables)},
                "best_row": meas.rows[i].line,
                "best_experiment": meas.rows[i].experiment,
                "best_observable": pred.observables[j],
                "best_change_sd": float(R[i, j]),
            }
        )
    pairs = []
    for a in range(len(csig)):
        for b2 in range(a + 1, len(csig)):
            sa, sb = csig[a].values.reshape(-1) * w, csig[b2].values.reshape(-1) * w
            m = np.isfinite(sa) & np.isfinite(sb)
            pairs.append(
                {"a": csig[a].name, "b": csig[b2].name, "cosine": cosine(sa[m], sb[m]) if m.any() else None}
            )
    res = PlanResult(
        candidates=out,
        pairs=pairs,
        observables=list(pred.observables),
        n_runs=pred.n_runs,
        n_new_runs=pred.n_new_runs,
    )
    if write:
        res.save_in(C.folder_for(study, meas, "plan"))
    return res


# ---- the condition-level diagnosis (GLS; calib.stats.gls) ------------------------------------------


@dataclass
class _Fit:
    """The base refit of a condition-level diagnosis and what every test on it shares: the whitened
    system, the raw signatures and the bootstrap's draws and seed."""

    cd: object
    d_new: np.ndarray
    J_new: np.ndarray
    w: object
    raw: dict
    alpha: float
    level: float
    bootstrap: int
    seed: int

    @property
    def X(self) -> np.ndarray:
        return self.w.X

    @property
    def k(self) -> int:
        return self.w.X.shape[1]

    @property
    def N(self) -> int:
        return self.w.N

    def boot(self, A_raw, add_raw, observed, bounded=False):
        """The bootstrap p value of a nested test (None without a bootstrap: the analytic one stays)."""
        if not self.bootstrap:
            return None
        return G.bootstrap_p(self.cd, A_raw, add_raw, observed, bounded, B=self.bootstrap, seed=self.seed)

    def boot_gof(self, g: dict, A_raw) -> dict:
        """A goodness of fit with its bootstrap p value (the analytic one kept beside it)."""
        if self.bootstrap and not g["undecidable"]:
            g["p_analytic"] = g["p_value"]
            g["p_value"] = self.boot(A_raw, None, g["F"])
        return g


def diagnose_conditions(
    cd,
    candidates: dict,
    alpha: float = 0.01,
    max_cos: float = MAX_COS,
    patterns: dict | None = None,
    level: float = 0.90,
    bootstrap: int = 1000,
    seed: int = 0,
    spec_groups=None,
) -> dict:
    """The diagnosis on condition means (CondData): base refit, goodness of fit, candidates, patterns.

    candidates: name -> {"s": (C, m) signature, "nested": bool, "bounded": bool, "shift": (C, m) or None}.
    patterns: (column, observable, kind) -> (C, m, q) regressors (gls.pattern_columns).
    bootstrap: p values from that many parametric-bootstrap draws of the covariance estimation
    (gls.bootstrap_p); 0: the analytic F references.
    Returns base (refit, gof), effects (best first), gof_after (with the best significant candidate),
    unexplained (where the model still fails and no catalogued effect explains it), cannot_decide,
    would_decide (a significant pattern in a column a candidate reads ("reads") that its test cannot
    confirm: the piles that would give 80 % power; spec_groups: each condition's base spec, for the
    model piles).
    """
    b_base, d_new, J_new = G.gauss_newton(cd)
    raw = {name: np.asarray(c["s"], float)[:, :, None] for name, c in candidates.items()}
    fit = _Fit(cd, d_new, J_new, G.Whitened(cd, d_new, J_new), raw, alpha, level, bootstrap, seed)
    gof0 = fit.boot_gof(G.gof(fit.w, fit.X, alpha), J_new)
    cannot = [gof0["undecidable"]] if gof0["undecidable"] else []
    base = _base_summary(fit, gof0, b_base)
    cols = {name: fit.w.col(np.asarray(c["s"], float)) for name, c in candidates.items()}
    rows, left_out, sig_noise = _candidate_rows(fit, candidates, cols, base["bic"], max_cos, cannot)
    best = _rank(rows, alpha, max_cos, cannot)
    X_after, A_after, gof1, gof1_exact = _fit_after_best(fit, rows, best, candidates, cols, sig_noise, gof0)
    pats = _pattern_tests(fit, patterns, X_after, A_after, best)
    decide = would_decide(cd, J_new, candidates, rows, pats, alpha, spec_groups)
    cannot.extend(x["sentence"] for x in decide)
    unexplained = _verdicts(
        rows, best, gof1, pats, decide, alpha, stated=cd.cov_source.startswith("stated SDs")
    )
    # a significant pattern no significant candidate covers, whether or not the overall fit test fails
    # (a pattern is a sharper test than the overall one): shown on its own, not only inside unexplained
    pat_unexp = [{k: p[k] for k in PATTERN_KEYS} for p in pats if p["significant"] and not p["covered"]]
    return {
        "base": base,
        "effects": rows,
        "left_out": left_out,
        "patterns_unexplained": pat_unexp,
        "gof_after": _gof_public(gof1),
        "gof_after_exact_signature": _gof_public(gof1_exact),
        "unexplained": unexplained,
        "patterns": pats,
        "cannot_decide": list(dict.fromkeys(cannot)),
        "notes": list(cd.notes),
        "best": best["name"] if best else None,
        "would_decide": decide,
    }


def _base_summary(fit: _Fit, gof0: dict, b_base) -> dict:
    """The base refit and its goodness of fit, as reported."""
    cd, k, N = fit.cd, fit.k, fit.N
    base_change = (
        cd.d
        - fit.d_new
        + (
            np.einsum("cmk,k->cm", np.nan_to_num(fit.J_new), gof0["coef"])
            if k and gof0.get("coef") is not None
            else 0.0
        )
    )
    return {
        "n_conditions": len(cd.labels),
        "n": N,
        "k": k,
        "nu": cd.nu,
        "chi2": gof0["Q"],
        "bic": bic(gof0["Q"], k, N),
        "gof": _gof_public(gof0),
        "base_shift": b_base.tolist(),
        "refit": "Gauss-Newton on the per-condition quadratic"
        if cd.J2 is not None
        else "linear (one GLS step)",
        "covariance": cd.cov_source,
        "fit_change": np.asarray(base_change).tolist(),
    }


def _candidate_rows(fit: _Fit, candidates: dict, cols: dict, base_bic: float, max_cos: float, cannot: list):
    """Each candidate's test on the refitted base (nested: the GLS F test and its strength interval;
    not nested: BIC), and why it cannot be decided (appended to cannot). Returns (rows, left out,
    name -> the signature's noise (gls.signature_parts) where its probe replicates give one)."""
    rows, left_out, sig_noise = [], [], {}
    N = fit.N
    for name, c in candidates.items():
        s = cols[name]
        if s.size != N or not np.isfinite(s).any():
            left_out.append(name)
            continue
        e = {
            "name": name,
            "nested": bool(c["nested"]),
            "cos_base_span": cosine_to_span(s, fit.X),
            "cos_other": {o: cosine(s, cols[o]) for o in candidates if o != name and cols[o].size == N},
        }
        e["distinguishable"] = bool(np.isfinite(e["cos_base_span"]) and e["cos_base_span"] < max_cos)
        if c["nested"]:
            chi1, sig = _nested_candidate(fit, name, c, s, e)
            if sig is not None:
                sig_noise[name] = sig
        else:
            chi1 = _shifted_candidate(fit, c, s, e)
        if e["undecidable"] and np.nanmax(np.abs(s)) < 1e-9 * (1 + np.nanmax(np.abs(fit.w.z))):
            e["undecidable"] = (
                "no signature at these conditions (nothing it reads varies, or it changes nothing)"
            )
        e["chi2_with"] = chi1
        e["bic"] = bic(chi1, fit.k + 1, N)
        e["delta_bic"] = e["bic"] - base_bic
        if e["undecidable"]:
            cannot.append(f"{name}: {e['undecidable']}")
        elif not e["distinguishable"]:
            cannot.append(
                f"{name}: its signature lies within the base parameters' span "
                f"(cos {e['cos_base_span']:.2f}); the data cannot tell it from a refit of the base"
            )
        rows.append(e)
    return rows, left_out, sig_noise


def _nested_candidate(fit: _Fit, name: str, c: dict, s: np.ndarray, e: dict):
    """A nested candidate's F test, strength and interval (into e). Returns (chi2 with it, its
    signature noise or None)."""
    cd, k = fit.cd, fit.k
    t = G.nested_test(fit.w, fit.X, s, bounded=c.get("bounded", True), level=fit.level)
    if fit.bootstrap and not t["undecidable"]:
        bd = c.get("bounded", True)
        t["p_analytic"] = t["p_value"]
        t["p_value"] = fit.boot(
            fit.J_new, fit.raw[name], t["F"] if not bd or t["estimate"][0] > 0 else 0.0, bd
        )
    e.update(
        p_value=t["p_value"],
        F=t.get("F"),
        lr=t.get("F"),
        dof=t["dof"],
        nu=t["nu"],
        strength_change=float(t["estimate"][0]),
        strength_se=float(t["se"][0]),
        strength_ci=[float(x) for x in t["ci"][0]] if t.get("ci") is not None else [np.nan, np.nan],
        dispersion=t.get("phi", np.nan),
        undecidable=t["undecidable"],
    )
    e["strength_ci_gls"] = list(e["strength_ci"])  # the signature taken as exact
    sig = None if t["undecidable"] else _signature_noise(cd, c)
    crit = (
        G.bootstrap_quantile(cd, fit.J_new, fit.raw[name], fit.level, B=fit.bootstrap, seed=fit.seed)
        if fit.bootstrap and sig is not None
        else None
    )
    e.update(_eiv_interval(cd, fit.d_new, fit.J_new, c, t, fit.level, sig, crit))
    chi1 = t.get("Q1", np.nan)
    if t.get("coef") is not None:
        cf = t["coef"]
        sraw = np.nan_to_num(np.asarray(c["s"], float))
        e["fit_change"] = (
            cd.d - fit.d_new + np.einsum("cmk,k->cm", np.nan_to_num(fit.J_new), cf[:k]) + sraw * cf[k]
        ).tolist()
    return chi1, sig


def _shifted_candidate(fit: _Fit, c: dict, s: np.ndarray, e: dict) -> float:
    """A candidate that is not nested (another law: a shift and a signature): its least-squares strength
    (into e; no p value, BIC decides). Returns chi2 with it."""
    w, N = fit.w, fit.N
    sh = w.col(np.asarray(c["shift"], float)) if c.get("shift") is not None else np.zeros(N)
    ok = np.isfinite(sh) & np.isfinite(s)
    A = np.column_stack([fit.X, s])[ok]
    bb, *_ = np.linalg.lstsq(A, (w.z - sh)[ok], rcond=None)
    chi1 = float(np.sum(((w.z - sh)[ok] - A @ bb) ** 2))
    e.update(
        p_value=float("nan"),
        F=float("nan"),
        lr=float("nan"),
        strength_change=float(bb[-1]),
        strength_se=float("nan"),
        strength_ci=[np.nan, np.nan],
        undecidable=None,
    )
    return chi1


def _rank(rows: list, alpha: float, max_cos: float, cannot: list):
    """Holm over the nested candidates, BIC for the others, best first; pairs that cannot be told apart
    (appended to cannot). Returns the best significant nested candidate or None."""
    nested = [e for e in rows if e["nested"]]
    adj = holm([e["p_value"] for e in nested]) if nested else []
    for e, a in zip(nested, adj):
        e["p_holm"] = float(a)
        e["significant"] = bool(np.isfinite(a) and a < alpha and e["distinguishable"])
    for e in rows:
        if not e["nested"]:
            e["p_holm"] = float("nan")
            e["significant"] = bool(e["delta_bic"] < -6 and e["distinguishable"])
    rows.sort(
        key=lambda e: (not e["significant"], e["p_holm"] if np.isfinite(e["p_holm"]) else 2.0, e["delta_bic"])
    )
    for e in rows:
        for o, cv in e["cos_other"].items():
            if np.isfinite(cv) and cv >= max_cos and e["name"] < o:
                cannot.append(
                    f"{e['name']} and {o} have nearly the same signature (cos {cv:.2f}): "
                    "these data cannot tell them apart"
                )
    return rows[0] if rows and rows[0]["significant"] and rows[0]["nested"] else None


def _fit_after_best(fit: _Fit, rows, best, candidates, cols, sig_noise, gof0):
    """The fit with the best candidate in (errors in variables where its signature's noise is known) and
    whether any other is still needed given it. Returns (X after, raw A after, gof after, gof after with
    the signature taken as exact)."""
    X_after = np.column_stack([fit.X, cols[best["name"]]]) if best else fit.X
    A_after = np.concatenate([fit.J_new, fit.raw[best["name"]]], axis=2) if best else fit.J_new
    gof1 = fit.boot_gof(G.gof(fit.w, X_after, fit.alpha), A_after) if best else gof0
    gof1_exact = gof1  # the signature taken as an exact column (beside the errors-in-variables fit)
    if not best:
        return X_after, A_after, gof1, gof1_exact
    sig = sig_noise.get(best["name"])
    if sig is not None and np.isfinite(best.get("strength_eiv", np.nan)):
        a_fit = best["strength_eiv"]
        if candidates[best["name"]].get("bounded", True):
            a_fit = max(a_fit, 0.0)
        ge = G.eiv_gof(
            fit.cd,
            fit.d_new,
            fit.J_new,
            np.asarray(candidates[best["name"]]["s"], float),
            sig,
            a_fit,
            fit.alpha,
            fit.bootstrap,
            fit.seed,
        )
        if not ge["undecidable"]:
            gof1 = ge
    a_fit = gof1.get("strength", np.nan) if sig is not None else np.nan
    _given_best_conditions(
        fit.cd,
        fit.w,
        fit.d_new,
        fit.J_new,
        rows,
        candidates,
        fit.raw,
        best,
        sig,
        a_fit,
        fit.alpha,
        fit.bootstrap,
        fit.seed,
    )
    best["gof_after"] = _gof_public(gof1)
    best["gof_after_exact_signature"] = _gof_public(gof1_exact)
    return X_after, A_after, gof1, gof1_exact


PATTERN_KEYS = ("column", "observable", "kind", "p_adjusted", "p_holm", "p_after_best", "estimate")


def _pattern_tests(fit: _Fit, patterns, X_after, A_after, best) -> list:
    """Residual patterns (a column's effect on an observable) before and after the best candidate; the
    family adjusted by Westfall-Young over the bootstrap's shared draws (Holm without a bootstrap, or with
    stated SDs), Holm's p kept beside it. A pattern is covered when the best candidate takes it below the
    level."""
    pats, raws = [], []
    dropped = set((getattr(fit.cd, "parts", None) or {}).get("dropped", []))
    for (col, obs, kind), R in (patterns or {}).items():
        if dropped and all(
            int(j) in dropped for j in np.flatnonzero(np.any(np.asarray(R) != 0, axis=(0, 2)))
        ):
            continue  # a pattern on a redundant observable only: its parts carry it
        A = G.whiten_cols(fit.w, R)
        t0 = G.nested_test(fit.w, fit.X, A)
        t1 = G.nested_test(fit.w, X_after, A) if best else t0
        if fit.bootstrap and not t0["undecidable"]:
            t0 = {**t0, "p_value": fit.boot(fit.J_new, R, t0["F"])}
            t1 = {**t1, "p_value": fit.boot(A_after, R, t1["F"])} if best and not t1["undecidable"] else t0
        pats.append(
            {
                "column": col,
                "observable": obs,
                "kind": kind,
                "q": t0["q"],
                "p_value": t0["p_value"],
                "p_after_best": t1["p_value"],
                "undecidable": t0["undecidable"],
                "estimate": float(t0["estimate"][0]) if kind == "numeric" else float("nan"),
                "F": float(t0["F"]),
            }
        )
        raws.append(R)
    ps = [p["p_value"] for p in pats]
    hp_all = holm(ps)
    padj, how = hp_all, "holm"
    if pats and fit.bootstrap:
        obs = [p["F"] if not p["undecidable"] else np.nan for p in pats]
        padj, how = G.bootstrap_family_p(fit.cd, fit.J_new, raws, obs, ps, B=fit.bootstrap, seed=fit.seed)
    for p, a, hp in zip(pats, padj, hp_all):
        p["p_holm"] = float(hp)
        p["p_adjusted"] = float(a)
        p["adjustment"] = how
        p["significant"] = bool(np.isfinite(a) and a < fit.alpha)
        pa = p["p_after_best"]
        p["covered"] = bool(
            p["significant"] and best is not None and np.isfinite(pa) and pa * len(pats) >= fit.alpha
        )
    return pats


def _verdicts(rows, best, gof1: dict, pats: list, decide: list, alpha: float, stated: bool = False) -> list:
    """Each candidate's verdict (into rows); where the model still fails and nothing explains it.

    stated: the measurement scatter is the stated SDs (no replicate piles to check them): a failing fit
    is then a misfit or SDs stated too small, and one pile per condition cannot tell which."""
    fails = bool(np.isfinite(gof1["p_value"]) and gof1["p_value"] < alpha)
    where = [c["condition"] for c in gof1["conditions"] if c["fails"]]
    if fails and not where:  # no single condition fails alone: name the largest shares of the misfit
        share = sorted(gof1["conditions"], key=lambda c: -c["chi2"] / max(c["dof"], 1e-9))
        where = [c["condition"] for c in share[:2]]
    for e in rows:
        e["verdict"] = (
            "not significant"
            if not e["significant"]
            else "explains the misfit"
            if e is best and not fails
            else "significant, but misfit remains"
            if e is best
            else "significant alone"
        )
    if not fails:
        return []
    readers = sorted({x["effect"] for x in decide})
    what = (
        "the model still fails here and no catalogued effect explains it"
        if not readers
        else f"the model still fails here; {', '.join(readers)} read(s) the column of its pattern "
        "but cannot be confirmed with these piles (would_decide says what would)"
    )
    if stated:
        what += (
            f" - or the stated SDs are too small: the misfit is F = {gof1['F']:.3g} times the scatter they "
            "and the model's piles allow, and without replicate measured piles the two cannot be told apart"
        )
    return [
        {
            "what": what,
            "after": best["name"] if best else "base refit",
            "p_value": gof1["p_value"],
            "F": gof1["F"],
            "dof": gof1["dof"],
            "nu": gof1["nu"],
            "conditions": where,
            "patterns": [
                f"{p['observable']} vs {p['column']}" for p in pats if p["significant"] and not p["covered"]
            ],
        }
    ]


POWER = 0.80


def strength_se(cd, J_new, s_raw, add_measured: float = 0, add_model: float = 0) -> float:
    """The GLS SE (dispersion 1) of a candidate's coefficient beside the base columns, with add_measured
    more measured piles at every condition and add_model more model piles per prediction."""
    parts = dict(cd.parts)
    parts["n"] = parts["n"] + add_measured
    parts["K"] = parts["K"] + add_model
    X = np.concatenate([np.nan_to_num(J_new), np.asarray(s_raw, float)[:, :, None]], axis=2)
    o = np.isfinite(cd.d) & np.all(np.isfinite(X), axis=2)
    c, j = np.nonzero(o)
    Vf = G.block_cov(G.compose_V(parts), c, j) + G.cross_cov(parts, c, j)
    info = X[o].T @ np.linalg.solve(Vf, X[o]) if o.any() else np.zeros((X.shape[2], X.shape[2]))
    try:
        return float(np.sqrt(np.linalg.inv(info)[-1, -1]))
    except np.linalg.LinAlgError:
        return float("nan")


def piles_for_power(cd, J_new, s_raw, estimate, se_now, z_need, which: str, limit: int = 500):
    """The fewest more piles (measured per condition, or model per prediction) at which the estimate
    over its SE reaches z_need; None when even `limit` more do not (the other source of noise dominates)."""
    base = strength_se(cd, J_new, s_raw)
    if not (np.isfinite(base) and base > 0 and np.isfinite(se_now)):
        return None
    for add in (*range(1, 20), *range(20, limit + 1, 5)):
        kw = {"add_measured": add} if which == "measured" else {"add_model": add}
        se = se_now * strength_se(cd, J_new, s_raw, **kw) / base
        if abs(estimate) / se >= z_need:
            return add
    return None


def would_decide(cd, J_new, candidates: dict, rows: list, pats: list, alpha: float, spec_groups=None) -> list:
    """For every significant residual pattern and every candidate that reads its column but is not
    significant: the piles that would give POWER to confirm it at its present estimate (normal
    approximation, Holm's first step over the nested candidates)."""
    if getattr(cd, "parts", None) is None:
        return []
    n_tests = max(1, sum(1 for e in rows if e["nested"]))
    C = len(cd.labels)
    n_specs = len(set(spec_groups)) if spec_groups is not None else C
    out = []
    for p in pats:
        if not p.get("significant"):
            continue
        for e in rows:
            c = candidates.get(e["name"], {})
            if e["significant"] or not e["nested"] or p["column"] not in c.get("reads", ()):
                continue
            if e.get("undecidable") or not e["distinguishable"] or any(x["effect"] == e["name"] for x in out):
                continue
            bounded = c.get("bounded", True)
            est, se = float(e["strength_change"]), float(e["strength_se"])  # se includes the dispersion
            a = alpha / n_tests / (1 if bounded else 2)
            z_need = float(stats.norm.isf(a) + stats.norm.ppf(POWER))
            x = {
                "effect": e["name"],
                "column": p["column"],
                "observable": p["observable"],
                "pattern_p_adjusted": p["p_adjusted"],
                "effect_p_holm": e["p_holm"],
                "estimate": est,
                "se": se,
                "power_target": POWER,
                "conditions": list(cd.labels),
                "measured_piles_per_condition": None,
                "model_piles_per_prediction": None,
            }
            head = (
                f"{p['observable']} varies with {p['column']} (adjusted p {p['p_adjusted']:.2g}) and "
                f"{e['name']} reads {p['column']}, but its test cannot confirm it (p_holm {e['p_holm']:.2g}, "
                f"strength change {est:.3g} +- {se:.2g})"
            )
            if c.get("unresolved_slope"):
                names = ", ".join(c["unresolved_slope"])
                x["sentence"] = head + (
                    f": its signature's scale, the piles' response to {names}, is not resolved (SE over "
                    f"{ST.RESOLVED_REL_SE:g} of its size after the design piles), so even its sign is "
                    f"uncertain; calibration piles spread wider over {names} would decide"
                )
                out.append(x)
                continue
            if bounded and est <= 0:
                x["sentence"] = (
                    head + ": its estimate lies at or below its null, so more piles would not confirm it"
                )
                out.append(x)
                continue
            s_raw = np.asarray(c["s"], float)
            dn = piles_for_power(cd, J_new, s_raw, est, se, z_need, "measured")
            dk = piles_for_power(cd, J_new, s_raw, est, se, z_need, "model")
            x["measured_piles_per_condition"], x["model_piles_per_prediction"] = dn, dk
            x["measured_piles_total"] = dn * C if dn else None
            x["model_piles_total"] = dk * n_specs if dk else None
            parts = []
            if dn:
                parts.append(f"{dn} more measured piles at each of the {C} conditions ({dn * C} in all)")
            if dk:
                parts.append(
                    f"{dk} more model piles per prediction ({dk * n_specs} piles over {n_specs} specs)"
                )
            x["sentence"] = head + (
                f": {POWER:.0%} power at alpha {alpha:g} needs "
                + " or ".join(parts)
                + ", if the strength is as estimated now"
                if parts
                else ": no number of piles up to 500 more gives it 80 % power at the present estimate"
            )
            out.append(x)
    return out


def _given_best_conditions(cd, w, d_new, J_new, rows, candidates, raw, best, sig, a, alpha, B, seed):
    """Is any other candidate still needed once the best is in? Nested tests beyond [J, s_best], Holm.

    The best's signature is itself a noisy estimate (its probe replicates, sig): with it in at strength
    a, the residual's covariance is W = V + a^2 S_s (gls.noisy_cd), so the tests are whitened with W and
    the bootstrap redraws S_s too; without a noise estimate the signature is taken as exact.
    """
    s_best = np.asarray(candidates[best["name"]]["s"], float)
    if sig is not None and np.isfinite(a) and a != 0:
        cd = G.noisy_cd(cd, d_new, sig, a)
        w = G.Whitened(cd, d_new, J_new)
    col = w.col
    X_after = np.column_stack([w.X, col(s_best)])
    A_after = np.concatenate([J_new, s_best[:, :, None]], axis=2)
    others = [e for e in rows[1:] if e["nested"]]
    ps = []
    for e in others:
        bd = candidates[e["name"]].get("bounded", True)
        t = G.nested_test(w, X_after, col(np.asarray(candidates[e["name"]]["s"], float)), bounded=bd)
        if B and not t["undecidable"]:
            obs = t["F"] if not bd or t["estimate"][0] > 0 else 0.0
            t["p_value"] = G.bootstrap_p(cd, A_after, raw[e["name"]], obs, bd, B=B, seed=seed)
        ps.append(t["p_value"])
    for e, p in zip(others, holm(ps) if ps else []):
        e["given_best"] = best["name"]
        e["p_given_best"] = float(p)
        e["significant_given_best"] = bool(np.isfinite(p) and p < alpha and e["distinguishable"])
        e["given_best_signature"] = "with its probe noise" if sig is not None else "taken as exact"


def _signature_noise(cd, c: dict) -> dict | None:
    """The candidate's signature noise (gls.signature_parts) from its probe replicates (c["s_reps"],
    (C, m, R)), on the scale of V; None without them or without a noise estimate."""
    reps = c.get("s_reps")
    if reps is None:
        return None
    parts = getattr(cd, "parts", None)
    scale = parts["scale"] if parts is not None else np.ones(cd.d.shape)
    return G.signature_parts(np.asarray(reps, float), scale)


def _eiv_interval(cd, d_new, J_new, c: dict, t: dict, level: float, sig: dict | None, crit=None) -> dict:
    """The strength's interval with the signature's own DEM noise `sig` (_signature_noise;
    gls.strength_interval), when the candidate carries its probe replicates; else the plain GLS interval
    stays."""
    if c.get("s_reps") is None or t["undecidable"]:
        return {"strength_interval": "GLS, signature taken as exact"}
    if sig is None:
        return {"strength_interval": "GLS, signature taken as exact (one probe replicate: no noise estimate)"}
    pr = G.strength_interval(
        cd,
        d_new,
        J_new,
        np.asarray(c["s"], float),
        G.mean_signature_cov(sig),
        level,
        start=(float(t["estimate"][0]), float(t["se"][0])),
        crit=crit,
    )
    return {
        "strength_ci": pr["ci"],
        "strength_eiv": pr["estimate"],
        "strength_interval": "test inversion with the signature's noise "
        + f"({sig['dof']} dof from probe replicates)"
        + (", bootstrap critical value" if crit is not None else ", F critical value"),
    }


def _gof_public(g: dict) -> dict:
    return {
        k: g[k]
        for k in (
            "Q",
            "dof",
            "nu",
            "F",
            "p_value",
            "p_analytic",
            "undecidable",
            "conditions",
            "strength",
            "covariance",
        )
        if k in g
    }
