"""Add a catalogued effect to a study and recalibrate against all measurements with the surrogate."""

from __future__ import annotations

import json
import time

import numpy as np

from calib.validate import compare as C
from calib.validate import signatures as S
from calib.stats import surrogate
from calib.model.effects import get_effect, null_strength, params_with
from calib.errors import UserError
from calib.model.study import PARAM_KEYS, Study, load
from calib.model.studyfile import write_calibrated
from calib.stats.metrics import rmse


def _bounds(study: Study, free: list[str], effect: str | None):
    names, lows, highs = [], [], []
    for k in free:
        if k not in PARAM_KEYS:
            raise UserError(f"--free {k}: unknown parameter (known: {', '.join(PARAM_KEYS)})")
        p = study.parameters[k]
        names.append(k); lows.append(p.low); highs.append(p.high)
    if effect:
        mod = get_effect(effect)
        _, lo, hi, _ = mod.PARAMS[mod.STRENGTH]
        names.append(f"{effect}.{mod.STRENGTH}"); lows.append(lo); highs.append(hi)
    return names, np.array(lows, float), np.array(highs, float)


def calibrate_to_measurements(study: Study, meas, free=("X0",), effect: str | None = None,
                              effect_params: dict | None = None, hint: dict | None = None,
                              n_design: int | None = None, design_replicates: int = 2, jobs=None,
                              progress=None, **batch) -> dict:
    """Fit the free base parameters (and an effect's strength) to every measured row.

    Design points inside the bounds (narrowed around `hint` {name: value} when given), each simulated at
    every condition; quadratic surrogate per row; chi2 minimised; Laplace uncertainty.
    """
    free = list(free)
    names, lo, hi = _bounds(study, free, effect)
    if not names:
        raise UserError("nothing to calibrate: give --free parameters or an effect")
    lo2, hi2 = lo.copy(), hi.copy()
    base_vals = study.values()
    for i, n in enumerate(names):
        if n in free:  # base parameters: a box of +-20 % of their range around the current value
            c, w = base_vals[n], 0.2 * (hi[i] - lo[i])
        elif hint and hint.get(n) is not None:  # the effect: around the (linearised) estimate
            null = null_strength(effect, S.spec_for(study, {}, base_vals))
            c = hint[n]
            w = max(0.8 * abs(c - null), 0.05 * (hi[i] - lo[i]))
        else:
            continue
        lo2[i], hi2[i] = max(lo[i], c - w), min(hi[i], c + w)
    pts = surrogate.design(lo2, hi2, n_design or (surrogate.n_terms(len(names)) + 2))
    pred = S.Predictor(study, meas, jobs=jobs, progress=progress, **batch)
    base_eff = S.study_effects(study)
    reqs = []
    for t in pts:
        vals, eff = _point(base_vals, base_eff, free, effect, effect_params, t)
        reqs.append(pred.request(vals, eff, range(design_replicates)))
    pred.run()
    y, _ = S.observed(meas, pred.observables)
    Y, sig = [], None
    for rq in reqs:
        ev = C.evaluate(study, meas, pred, rq)
        Y.append(ev["f"].reshape(-1))
        if sig is None:
            sig = np.sqrt(ev["sd"] ** 2).reshape(-1)
    Y = np.array(Y)
    sur = surrogate.fit(pts, Y, lo2, hi2)
    fit = surrogate.calibrate(sur, y.reshape(-1), sig)
    theta = fit["theta"]
    vals, eff = _point(base_vals, base_eff, free, effect, effect_params, theta)
    return {"names": names, "theta": theta.tolist(), "sd": fit["sd"].tolist(), "chi2": fit["chi2"],
            "overdispersion": fit["overdispersion"],
            "at_bound": fit["at_bound"], "values": {k: vals[k] for k in free}, "effects": eff,
            "design": pts.tolist(), "n_runs": pred.n_runs, "n_new_runs": pred.n_new_runs,
            "surrogate": sur}


