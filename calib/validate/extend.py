"""Add a catalogued effect to a study and recalibrate against all measurements with the surrogate."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from calib.errors import UserError
from calib.measure import measurements as M
from calib.model.effects import get_effect, null_strength, params_with
from calib.model.study import PARAM_KEYS, Study
from calib.model.studyfile import write_calibrated
from calib.stats import surrogate, trust
from calib.stats.metrics import rmse
from calib.validate import compare as C
from calib.validate import mapped as MP
from calib.validate import mapped_fit as MF
from calib.validate import signatures as S
from calib.validate.diagnose import run_diagnosis
from calib.validate.fit_result import FitResult
from calib.validate.results import ExtendResult
from calib.viz.plots_diag import extend_plot

MAPPED_MAX_PILES = 60  # new piles (design and verification) the mapped fit may spend
PHYSICAL = {"X1": (1e-3, 1.0), "X4": (1e-3, 1.0)}  # restitution in (0, 1]; cohesion and friction >= 0


def _bounds(study: Study, free: list[str], effect: str | None):
    """Names, study ranges and physical limits of the calibrated parameters."""
    names, lows, highs, llo, lhi = [], [], [], [], []
    for k in free:
        if k not in PARAM_KEYS:
            raise UserError(f"--free {k}: unknown parameter (known: {', '.join(PARAM_KEYS)})")
        p = study.parameters[k]
        names.append(k)
        lows.append(p.low)
        highs.append(p.high)
        a, b = PHYSICAL.get(k, (0.0, np.inf))
        llo.append(a)
        lhi.append(b)
    if effect:
        mod = get_effect(effect)
        _, lo, hi, _ = mod.PARAMS[mod.STRENGTH]
        names.append(f"{effect}.{mod.STRENGTH}")
        lows.append(lo)
        highs.append(hi)
        llo.append(lo)
        lhi.append(hi)
    return names, np.array(lows, float), np.array(highs, float), np.array(llo, float), np.array(lhi, float)


def effect_null(study: Study, effect: str) -> float:
    """The strength at which `effect` changes nothing, for this study's base run."""
    return null_strength(effect, S.spec_for(study, {}, study.values()))


def first_box(study: Study, names, lo, hi, free, effect, hint=None):
    """The first search box: +-20 % of a base parameter's range around its current value; the effect's
    strength around the (linearised) hint, else its whole catalogue range."""
    lo2, hi2 = lo.copy(), hi.copy()
    base_vals = study.values()
    for i, n in enumerate(names):
        if n in free:
            c, w = base_vals[n], 0.2 * (hi[i] - lo[i])
        elif hint and hint.get(n) is not None:
            null = effect_null(study, effect)
            c = hint[n]
            w = max(0.8 * abs(c - null), 0.05 * (hi[i] - lo[i]))
        else:
            continue
        lo2[i], hi2[i] = c - w, c + w
    return lo2, hi2


def measured_means(study: Study, meas, observables):
    """Condition means of the measured rows and their covariance (outputs = condition x observable).

    Var of a mean = mean(sd^2) / n of its rows; observables of one condition correlate as the measured
    rows do (pooled within-condition correlation, when at least 5 rows' deviations give it)."""
    y, sd = S.observed(meas, observables)
    for j, col in enumerate(observables):
        miss = ~np.isfinite(sd[:, j])
        sd[miss, j] = [M.default_sd(col, v if np.isfinite(v) else 1.0, study) for v in y[miss, j]]
    groups = np.array(C.condition_groups(meas))
    G, J = int(groups.max()) + 1, len(observables)
    ybar, s2 = np.full((G, J), np.nan), np.full((G, J), np.nan)
    dev = np.full_like(y, np.nan)
    for g in range(G):
        rows = groups == g
        for j in range(J):
            v = y[rows, j]
            ok = np.isfinite(v)
            if ok.any():
                ybar[g, j] = v[ok].mean()
                s2[g, j] = np.mean(sd[rows, j][ok] ** 2) / ok.sum()
                if ok.sum() > 1:
                    dev[np.flatnonzero(rows)[ok], j] = v[ok] - v[ok].mean()
    R = np.eye(J)
    for a in range(J):
        for b in range(a + 1, J):
            ok = np.isfinite(dev[:, a]) & np.isfinite(dev[:, b])
            if ok.sum() >= 5:
                R[a, b] = R[b, a] = np.corrcoef(dev[ok, a], dev[ok, b])[0, 1]
    sq = np.sqrt(np.nan_to_num(s2.reshape(-1)))
    obs = np.tile(np.arange(J), G)
    grp = np.repeat(np.arange(G), J)
    Smat = np.where(grp[:, None] == grp[None, :], R[np.ix_(obs, obs)] * np.outer(sq, sq), 0.0)
    Smat[np.diag_indices_from(Smat)] = s2.reshape(-1)
    return ybar.reshape(-1), Smat, obs, grp, groups, y


