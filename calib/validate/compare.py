"""Hold a calibrated model against measurements: predicted vs measured per row, with uncertainties."""

from __future__ import annotations

import math
import time

import numpy as np

from calib.measure import measurements as M
from calib.model.study import Study
from calib.stats.metrics import rmse
from calib.validate import signatures as S
from calib.validate.results import CompareResult
from calib.viz.plots_diag import compare_plots

TARGET_FACTOR = 1.5  # the target RMSE is this x the noise floor, sqrt(mean sd^2 + dem_sd^2 / K)


def condition_groups(meas: M.Measurements) -> list:
    """Rows measured under the same conditions share a group (leave-one-condition-out folds)."""
    keys = {}
    out = []
    for r in meas.rows:
        k = tuple(sorted((c, repr(v)) for c, v in r.conditions.items()))
        out.append(keys.setdefault(k, len(keys)))
    return out


def spec_groups(pred: S.Predictor, req: S.Request) -> list:
    return [tuple(ids) for ids in req.idx]


def evaluate(study: Study, meas: M.Measurements, pred: S.Predictor, req: S.Request) -> dict:
    """Arrays of one model evaluation: y, sd, f (mean over replicates), sem, sigma (rows, obs)."""
    vals = pred.values(req)
    K = vals.shape[2]
    y, sd = S.observed(meas, pred.observables)
    f = S.nanmean(vals, 2)
    dem = S.dem_scatter(vals, spec_groups(pred, req)) if K > 1 else np.full(len(pred.observables), np.nan)
    for j, col in enumerate(pred.observables):
        if not np.isfinite(dem[j]):
            dem[j] = M.default_sd(
                col, float(np.nanmean(y[:, j])) if np.isfinite(y[:, j]).any() else 1.0, study
            )
        miss = ~np.isfinite(sd[:, j])
        sd[miss, j] = [M.default_sd(col, v if np.isfinite(v) else 1.0, study) for v in y[miss, j]]
    n_ok = np.sum(np.isfinite(vals), axis=2)
    sem = dem[None, :] / np.sqrt(np.maximum(n_ok, 1))
    sigma = np.sqrt(sd**2 + sem**2)
    return {
        "y": y,
        "sd": sd,
        "f": f,
        "sem": sem,
        "sigma": sigma,
        "dem_sd": dem,
        "K": K,
        "statuses": pred.statuses(req),
    }


def compare(
    study: Study,
    meas: M.Measurements,
    replicates: int = 2,
    jobs=None,
    progress=None,
    values: dict | None = None,
    effects: dict | None = None,
    write: bool = False,
    plots: bool = True,
    **batch,
) -> CompareResult:
    """Simulate every measured condition with the study's (calibrated) values; table and summaries.

    write: the result goes to `results/compare/<measurements stem>/` (compare.json and, with plots, the
    measured-vs-predicted plots)."""
    t0 = time.perf_counter()
    pred = S.Predictor(study, meas, jobs=jobs, progress=progress, **batch)
    vals = study.values(values)
    eff = S.study_effects(study) if effects is None else effects
    req = pred.request(vals, eff, range(replicates))
    ev = evaluate(study, meas, pred, req)
    res = summarise(study, meas, pred.observables, ev, vals, eff, pred)
    res.wall_s = time.perf_counter() - t0
    if write:
        write_compare(res, meas, folder_for(study, meas, "compare"), plots)
    return res


def folder_for(study: Study, meas, kind: str):
    """Where a loop step's files go: `<study>/results/<kind>/<measurements file stem>/`."""
    return study.root / "results" / kind / meas.path.stem


def write_compare(res: CompareResult, meas, folder, plots: bool = True) -> CompareResult:
    """compare.json and (plots) the measured-vs-predicted and residual plots in `folder`."""
    res.plots = [str(p) for p in compare_plots(res, meas, folder)] if plots else []
    res.save_in(folder)
    return res


def summarise(study, meas, observables, ev, vals, eff, pred=None) -> CompareResult:
    y, f, sigma, sem = ev["y"], ev["f"], ev["sigma"], ev["sem"]
    rows = []
    for i, r in enumerate(meas.rows):
        row = {
            "line": r.line,
            "experiment": r.experiment,
            **{k: v for k, v in r.conditions.items()},
            "model_status": ",".join(sorted(set(ev["statuses"][i]))),
        }
        flags = []
        for j, col in enumerate(observables):
            base = col.removesuffix("_deg").removesuffix("_mm").removesuffix("_g").removesuffix("_s")
            unit = col[len(base) :]
            row[f"{base}_measured{unit}"] = y[i, j]
            row[f"{base}_predicted{unit}"] = f[i, j]
            row[f"{base}_predicted_sem{unit}"] = sem[i, j]
            row[f"{base}_sigma{unit}"] = sigma[i, j]
            z = (
                (y[i, j] - f[i, j]) / sigma[i, j]
                if np.isfinite(y[i, j]) and np.isfinite(f[i, j])
                else math.nan
            )
            row[f"{base}_z"] = z
            if np.isfinite(y[i, j]) and not np.isfinite(f[i, j]):
                flags.append(f"{col}: model run failed ({row['model_status']})")
            elif np.isfinite(z) and abs(z) > 3:
                flags.append(f"{col}: |z| = {abs(z):.1f} > 3")
        if r.clogged is not None:
            model_clog = "clogged" in ev["statuses"][i]
            if bool(r.clogged) != model_clog:
                flags.append(f"clogged: measured {r.clogged}, model {model_clog}")
        row["flags"] = "; ".join(flags)
        rows.append(row)
    summary = {}
    for j, col in enumerate(observables):
        e = y[:, j] - f[:, j]
        m = np.isfinite(e)
        z = e[m] / sigma[m, j]
        summary[col] = {
            "n": int(m.sum()),
            "rmse": rmse(e),
            "bias": float(np.mean(e[m])) if m.any() else math.nan,
            "chi2": float(np.sum(z**2)),
            "mean_abs_z": float(np.mean(np.abs(z))) if m.any() else math.nan,
            "dem_sd": float(ev["dem_sd"][j]),
            "replicates": int(ev["K"]),
            "noise_floor": float(np.sqrt(np.nanmean(ev["sd"][m, j] ** 2) + ev["dem_sd"][j] ** 2 / ev["K"]))
            if m.any()
            else math.nan,
        }
        summary[col]["target_rmse"] = TARGET_FACTOR * summary[col]["noise_floor"]
    per_exp = {}
    for i, r in enumerate(meas.rows):
        d = per_exp.setdefault(r.experiment, {"rows": 0, "z2": 0.0, "n": 0})
        d["rows"] += 1
        for j in range(len(observables)):
            if np.isfinite(y[i, j]) and np.isfinite(f[i, j]):
                d["z2"] += ((y[i, j] - f[i, j]) / sigma[i, j]) ** 2
                d["n"] += 1
    for d in per_exp.values():
        d["rms_z"] = math.sqrt(d["z2"] / d["n"]) if d["n"] else math.nan
        d.pop("z2")
    return CompareResult(
        rows=rows,
        by_observable=summary,
        experiments=per_exp,
        values=vals,
        effects=eff,
        observables=list(observables),
        arrays=ev,
        n_runs=pred.n_runs if pred else None,
        n_new_runs=pred.n_new_runs if pred else None,
    )