def _point(base_vals, base_eff, free, effect, effect_params, t):
    vals = dict(base_vals)
    for k, v in zip(free, t):
        vals[k] = float(v)
    eff = {k: dict(v) for k, v in base_eff.items()}
    if effect:
        eff[effect] = params_with(effect, float(t[len(free)]), **(effect_params or {}))
    return vals, eff


def extend(study: Study, meas, effect: str, free=(), replicates: int = 2, hint: float | None = None,
           effect_params: dict | None = None, jobs=None, progress=None, **batch) -> dict:
    """New study `<root>/extended-<effect>/` with the effect, recalibrated; before/after comparison."""
    t0 = time.perf_counter()
    mod = get_effect(effect)
    free = list(free)
    before = C.compare(study, meas, replicates=replicates, jobs=jobs, progress=progress, **batch)
    if hint is None:  # the linearised estimate of diagnose (its probe runs are cached when it ran)
        from calib.validate.diagnose import run_diagnosis

        d = run_diagnosis(study, meas, free=free or ("X0",), replicates=replicates, candidates=[mod.NAME],
                          jobs=jobs, progress=progress, **batch)
        est = [e["strength_estimate"] for e in d["effects"] if e["name"] == mod.NAME]
        hint = float(est[0]) if est and np.isfinite(est[0]) else None
    hint_d = {f"{effect}.{mod.STRENGTH}": hint} if hint is not None else None
    cal = calibrate_to_measurements(study, meas, free=free, effect=effect, effect_params=effect_params,
                                    hint=hint_d, jobs=jobs, progress=progress, **batch)
    after = C.compare(study, meas, replicates=replicates, jobs=jobs, progress=progress,
                      values=cal["values"], effects=cal["effects"], **batch)
    # leave-one-condition-out: refit the surrogate's chi2 without each condition group, predict it
    groups = np.array(C.condition_groups(meas))
    obs = after["observables"]
    y = before["arrays"]["y"]
    sur = cal["surrogate"]
    sig = before["arrays"]["sd"].reshape(-1)
    loo_b, loo_a = [], []
    fb = before["arrays"]["f"]
    yflat = y.reshape(-1)
    gflat = np.repeat(groups, len(obs))
    for g in np.unique(groups):
        te = gflat == g
        ytr = np.where(te, np.nan, yflat)
        fit = surrogate.calibrate(sur, ytr, sig)
        p = sur.predict(fit["theta"])[0]
        loo_a.extend((yflat[te] - p[te]).tolist())
        # before: base model with the free parameters refitted (constant offset for a 1-D shift)
        eb = (y - fb).reshape(-1)
        loo_b.extend((eb[te] - (np.nanmean(eb[~te]) if free else 0.0)).tolist())
    new_root = study.root / f"extended-{mod.NAME}"
    new_root.mkdir(parents=True, exist_ok=True)
    write_calibrated(new_root / "study.toml", {**study.calibrated, **cal["values"]}, by="snowcal extend",
                     effects=cal["effects"] or {}, source=study.source)
    (new_root / "extend-fit.json").write_text(json.dumps({
        "effects": cal["effects"], "measurements": str(meas.path),
        "fit": dict(zip(cal["names"], cal["theta"])), "sd": dict(zip(cal["names"], cal["sd"]))}, indent=1))
    load(new_root / "study.toml")
    key = obs[0]
    rb = before["summary"][key]["rmse"]
    ra = after["summary"][key]["rmse"]
    return {"study": str(new_root / "study.toml"), "effect": mod.NAME, "observable": key,
            "rmse_before": rb, "rmse_after": ra,
            "loo_rmse_before": rmse(loo_b), "loo_rmse_after": rmse(loo_a),
            "fit": {n: {"value": v, "sd": s, "at_bound": b}
                    for n, v, s, b in zip(cal["names"], cal["theta"], cal["sd"], cal["at_bound"])},
            "target_rmse": after["summary"][key]["target_rmse"], "overdispersion": cal["overdispersion"],
            "summary_before": before["summary"], "summary_after": after["summary"],
            "rows_before": before["rows"], "rows_after": after["rows"],
            "n_runs": (before["n_runs"] or 0) + cal["n_runs"] + (after["n_runs"] or 0),
            "wall_s": time.perf_counter() - t0}