def dem_problem(
    study: Study, meas, free, effect, effect_params, box_lo, box_hi, jobs=None, progress=None, **batch
):
    """A trust.Problem whose evaluator runs DEM piles (cached) at every measured condition."""
    names, lo, hi, llo, lhi = _bounds(study, list(free), effect)
    pred = S.Predictor(study, meas, jobs=jobs, progress=progress, **batch)
    ybar, Smat, obs, grp, groups, _ = measured_means(study, meas, pred.observables)
    first = [int(np.flatnonzero(groups == g)[0]) for g in range(int(groups.max()) + 1)]
    base_vals, base_eff = study.values(), S.study_effects(study)

    def evaluate(points, replicates):
        at = lambda t: _point(base_vals, base_eff, list(free), effect, effect_params, t)  # noqa: E731
        reqs = [pred.request(*at(t), tuple(map(int, r))) for t, r in zip(np.atleast_2d(points), replicates)]
        pred.run()
        return np.stack([pred.values(rq)[first].reshape(-1, len(rq.replicates)) for rq in reqs])

    pb = trust.Problem(
        names,
        np.asarray(box_lo, float),
        np.asarray(box_hi, float),
        llo,
        lhi,
        ybar,
        Smat,
        obs,
        grp,
        evaluate,
        lambda: pred.n_new_runs,
        list(pred.observables),
    )
    return pb, pred


def limit_notes(names, theta, at_limit, at_low, effect=None, interval=None, null=None) -> list[str]:
    """What an optimum on a physical limit means, one line per parameter; and an effect's strength
    whose interval holds the effect's null (`null`): the measurements cannot tell the effect from none."""
    out = []
    for i, (n, t, lim, low) in enumerate(zip(names, theta, at_limit, at_low)):
        if not lim:
            if (
                "." in n
                and interval is not None
                and null is not None
                and interval[i][0] <= null <= interval[i][1]
            ):
                out.append(
                    f"{n} = {t:.4g}, but its interval {interval[i][0]:.3g} .. {interval[i][1]:.3g} holds the "
                    f"effect's null {null:.4g}: the measurements cannot tell {effect} from none"
                )
            continue
        if "." in n and low:
            out.append(f"{n} = {t:.4g} is the effect's null: the measurements show no evidence of {effect}")
        elif "." in n:
            out.append(
                f"{n} = {t:.4g} is the catalogue's upper limit: the data want more of {effect} than "
                "it allows; it is probably not the missing physics (or its form is wrong)"
            )
        else:
            out.append(
                f"{n} = {t:.4g} is its physical limit: the data want it beyond what is physical, so "
                "other parameters or a missing effect must explain them (see `snowcal diagnose`)"
            )
    return out


def fit_to_measurements(
    study: Study,
    meas,
    free=("X0",),
    effect: str | None = None,
    effect_params: dict | None = None,
    hint: dict | None = None,
    n_points: int | None = None,
    replicates: int = 2,
    verify: int = 2,
    max_rounds: int = 8,
    box: tuple | None = None,
    jobs=None,
    progress=None,
    **batch,
) -> FitResult:
    """Fit the free base parameters (and an effect's strength) to every measured row: trust region.

    The first box is `first_box` (or `box` = (lows, highs)); it moves and widens while the surrogate's
    optimum sits on a bound that is not a physical limit (calib.stats.trust). `converged` says whether
    the optimum is interior, the surrogate fits within the pile noise and the verification piles agree.
    """
    free = list(free)
    names, lo, hi, _, _ = _bounds(study, free, effect)
    if not names:
        raise UserError("nothing to calibrate: give --free parameters or an effect")
    lo2, hi2 = box if box is not None else first_box(study, names, lo, hi, free, effect, hint)
    pb, pred = dem_problem(
        study, meas, free, effect, effect_params, lo2, hi2, jobs=jobs, progress=progress, **batch
    )
    # no extension rounds on DEM yet: the recorded worlds' runs are those of the loop without them
    res = trust.solve(
        pb, n_points=n_points, replicates=replicates, verify=verify, max_rounds=max_rounds, max_extend=0
    )
    theta = res["theta"]
    vals, eff = _point(study.values(), S.study_effects(study), free, effect, effect_params, theta)
    null = effect_null(study, effect) if effect else None
    notes = limit_notes(names, theta, res["at_limit"], res["fit"]["at_low"], effect, res["interval"], null)
    return FitResult(
        names=names,
        theta=theta.tolist(),
        sd=res["sd"].tolist(),
        interval=res["interval"].tolist(),
        interval_method=res["interval_method"],
        interval_open=res["interval_open"],
        identified=list(res["identified"]),
        level_set=res["level_set"],
        level=res["level"],
        chi2=res["chi2"],
        dof=res["dof"],
        overdispersion=res["overdispersion"],
        at_bound=list(res["at_bound"]),
        at_limit=list(res["at_limit"]),
        limit_notes=notes,
        converged=res["converged"],
        reasons=res["reasons"],
        rounds=res["rounds"],
        verification=res["verification"],
        values={k: vals[k] for k in free},
        effects=eff,
        n_runs=pred.n_runs,
        n_new_runs=pred.n_new_runs,
        measurements=meas.path.name,
        surrogate=res["surrogate"],
        problem=pb,
    )


def calibrate_to_measurements(study: Study, meas, study_path, write_anyway: bool = False, **fit) -> FitResult:
    """`calibrate --measurements`: the fit (fit_to_measurements), its fit.json under
    results/calibrate-measurements/<measurements>/, and [calibrated] written when it converged (or
    `write_anyway`)."""
    res = fit_to_measurements(study, meas, **fit)
    if res.converged or write_anyway:
        res.study_file_written = str(
            write_calibrated(
                study_path,
                {**study.calibrated, **res.values},
                by=f"snowcal calibrate --measurements {res.measurements}",
            )
        )
    res.save_in(C.folder_for(study, meas, "calibrate-measurements"))
    return res


def _point(base_vals, base_eff, free, effect, effect_params, t):
    vals = dict(base_vals)
    for k, v in zip(free, t):
        vals[k] = float(v)
    eff = {k: dict(v) for k, v in base_eff.items()}
    if effect:
        eff[effect] = params_with(effect, float(t[len(free)]), **(effect_params or {}))
    return vals, eff


def loo_by_observable(pb, sur, groups, y, theta0=None) -> dict:
    """Leave-one-condition-out RMSE per observable: refit on the surrogate without a condition, predict
    its measured rows (errors in each observable's own unit, never pooled)."""
    J = len(pb.observables)
    errs = {o: [] for o in pb.observables}
    for g in np.unique(groups):
        fit = surrogate.invert_gls(sur, pb.ybar, pb.S, exclude=pb.group == g, x0=theta0)
        q = sur.predict(fit["theta"]).reshape(-1, J)[g]
        for j, o in enumerate(pb.observables):
            e = y[groups == g, j] - q[j]
            errs[o].extend(e[np.isfinite(e)].tolist())
    return {o: rmse(e) for o, e in errs.items()}


def extend(
    study: Study,
    meas,
    effect: str,
    free=("X0",),
    replicates: int = 2,
    hint: float | None = None,
    effect_params: dict | None = None,
    verify: int = 2,
    max_rounds: int = 8,
    write_anyway: bool = False,
    method: str = "auto",
    max_piles: int = MAPPED_MAX_PILES,
    plots: bool = True,
    jobs=None,
    progress=None,
    **batch,
) -> ExtendResult:
    """New study `<root>/extended-<effect>/` with the effect, base and strength recalibrated together.

    method "auto": an effect whose parameter map stands for it at every measured row is fitted through
    that map on every cached pile (calib.validate.mapped: "mapped"), any other by the trust region
    ("trust"). The study file is written only when the calibration converged (or `write_anyway`);
    extend-fit.json and extend.json (with plots, rmse_fall.png) always. Leave-one-condition-out RMSE per
    observable, before (the base model refitted the same way) and after."""
    t0 = time.perf_counter()
    mod = get_effect(effect)
    free = list(free)
    if method not in ("auto", "mapped", "trust"):
        raise UserError(f"method {method!r}: expected auto, mapped or trust")
    kw = dict(jobs=jobs, progress=progress, **batch)
    before = C.compare(study, meas, replicates=replicates, **kw)
    pred = S.Predictor(study, meas, **kw)
    mapped = method == "mapped" or (method == "auto" and MP.applicable(study, pred, mod.NAME))
    if mapped:
        cal, loo_b, loo_a, base_refit = _extend_mapped(
            study, meas, pred, mod.NAME, free, effect_params, hint, replicates, verify, max_rounds, max_piles
        )
    else:
        cal, loo_b, loo_a, base_refit = _extend_trust(
            study, meas, before, mod.NAME, free, effect_params, hint, replicates, verify, max_rounds, kw
        )
    after = C.compare(study, meas, replicates=replicates, values=cal["values"], effects=cal["effects"], **kw)
    written = _write_extended(study, meas, mod.NAME, cal, write_anyway)
    key = after.observables[0]
    out = ExtendResult.from_json(
        {
            "study": str(study.root / f"extended-{mod.NAME}" / "study.toml"),
            "written": written,
            "effect": mod.NAME,
            "method": cal["method"],
            "observable": key,
            **{k: cal[k] for k in ("converged", "reasons", "limit_notes", "rounds", "verification", "level")},
            "rmse_before": before.by_observable[key]["rmse"],
            "rmse_after": after.by_observable[key]["rmse"],
            "noise_floor": after.by_observable[key]["noise_floor"],
            "loo_rmse_before": loo_b[key],
            "loo_rmse_after": loo_a[key],
            "loo_rmse_before_by_observable": loo_b,
            "loo_rmse_after_by_observable": loo_a,
            "fit": {
                n: {"value": v, "sd": s, "interval": iv, "at_bound": b, "at_limit": lim}
                for n, v, s, iv, b, lim in zip(
                    cal["names"], cal["theta"], cal["sd"], cal["interval"], cal["at_bound"], cal["at_limit"]
                )
            },
            "base_refit": base_refit,
            "target_rmse": after.by_observable[key]["target_rmse"],
            "overdispersion": cal["overdispersion"],
            "summary_before": before.by_observable,
            "summary_after": after.by_observable,
            "rows_before": before.rows,
            "rows_after": after.rows,
            "n_runs": (before.n_runs or 0) + cal["n_runs"] + (after.n_runs or 0),
            "n_new_runs": (before.n_new_runs or 0) + cal["n_new_runs"] + (after.n_new_runs or 0),
            "piles_used": cal.get("piles_used"),
            "notes": cal.get("notes", []),
            "wall_s": time.perf_counter() - t0,
        }
    )
    return write_extend(out, plots)


def write_extend(res: ExtendResult, plots: bool = True) -> ExtendResult:
    """extend.json and (plots) rmse_fall.png in the extended study's folder."""
    folder = Path(res.study).parent
    if plots:
        res.plots = [str(extend_plot(res, folder / "rmse_fall.png"))]
    res.save_in(folder)
    return res


def _extend_trust(study, meas, before, effect, free, effect_params, hint, replicates, verify, max_rounds, kw):
    """The trust-region path: (cal, loo before, loo after, base refit) with `extend`'s fields."""
    mod = get_effect(effect)
    if hint is None:  # the linearised estimate of diagnose (its probe runs are cached when it ran)
        d = run_diagnosis(
            study, meas, free=free or ("X0",), replicates=replicates, candidates=[mod.NAME], **kw
        )
        est = [e["strength_estimate"] for e in d.effects if e["name"] == mod.NAME]
        hint = float(est[0]) if est and np.isfinite(est[0]) else None
    hint_d = {f"{effect}.{mod.STRENGTH}": hint} if hint is not None else None
    cal = fit_to_measurements(
        study, meas, free=free, effect=effect, effect_params=effect_params, hint=hint_d,
        replicates=replicates, verify=verify, max_rounds=max_rounds, **kw,
    )  # fmt: skip
    pb = cal["problem"]
    _, _, _, _, groups, y = measured_means(study, meas, pb.observables)
    loo_a = loo_by_observable(pb, cal["surrogate"], groups, y, cal["theta"])
    base_cal, loo_b = None, {o: before.by_observable[o]["rmse"] for o in pb.observables}
    if free:  # before: the base model alone, its free parameters refitted on a surrogate of their own
        base_cal = fit_to_measurements(
            study, meas, free=free, replicates=replicates, verify=0, max_rounds=max_rounds, **kw
        )
        loo_b = loo_by_observable(base_cal["problem"], base_cal["surrogate"], groups, y, base_cal["theta"])
        cal["n_runs"] += base_cal["n_runs"]
        cal["n_new_runs"] += base_cal["n_new_runs"]
    refit = (
        {"fit": dict(zip(base_cal["names"], base_cal["theta"])), "converged": base_cal["converged"]}
        if base_cal
        else None
    )
    cal["method"] = "trust"
    return cal, loo_b, loo_a, refit


def _extend_mapped(
    study, meas, pred, effect, free, effect_params, hint, replicates, verify, max_rounds, max_piles
):
    """The mapped path (calib.validate.mapped): (cal, loo before, loo after, base refit)."""
    mod = get_effect(effect)
    names, lo, hi, llo, lhi = _bounds(study, free, effect)
    d = len(free)
    box_lo, box_hi = lo.copy(), hi.copy()
    box_lo[:d] = np.maximum(llo[:d], lo[:d] - (hi[:d] - lo[:d]))  # the study range widened by its width
    box_lo[:d] = np.where(lo[:d] > 0, np.maximum(box_lo[:d], lo[:d] / 2), box_lo[:d])  # positive stays so
    box_hi[:d] = np.minimum(lhi[:d], hi[:d] + (hi[:d] - lo[:d]))
    ybar, Smat, obs, grp, groups, y = measured_means(study, meas, pred.observables)
    Smat, notes = MF.inflate_to_scatter(Smat, y, groups, obs, pred.observables)
    setup = MP.make_setup(
        study, meas, pred, free, effect, effect_params, ybar, Smat, obs, grp, groups, (names, box_lo, box_hi)
    )
    first = [int(np.flatnonzero(groups == g)[0]) for g in range(int(groups.max()) + 1)]
    base = study.values()
    start = [base[k] for k in free] + [hint if hint is not None else float(mod.PROBE)]
    res = MF.fit_mapped(study, meas, pred, setup, first, start, replicates, verify, max_rounds, max_piles)
    theta = np.asarray(res["theta"], float)
    vals, eff = setup.values_at(theta)
    null = effect_null(study, effect)
    at_limit = [b and (t <= llo[i] + 1e-9 * abs(llo[i]) or t >= lhi[i] - 1e-9 * abs(lhi[i]))
                for i, (b, t) in enumerate(zip(res["at_bound"], theta))]  # fmt: skip
    iv = np.clip(res["interval"], llo[:, None], lhi[:, None])
    if np.all(np.isfinite(iv[-1])) and iv[-1][0] <= lo[-1] and iv[-1][1] >= hi[-1]:
        res["reasons"].append(
            f"{names[-1]} is not identified: its interval is the catalogue's whole range (do the measured "
            f"conditions vary what {effect} reads: {', '.join(mod.CONDITIONS)}?)"
        )
    box_edge = [n for n, b, lim in zip(names, res["at_bound"], at_limit) if b and not lim]
    if box_edge:
        res["reasons"].append("optimum on a bound of the search box: " + ", ".join(box_edge))
    cal = {
        "method": "mapped", "names": names, "theta": theta.tolist(), "sd": np.asarray(res["sd"]).tolist(),
        "interval": iv.tolist(), "level": 0.90, "chi2": res["chi2"], "dof": res["dof"],
        "overdispersion": res["overdispersion"], "at_bound": res["at_bound"], "at_limit": at_limit,
        "limit_notes": limit_notes(names, theta, at_limit, res["at_low"], effect, iv, null),
        "converged": not res["reasons"], "reasons": res["reasons"], "rounds": res["rounds"],
        "verification": {k: v for k, v in (res["verification"] or {}).items() if k != "new_piles"} or None,
        "values": {k: vals[k] for k in free}, "effects": eff, "n_runs": pred.n_runs + res["piles_spent"],
        "n_new_runs": res["piles_spent"], "piles_used": res["piles_used"], "notes": notes + res["notes"],
    }  # fmt: skip
    joint = res["joint"]
    if joint is None:
        nan = {o: float("nan") for o in pred.observables}
        return cal, nan, nan, None
    loo_a = MF.loo(joint, theta, groups, y)
    loo_b = MF.loo(joint, theta, groups, y, fix_strength=null)
    tb = MF.base_fit(joint, theta, null)
    return cal, loo_b, loo_a, {"fit": dict(zip(names[:d], tb[:d].tolist())), "converged": True}


def _write_extended(study: Study, meas, effect: str, cal: dict, write_anyway: bool):
    """The extended study (when converged, or `write_anyway`) and extend-fit.json (always)."""
    new_root = study.root / f"extended-{effect}"
    new_root.mkdir(parents=True, exist_ok=True)
    written = None
    if cal["converged"] or write_anyway:
        written = str(
            write_calibrated(  # validates the new study before writing it
                new_root / "study.toml",
                {**study.calibrated, **cal["values"]},
                by="snowcal extend",
                effects=cal["effects"] or {},
                source=study.source,
            )
        )
    (new_root / "extend-fit.json").write_text(
        json.dumps(
            {
                "effects": cal["effects"],
                "measurements": str(meas.path),
                "method": cal["method"],
                "converged": cal["converged"],
                "reasons": cal["reasons"],
                "fit": dict(zip(cal["names"], cal["theta"])),
                "sd": dict(zip(cal["names"], cal["sd"])),
                "rounds": cal["rounds"],
            },
            indent=1,
            default=float,
        )
    )
    return written
