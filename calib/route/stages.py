"""The calibration route as stages: cohesion scan → Plackett–Burman → steepest ascent → CCD + outliers → optimum.

Every stage reads the files the previous stage wrote under `<study>/results/<stage>/` and writes its own (CSV, JSON,
PNG), so any stage can be re-run or inspected alone. Simulations go through an injectable `run(specs, label)`
callable (default: `calib.batch.run_batch` on the study's run cache, so a re-run stage reuses every finished pile).
Library code: nothing here prints; progress is whatever callback factory the caller passes to `make_runner`.

Failed piles (clogged / run-off / crashed / timeout) have no angle of repose. Screening and the CCD refuse to analyse a
design with failed runs (the error names every failed run and its reason); nothing is imputed. `run_ccd` can drop
them only when asked (`drop_failed=True`), and then lists them in its results.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from calib.stats import design as D
from calib.errors import UserError
from calib.jsonsafe import plain
from calib.sim.runner import RunResult
from calib.sim.spec import RunSpec, make_spec
from calib.model.study import PARAM_KEYS, PARAMETERS, Study

RESPONSE = "mean_deg"            # image-method mean of the left and right flank angles
RunFn = Callable[[Sequence[RunSpec], str], list[RunResult]]
STAGES = ("scan", "pb", "ascent", "ccd", "optimize")

# Physical bounds of each parameter, used to refuse or clip CCD axial points.
PHYSICAL_BOUNDS = {"X0": (0.0, math.inf), "X1": (1e-3, 1.0), "X2": (0.0, math.inf), "X3": (0.0, math.inf),
                   "X4": (1e-3, 1.0), "X5": (0.0, math.inf), "X6": (0.0, math.inf)}


# ---------------------------------------------------------------------------------------------- plumbing

def make_runner(study: Study, progress_factory=None, jobs: int | None = None, executor: str = "local",
                scheduler: str | None = None, retry_failed: bool = False) -> RunFn:
    """The default runner: run_batch on `<study>/runs`; `progress_factory(label)` is a context manager yielding a
    progress callback (e.g. `calib.cli_common.progress_bar`), opened once per batch so each stage shows its own bar."""
    from calib.sim.batch import run_batch
    from calib.sim.simulate import runs_dir

    def run(specs, label):
        cm = progress_factory(label) if progress_factory else contextlib.nullcontext(None)
        with cm as cb:
            return run_batch(list(specs), runs_dir(study), jobs=jobs, executor=executor, scheduler=scheduler,
                             progress=cb, retry_failed=retry_failed)

    return run


def results_dir(study: Study, stage: str | None = None) -> Path:
    base = Path(study.root) / "results"
    return base / stage if stage else base


def _fresh(study: Study, stage: str) -> Path:
    """The stage folder, with a stale stage.json removed so later stages never read an outdated result."""
    out = results_dir(study, stage)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stage.json").unlink(missing_ok=True)
    return out


def write_json(path: Path, obj) -> Path:
    path = Path(path)
    path.write_text(json.dumps(plain(obj), indent=1) + "\n")
    return path


def read_stage(study: Study, stage: str, needed_by: str) -> dict:
    """stage.json of a finished stage, or a UserError naming the command to run first."""
    cmd = {"scan": "scan-cohesion", "pb": "run-pb", "ascent": "ascent", "ccd": "run-ccd", "optimize": "optimize"}[stage]
    p = results_dir(study, stage) / "stage.json"
    if not p.is_file():
        raise UserError(f"{needed_by}: no finished {stage} stage in {p.parent}; run `snowcal {cmd}` first")
    return json.loads(p.read_text())


def all_values(study: Study, overrides: dict | None = None) -> dict[str, float]:
    """All seven parameter values (study value or calibrated), then overrides: every spec names all seven."""
    return {k: float(v) for k, v in study.values(overrides).items()}


def study_ranges(study: Study) -> dict[str, tuple[float, float]]:
    return {k: (p.low, p.high) for k, p in study.parameters.items()}


def mid(ranges: dict) -> dict[str, float]:
    return {k: (lo + hi) / 2 for k, (lo, hi) in ranges.items()}


def _obs(r: RunResult, key: str) -> float:
    """An observable of an ok run as a float (NaN when missing, None or the run failed)."""
    v = r.observables.get(key) if r.status == "ok" else None
    try:
        return float(v) if v is not None else math.nan
    except (TypeError, ValueError):
        return math.nan


def _angle(r: RunResult) -> float:
    return _obs(r, RESPONSE)


def _run_rows(results: Sequence[RunResult], extra: Sequence[dict]) -> pd.DataFrame:
    rows = []
    for r, e in zip(results, extra):
        row = dict(e)
        row.update({"status": r.status, "reason": r.reason, "angle_deg": _angle(r),
                    "left_deg": _obs(r, "left_deg"), "right_deg": _obs(r, "right_deg"),
                    "seed": r.seed, "key": r.key, "cached": bool(r.cached),
                    "wall_s": r.wall_s, "run_dir": r.run_dir})
        row.update({f"{k}{PARAMETERS[k][1]}": r.values.get(k, math.nan) for k in PARAM_KEYS})
        rows.append(row)
    return pd.DataFrame(rows)


def _row_specs(study: Study, table: pd.DataFrame, label: str, labels, replicates: int):
    """One spec per design row and replicate (parameters not in the row at their study values)."""
    specs, extra = [], []
    for i in range(len(table)):
        vals = {f: float(table.iloc[i][f]) for f in PARAM_KEYS if f in table.columns}
        for r in range(replicates):
            specs.append(make_spec(study, all_values(study, vals), replicate=r))
            extra.append({label: int(labels.iloc[i]), "replicate": r})
    return specs, extra


def _accounting(results: Sequence[RunResult], t0: float) -> dict:
    new = [r for r in results if not r.cached]
    lig = [r.liggghts_s for r in new if r.liggghts_s is not None and math.isfinite(r.liggghts_s)]
    return {"piles": len(results), "dem_runs": len(new), "cached_runs": len(results) - len(new),
            "liggghts_s": float(sum(lig)), "wall_s": time.perf_counter() - t0}


def _failure_text(table: pd.DataFrame, label: str = "run") -> str:
    bad = table[table["status"] != "ok"]
    bad = pd.concat([bad, table[(table["status"] == "ok") & table["angle_deg"].isna()]])
    parts = []
    for _, r in bad.iterrows():
        why = r["reason"] if r["status"] != "ok" else "no angle measured"
        parts.append(f"{label} {r[label]} ({r['status']}: {str(why)[:90]})")
    return "; ".join(parts)


def _refuse_failed(stage: str, table: pd.DataFrame, out: Path, n_total: int, hint: str, label: str = "run"):
    n_bad = int((table["status"] != "ok").sum() + ((table["status"] == "ok") & table["angle_deg"].isna()).sum())
    if n_bad == 0:
        return
    retry = " crashed/timed-out runs can be retried with --retry-failed;" if \
        table["status"].isin(["crashed", "timeout"]).any() else ""
    raise UserError(f"{stage}: {n_bad} of {n_total} piles have no angle of repose — {_failure_text(table, label)}. "
                    f"A clogged or run-off pile has no angle, so the stage is not analysed (nothing is imputed);"
                    f"{retry} {hint} (all runs in {out / 'runs.csv'})")


# ---------------------------------------------------------------------------------------------- 1. cohesion scan

def scan_cohesion(study: Study, run: RunFn, points: int = 9, low: float | None = None, high: float | None = None,
                  replicates: int = 1) -> dict:
    """1-D scan of X0 (others at their study value): statuses and angle vs k, and a suggested X0 range.

    The pile's response to k is a cliff: below it piles run off / slump, above it the funnel jams. The suggested
    range is the longest block of consecutive scan points where every replicate gave a measured pile, pulled in by
    one grid step on each side that borders a failed point (the cliff lies somewhere between two grid points and
    moves with the other parameters), so that neither end of the range sits on the cliff.
    """
    t0 = time.perf_counter()
    p = study.parameters["X0"]
    low = 0.5 * p.low if low is None else float(low)
    high = 1.5 * p.high if high is None else float(high)
    if not 0 <= low < high:
        raise UserError(f"scan-cohesion: --low-J-m3 {low:g} must be ≥ 0 and below --high-J-m3 {high:g}")
    if points < 3:
        raise UserError(f"scan-cohesion: --points must be at least 3, got {points}")
    out = _fresh(study, "scan")
    ks = np.linspace(low, high, points)
    base = all_values(study)
    specs, extra = [], []
    for i, k in enumerate(ks):
        for r in range(replicates):
            specs.append(make_spec(study, {**base, "X0": float(k)}, replicate=r))
            extra.append({"point": i + 1, "replicate": r, "X0_J_m3_scan": float(k)})
    results = run(specs, "scan-cohesion")
    table = _run_rows(results, extra)
    table.to_csv(out / "runs.csv", index=False)
    per = (table.groupby("point")
           .agg(X0_J_m3=("X0_J_m3_scan", "first"), n=("status", "size"),
                n_ok=("angle_deg", lambda a: int(a.notna().sum())),
                angle_deg=("angle_deg", "mean"), angle_sd_deg=("angle_deg", "std"),
                statuses=("status", lambda s: ",".join(sorted(set(s))))).reset_index())
    per["all_ok"] = per["n_ok"] == per["n"]
    per.to_csv(out / "points.csv", index=False)
    sugg = _suggest_range(per, ks)
    summary = {"stage": "scan", "parameter": "X0", "unit": "J/m3", "low_J_m3": low, "high_J_m3": high,
               "points": points, "replicates": replicates, **sugg,
               "study_range_J_m3": [p.low, p.high], "target_deg": study.target["angle_deg"],
               **_accounting(results, t0)}
    _plot_scan(per, table, summary, out / "scan.png")
    summary["plots"] = ["scan.png"]
    write_json(out / "stage.json", summary)
    return summary


def _suggest_range(per: pd.DataFrame, ks: np.ndarray) -> dict:
    ok = per["all_ok"].to_numpy()
    best, cur = (0, -1), None
    for i, good in enumerate(ok):
        if good and cur is None:
            cur = i
        if (not good or i == len(ok) - 1) and cur is not None:
            end = i if good else i - 1
            if end - cur > best[1] - best[0]:
                best = (cur, end)
            cur = None
    warnings = []
    statuses = per["statuses"].tolist()
    below = [s for s, g in zip(statuses[:best[0]], ok[:best[0]]) if not g]
    above = [s for s, g in zip(statuses[best[1] + 1:], ok[best[1] + 1:]) if not g]
    cliffs = {"low_side": below[-1] if below else None, "high_side": above[0] if above else None}
    if best[1] < best[0]:
        return {"suggested_low_J_m3": None, "suggested_high_J_m3": None, "cliffs": cliffs,
                "warnings": ["no scan point gave a measured pile; widen or move the scan range "
                             "(--low-J-m3/--high-J-m3) or check the other parameters"]}
    a, b = best
    if a > 0 and b - a >= 2:
        a += 1
    if b < len(ok) - 1 and b - a >= 2:
        b -= 1
    if b == a:
        warnings.append("only one scan point gave measured piles; scan more finely around it (--points)")
        step = ks[1] - ks[0]
        lo, hi = max(0.0, ks[a] - step / 2), ks[a] + step / 2
    else:
        lo, hi = float(ks[a]), float(ks[b])
    ang = per["angle_deg"].to_numpy()
    jumps = np.abs(np.diff(ang))
    steep = None
    if np.isfinite(jumps).any():
        j = int(np.nanargmax(jumps))
        steep = {"between_J_m3": [float(ks[j]), float(ks[j + 1])], "jump_deg": float(jumps[j])}
    return {"suggested_low_J_m3": lo, "suggested_high_J_m3": hi, "cliffs": cliffs, "steepest_change": steep,
            "warnings": warnings}


def _plot_scan(per, table, summary, path):
    from calib.viz.plots_stats import _save, plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    colours = {"ok": "tab:blue", "clogged": "tab:red", "run-off": "tab:orange", "crashed": "k", "timeout": "tab:purple"}
    ok = table[table["angle_deg"].notna()]
    ax.plot(per["X0_J_m3"], per["angle_deg"], "-", c="0.6", zorder=1)
    ax.scatter(ok["X0_J_m3_scan"], ok["angle_deg"], c="tab:blue", s=25, label="ok (angle)", zorder=2)
    bad = table[table["angle_deg"].isna()]
    ymin = np.nanmin(table["angle_deg"]) if ok.size else 0.0
    ymin = 0.0 if not np.isfinite(ymin) else ymin
    for st, g in bad.groupby("status"):
        ax.scatter(g["X0_J_m3_scan"], np.full(len(g), ymin - 2), marker="x", s=50, c=colours.get(st, "k"),
                   label=f"{st} (no angle)", zorder=3)
    if summary.get("suggested_low_J_m3") is not None:
        ax.axvspan(summary["suggested_low_J_m3"], summary["suggested_high_J_m3"], color="tab:green", alpha=0.15,
                   label="suggested X0 range")
    ax.axhline(summary["target_deg"], ls="--", c="red", lw=1, label=f"target {summary['target_deg']:g}°")
    ax.set_xlabel("X0 cohesion energy density k (J/m³)")
    ax.set_ylabel("angle of repose (°)")
    ax.set_title("Cohesion scan: status and angle vs k")
    ax.legend(fontsize=7)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------- 2. screening

def _screen_design(kind: str) -> pd.DataFrame:
    factors = list(PARAM_KEYS)
    if kind == "pb":
        return D.plackett_burman(factors)
    if kind == "foldover":
        return D.foldover(D.plackett_burman(factors))
    if kind == "dsd":
        return D.definitive_screening(factors)
    raise UserError(f"--design {kind}: use pb, foldover or dsd")


def _analyze_dsd(data: pd.DataFrame, response: str, factors: list[str], alpha: float):
    """Main-effects OLS for a definitive screening design (main effects are orthogonal to 2FI and quadratics);
    error = residual of that fit (its df also carry the 2FI/quadratic terms, so p values are conservative)."""
    from scipy import stats

    from calib.stats.screening import PBResult

    X = np.column_stack([np.ones(len(data)), data[factors].to_numpy(float)])
    y = data[response].to_numpy(float)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    df_e = len(y) - X.shape[1]
    ms_e = float(resid @ resid / df_e) if df_e > 0 else math.nan
    inv = np.linalg.inv(X.T @ X)
    total = float(((y - y.mean()) ** 2).sum())
    rows = []
    for j, f in enumerate(factors, 1):
        ss = float(coef[j] ** 2 / inv[j, j])
        t = coef[j] / math.sqrt(ms_e * inv[j, j]) if df_e > 0 and ms_e > 0 else math.nan
        p = float(2 * stats.t.sf(abs(t), df_e)) if math.isfinite(t) else math.nan
        rows.append((f, 2 * coef[j], coef[j], ss, 100 * ss / total if total > 0 else math.nan, t, p))
    tab = pd.DataFrame(rows, columns=["factor", "effect", "coefficient", "ss", "contribution_pct", "t", "p"]
                       ).set_index("factor")
    tab.insert(4, "rank", tab["ss"].rank(ascending=False, method="min").astype(int))
    tab["significant"] = tab["p"] < alpha
    sig = tab[tab["significant"]].sort_values("rank").index.tolist()
    # PBResult's t-critical line uses 2·sqrt(MS/N) as the effect SE; for a DSD the SE of a main effect is
    # 2·sqrt(MS/(N−1)) (the centre run has x = 0), so n_runs is stored as N − 1 for the plot.
    return PBResult(table=tab, error_source="residual of the main-effects fit", error_df=int(df_e), ms_error=ms_e,
                    alpha=alpha, significant=sig, total_ss=total, n_runs=len(y) - 1)


def run_pb(study: Study, run: RunFn, design: str = "pb", replicates: int = 1, alpha: float = 0.05,
           ranges: dict | None = None, x0_from_scan: bool = False) -> dict:
    """Screening of X0–X6 (coded −1/+1 = low/high): run, then effects, SS, contribution %, rank, t, p, Pareto chart.

    PB12 / foldover: error from the dummy (unused) columns, pooled with pure error of replicates when `replicates`
    > 1 (calib.screening.analyze_pb; which one is stated in `error_source`). DSD: residual of the main-effects fit.
    """
    t0 = time.perf_counter()
    if replicates < 1:
        raise UserError(f"run-pb: --replicates must be ≥ 1, got {replicates}")
    rng = dict(ranges or study_ranges(study))
    notes = []
    if x0_from_scan:
        sc = read_stage(study, "scan", "run-pb --x0-from-scan")
        if sc.get("suggested_low_J_m3") is None:
            raise UserError("run-pb: the cohesion scan suggested no X0 range (no scan point gave a pile); "
                            "re-run `snowcal scan-cohesion` with another --low-J-m3/--high-J-m3")
        rng["X0"] = (sc["suggested_low_J_m3"], sc["suggested_high_J_m3"])
        notes.append(f"X0 range {rng['X0'][0]:.4g}–{rng['X0'][1]:.4g} J/m3 taken from the cohesion scan")
    for k, (lo, hi) in rng.items():
        if not lo < hi:
            raise UserError(f"run-pb: {k} low {lo:g} must be below high {hi:g}")
    out = _fresh(study, "pb")
    factors = list(PARAM_KEYS)
    coded = _screen_design(design)
    actual = D.to_actual(coded, rng)
    specs, extra = _row_specs(study, actual, "run", coded["std_order"], replicates)
    results = run(specs, f"run-pb ({design}, {len(specs)} piles)")
    table = _run_rows(results, extra)
    table.to_csv(out / "runs.csv", index=False)
    design_out = coded.copy()
    for f in factors:
        design_out[f"{f}{PARAMETERS[f][1]}"] = actual[f]
    design_out.to_csv(out / "design.csv", index=False)
    _refuse_failed("run-pb", table, out, len(table),
                   "narrow the ranges in the study file (for X0 run `snowcal scan-cohesion` and use its suggestion, "
                   "or `run-pb --x0-from-scan`)")
    dummies = D.dummy_columns(coded) if design != "dsd" else []
    data = pd.concat([coded.loc[coded.index.repeat(replicates)].reset_index(drop=True),
                      table[["run", "replicate", "angle_deg"]]], axis=1)
    data.to_csv(out / "data.csv", index=False)
    if design == "dsd":
        res = _analyze_dsd(data, "angle_deg", factors, alpha)
    else:
        from calib.stats.screening import analyze_pb

        res = analyze_pb(data, "angle_deg", factors, dummies=dummies, alpha=alpha)
    eff = res.table.copy()
    eff.insert(0, "parameter", [PARAMETERS[f][0] for f in eff.index])
    eff.index.name = "factor"
    eff.to_csv(out / "effects.csv")
    from calib.viz.plots_stats import pareto_effects

    pareto_effects(res, out / "pareto.png", title=f"{design.upper()} effects on the angle of repose (°)")
    _plot_main_effects(data, factors, out / "main_effects.png")
    y = data["angle_deg"].to_numpy(float)
    summary = {
        "stage": "pb", "design": design, "n_design_runs": len(coded), "replicates": replicates,
        "factors": factors, "ranges": {k: list(v) for k, v in rng.items()}, "response": "angle_deg",
        "error_source": res.error_source, "error_df": res.error_df, "ms_error": res.ms_error, "alpha": alpha,
        "significant": res.significant, "effects": res.effects(),
        "contribution_pct": eff["contribution_pct"].to_dict(), "rank": eff["rank"].to_dict(),
        "p": eff["p"].to_dict(), "mean_angle_deg": float(y.mean()), "min_angle_deg": float(y.min()),
        "max_angle_deg": float(y.max()), "target_deg": study.target["angle_deg"], "notes": notes,
        "resolution_note": ("PB12 is resolution III: every two-factor interaction is partially aliased (±1/3) with "
                            "the main effects of the other factors; use --design foldover to clear main effects "
                            "of two-factor interactions") if design == "pb" else "",
        "plots": ["pareto.png", "main_effects.png"], **_accounting(results, t0)}
    write_json(out / "stage.json", summary)
    return summary


def _plot_main_effects(data, factors, path):
    from calib.viz.plots_stats import _save, plt

    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, f in enumerate(factors):
        lo = data.loc[data[f] < 0, "angle_deg"].mean()
        hi = data.loc[data[f] > 0, "angle_deg"].mean()
        ax.plot([3 * i, 3 * i + 2], [lo, hi], "o-", c="tab:blue")
    ax.axhline(data["angle_deg"].mean(), ls=":", c="k", lw=1)
    ax.set_xticks([3 * i + 1 for i in range(len(factors))], factors)
    ax.set_ylabel("mean angle at −1 / +1 (°)")
    ax.set_title("Main effects (low → high)")
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------- 3. steepest ascent

def run_ascent(study: Study, run: RunFn, steps: int = 6, start: str = "edge", replicates: int = 1,
               factors: list[str] | None = None, max_factors: int = 4) -> dict:
    """Steepest ascent over the PB-significant factors toward the target; the best step's neighbours become the
    CCD low/high (written to results/ascent/ccd_ranges.json)."""
    t0 = time.perf_counter()
    pb = read_stage(study, "pb", "ascent")
    target = study.target["angle_deg"]
    ranges = {k: tuple(v) for k, v in pb["ranges"].items()}
    warnings = []
    if factors:
        bad = [f for f in factors if f not in PARAM_KEYS]
        if bad:
            raise UserError(f"ascent: --factors {', '.join(bad)} unknown (known: {', '.join(PARAM_KEYS)})")
        chosen = list(factors)
        warnings.append(f"factors chosen by the user: {', '.join(chosen)}")
    else:
        chosen = list(pb["significant"])
        by_rank = sorted(PARAM_KEYS, key=lambda f: pb["rank"][f])
        if len(chosen) < 2:
            extra = [f for f in by_rank if f not in chosen][:2 - len(chosen)]
            warnings.append(f"only {len(chosen)} factor(s) significant at α = {pb['alpha']} "
                            f"({pb['error_source']} error); added {', '.join(extra)} by contribution so the CCD "
                            "has at least 2 factors — consider more PB replicates or a foldover")
            chosen += extra
        if len(chosen) > max_factors:
            dropped = chosen[max_factors:]
            chosen = chosen[:max_factors]
            warnings.append(f"{len(pb['significant'])} significant factors; kept the {max_factors} with the largest "
                            f"contribution, {', '.join(dropped)} held at the middle level (--max-factors)")
    if len(chosen) < 2:
        raise UserError("ascent: the CCD needs at least 2 factors; give --factors X0,X2,...")
    effects = {f: pb["effects"][f] for f in chosen}
    if all(e == 0 for e in effects.values()):
        raise UserError("ascent: every chosen factor has zero effect; the screening found no direction")
    current = pb["mean_angle_deg"]
    out = _fresh(study, "ascent")
    path = D.ascent_path(effects, current, target, ranges, steps=steps, start=start)
    specs, extra = _row_specs(study, path, "step", path["step"], replicates)
    results = run(specs, f"ascent ({len(specs)} piles)")
    table = _run_rows(results, extra)
    table.to_csv(out / "runs.csv", index=False)
    agg = table.groupby("step").agg(angle_deg=("angle_deg", "mean"), angle_sd_deg=("angle_deg", "std"),
                                    n_ok=("angle_deg", lambda a: int(a.notna().sum())), n=("status", "size"),
                                    statuses=("status", lambda s: ",".join(sorted(set(s)))),
                                    reasons=("reason", lambda s: " | ".join(x for x in s if x)))
    steps_df = path.copy()
    steps_df = steps_df.merge(agg, left_on="step", right_index=True)
    steps_df.to_csv(out / "path.csv", index=False)
    y = steps_df["angle_deg"].to_numpy(float)
    if not np.isfinite(y).any():
        raise UserError(f"ascent: no step gave a pile with an angle — {_failure_text(table, 'step')}; "
                        f"narrow the ranges or run `snowcal scan-cohesion` (runs in {out / 'runs.csv'})")
    failed_steps = [int(s) for s, v in zip(steps_df["step"], y) if not np.isfinite(v)]
    if failed_steps:
        warnings.append(f"steps {failed_steps} gave no angle ({_failure_text(table[table['step'].isin(failed_steps)], 'step')}); "
                        "they are shown but not chosen")
    pick = D.pick_ccd_ranges(path, y, target)
    warnings += pick["warnings"]
    b = pick["best_step"] - 1
    # a neighbour that failed would put CCD corners on the cliff: pull that side halfway to the best step
    ccd_ranges = {}
    for f in chosen:
        lo_i, hi_i = max(b - 1, 0), min(b + 1, len(path) - 1)
        a, c = float(path.iloc[lo_i][f]), float(path.iloc[hi_i][f])
        best_v = float(path.iloc[b][f])
        for idx in (lo_i, hi_i):
            if not np.isfinite(y[idx]) and idx != b:
                other = float(path.iloc[idx][f])
                half = (other + best_v) / 2
                if idx == lo_i:
                    a = half
                else:
                    c = half
                if f == chosen[0]:
                    warnings.append(f"step {idx + 1} next to the best step failed; its side of the CCD range was "
                                    "pulled halfway to the best step")
        if a == c:  # best step at an end with both neighbours equal: span the neighbouring step
            a, c = float(path.iloc[max(b - 1, 0)][f]), float(path.iloc[min(b + 1, len(path) - 1)][f])
        ccd_ranges[f] = (min(a, c), max(a, c))
    fixed = {f: float(v) for f, v in mid(ranges).items() if f not in chosen}
    ccd = {"factors": chosen, "ranges": {f: list(v) for f, v in ccd_ranges.items()}, "fixed": fixed,
           "best_step": pick["best_step"], "centre": {f: pick["centre"][f] for f in chosen},
           "best_angle_deg": float(y[b]), "target_deg": target}
    write_json(out / "ccd_ranges.json", ccd)
    _plot_ascent(steps_df, table, target, out / "ascent.png", pick["best_step"])
    summary = {"stage": "ascent", "factors": chosen, "effects": effects, "current_angle_deg": current,
               "direction": {f: int(np.sign(e) * (np.sign(target - current) or 1)) for f, e in effects.items()},
               "steps": steps, "start": start, "replicates": replicates, "target_deg": target,
               "best_step": pick["best_step"], "best_angle_deg": float(y[b]), "ccd": ccd, "warnings": warnings,
               "plots": ["ascent.png"], **_accounting(results, t0)}
    write_json(out / "stage.json", summary)
    return summary


def _plot_ascent(steps_df, table, target, path, best):
    from calib.viz.plots_stats import _save, plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ok = table[table["angle_deg"].notna()]
    ax.scatter(ok["step"], ok["angle_deg"], s=12, c="0.6", label="piles")
    ax.plot(steps_df["step"], steps_df["angle_deg"], "o-", c="tab:blue", label="mean angle")
    bad = steps_df[steps_df["angle_deg"].isna()]
    if len(bad):
        ax.scatter(bad["step"], np.full(len(bad), np.nanmin(steps_df["angle_deg"])), marker="x", c="red", s=60,
                   label="no angle (failed)")
    ax.axhline(target, ls="--", c="red", lw=1, label=f"target {target:g}°")
    ax.axvspan(max(best - 1, 1), min(best + 1, steps_df["step"].max()), color="tab:green", alpha=0.12,
               label="CCD range")
    ax.set_xlabel("ascent step")
    ax.set_ylabel("angle of repose (°)")
    ax.set_title("Steepest ascent")
    ax.legend(fontsize=7)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------- 4. CCD + outliers

def run_ccd(study: Study, run: RunFn, centre: int = 14, alpha: str | float = "rotatable", bounds: str = "refuse",
            outlier_rule: str = "paper", max_rounds: int = 3, drop_failed: bool = False,
            seed_order: int | None = None) -> dict:
    """CCD over the ascent factors, quadratic fit with ANOVA, and the paper's outlier iteration with re-runs.

    Centre runs are distinct piles (replicate index 0, 1, … → their own seeds). Each outlier round re-runs the
    flagged rows with the next replicate index (new seeds), averages, refits (WLS, weight = replicates), until
    nothing is flagged or `max_rounds` re-run rounds. Every group's data, equation and Q–Q plot are kept.
    """
    from calib.stats.outliers import iterate_outliers, paper_rule, studentized_outliers
    from calib.viz.plots_stats import contour_plots, qq_plot

    t0 = time.perf_counter()
    asc = read_stage(study, "ascent", "run-ccd")
    cr = json.loads((results_dir(study, "ascent") / "ccd_ranges.json").read_text())
    factors = cr["factors"]
    ranges = {f: tuple(cr["ranges"][f]) for f in factors}
    fixed = cr["fixed"]
    target = study.target["angle_deg"]
    if outlier_rule not in ("paper", "studentized"):
        raise UserError(f"--outlier-rule {outlier_rule}: use paper or studentized")
    if max_rounds < 0:
        raise UserError(f"--max-rounds must be ≥ 0, got {max_rounds}")
    a_val = D.ccd_alpha(len(factors), alpha, centre)
    coded = D.central_composite(factors, n_centre=centre, alpha=alpha, seed=seed_order)
    actual = D.to_actual(coded, ranges)
    actual, bwarn = D.check_bounds(actual, {f: PHYSICAL_BOUNDS[f] for f in factors}, mode=bounds)
    if bwarn:  # clipped: the coded design follows the clipped actual values
        coded = D.to_coded(actual, ranges)
    out = _fresh(study, "ccd")
    for old in out.glob("group*"):
        old.unlink()
    # replicate index per row: identical settings (the centre runs) get 0, 1, 2, … so each is its own pile
    keys = coded[factors].round(9).apply(tuple, axis=1)
    rep0 = keys.groupby(keys).cumcount().to_numpy()
    # re-runs take the next unused replicate index of their settings group (a re-run centre row must not reuse
    # the seeds, hence the cached pile, of another centre row)
    group_of = keys.to_numpy()
    next_rep = keys.groupby(keys).size().astype(int).to_dict()
    def spec_for(i, rep):
        vals = {**fixed, **{f: float(actual.iloc[i][f]) for f in factors}}
        return make_spec(study, all_values(study, vals), replicate=int(rep))

    specs = [spec_for(i, rep0[i]) for i in range(len(coded))]
    extra = [{"row": i + 1, "std_order": int(coded.iloc[i]["std_order"]), "point_type": coded.iloc[i]["point_type"],
              "replicate": int(rep0[i]), "round": 0} for i in range(len(coded))]
    results = run(specs, f"run-ccd ({len(specs)} piles)")
    table = _run_rows(results, extra)
    design_out = coded.copy()
    for f in factors:
        design_out[f"{f}{PARAMETERS[f][1]}"] = actual[f]
    design_out.to_csv(out / "design.csv", index=False)
    ok_mask = table["angle_deg"].notna().to_numpy()
    dropped = []
    if not ok_mask.all():
        if not drop_failed:
            table.to_csv(out / "runs.csv", index=False)
            _refuse_failed("run-ccd", table, out, len(table),
                           "narrow the ascent ranges (fewer/closer steps), use --alpha face, or pass --drop-failed "
                           "to fit without them", label="row")
        dropped = table.loc[~ok_mask, ["row", "point_type", "status", "reason"]].to_dict("records")
    keep = np.flatnonzero(ok_mask)
    data = coded.iloc[keep][factors].reset_index(drop=True).copy()
    data["angle_deg"] = table["angle_deg"].to_numpy(float)[keep]
    data["n_rep"] = 1.0
    data["row"] = keep + 1
    data["point_type"] = coded["point_type"].to_numpy()[keep]
    from calib.stats.rsm import n_params

    if len(data) < n_params(len(factors)) + 1:
        table.to_csv(out / "runs.csv", index=False)
        raise UserError(f"run-ccd: only {len(data)} of {len(table)} piles have an angle, too few to fit the quadratic "
                        f"in {len(factors)} factors (need {n_params(len(factors)) + 1}); failed: "
                        f"{_failure_text(table, 'row')}")
    rerun_log: list[RunResult] = []
    rerun_extra: list[dict] = []
    round_no = [0]

    def rerun(rows: pd.DataFrame):
        round_no[0] += 1
        specs_r, meta = [], []
        for pos, r in rows.iterrows():
            i = int(r["row"]) - 1
            rep = next_rep[group_of[i]]
            next_rep[group_of[i]] += 1
            specs_r.append(spec_for(i, rep))
            meta.append({"row": i + 1, "std_order": int(coded.iloc[i]["std_order"]),
                         "point_type": coded.iloc[i]["point_type"], "replicate": rep, "round": round_no[0]})
        res = run(specs_r, f"run-ccd outlier round {round_no[0]} ({len(specs_r)} piles)")
        rerun_log.extend(res)
        rerun_extra.extend(meta)
        return [[_angle(x)] if math.isfinite(_angle(x)) else [] for x in res]

    rounds = iterate_outliers(data, factors, "angle_deg", rerun=rerun if max_rounds > 0 else None,
                              max_reruns=max_rounds, rule=outlier_rule, weighted=True, replicates="n_rep")
    table = pd.concat([table, _run_rows(rerun_log, rerun_extra)], ignore_index=True)
    table.to_csv(out / "runs.csv", index=False)
    # groups 1..n: data, equation, both outlier statistics, Q–Q plot (flags of the active rule in red)
    groups, wide = [], data[["row", "point_type", *factors]].copy()
    for rd in rounds:
        m = rd.model
        qq = paper_rule(m.resid_)
        st = studentized_outliers(m)
        active = qq if outlier_rule == "paper" else dataclasses.replace(qq, flags=st.flags)
        g = rd.group
        d = rd.data.copy()
        d["fitted_deg"] = m.fitted_
        d["residual_deg"] = m.resid_
        d["studentized_t"] = st.t
        d["flag_paper"] = qq.flags
        d["flag_studentized"] = st.flags
        d.to_csv(out / f"group{g}_data.csv", index=False)
        qq_plot(active, out / f"group{g}_qq.png",
                title=f"Group {g}: Q–Q of residuals ({outlier_rule} rule flags in red)")
        wide[f"theta{g}_deg"] = rd.data["angle_deg"].to_numpy()
        wide[f"n_rep{g}"] = rd.data["n_rep"].to_numpy()
        groups.append({"group": g, "equation": rd.equation, "coefficients": rd.coefficients, "stats": rd.stats,
                       "flagged_rows": [int(rd.data.iloc[i]["row"]) for i in rd.flagged],
                       "paper_rule_rows": [int(d.iloc[i]["row"]) for i in qq.flagged],
                       "paper_threshold_deg": qq.threshold,
                       "studentized_rows": [int(d.iloc[i]["row"]) for i in st.flagged],
                       "studentized_bound": st.bound, "max_abs_studentized_t": float(np.max(np.abs(st.t))),
                       "qq_plot": f"group{g}_qq.png", "n_piles": float(rd.data["n_rep"].sum())})
    wide.to_csv(out / "groups.csv", index=False)
    final = rounds[-1]
    model = final.model
    final.data.to_csv(out / "final_data.csv", index=False)
    s = model.summary_dict(ranges, "angle_deg")
    an = model.anova()
    an.index.name = "source"
    an.to_csv(out / "anova.csv")
    coef = pd.DataFrame({"term": model.term_names, "coded": model.coef_, "std_error": model.bse()})
    act = model.actual_coefficients(ranges)
    coef["actual_term"] = list(act.keys())
    coef["actual"] = list(act.values())
    coef.to_csv(out / "coefficients.csv", index=False)
    contour_plots(model, out / "contours.png", ranges=ranges, target=target)
    stopped = ("no outliers flagged" if not final.flagged else
               f"stopped at the cap of {max_rounds} re-run round(s) with rows "
               f"{[int(final.data.iloc[i]['row']) for i in final.flagged]} still flagged")
    summary = {"stage": "ccd", "factors": factors, "letters": model.letters, "ranges": {f: list(v) for f, v in ranges.items()},
               "fixed": fixed, "alpha": alpha, "alpha_value": a_val, "centre": centre,
               "n_design_runs": len(coded), "bounds_mode": bounds, "bounds_warnings": bwarn,
               "dropped_failed_runs": dropped, "outlier_rule": outlier_rule, "max_rounds": max_rounds,
               "outlier_stop": stopped, "groups": groups, "model": s, "weights": "WLS, weight = replicates averaged",
               "target_deg": target, "observed_min_deg": float(np.min(final.data["angle_deg"])),
               "observed_max_deg": float(np.max(final.data["angle_deg"])),
               "outlier_note": ("the paper's Q–Q/KDE rule flags ≥1 point in ~99 % of clean datasets "
                                "(bench/outliers.md); the studentised/Bonferroni test (5 % nominal) is reported beside it"),
               "plots": ["contours.png"] + [g["qq_plot"] for g in groups], **_accounting(
                   list(results) + rerun_log, t0)}
    write_json(out / "stage.json", summary)
    return summary


def load_ccd_model(study: Study, needed_by: str = "optimize"):
    """Refit the final CCD group from results/ccd (stage independence: nothing pickled)."""
    from calib.stats.rsm import QuadraticRSM

    s = read_stage(study, "ccd", needed_by)
    d = pd.read_csv(results_dir(study, "ccd") / "final_data.csv")
    model = QuadraticRSM(s["factors"]).fit(d[s["factors"]], d["angle_deg"].to_numpy(float), d["n_rep"].to_numpy(float))
    return model, s, d


# ---------------------------------------------------------------------------------------------- 5. optimum + verify

def optimize(study: Study, run: RunFn | None, study_file: Path | None = None, verify: int = 3,
             method: str = "closest", alpha: float = 0.05, write_back: bool = True) -> dict:
    """Solve ŷ = target (closest to centre and desirability), sample the level set, verify with K piles,
    and write `[calibrated]` into the study file."""
    from scipy import stats as sps

    from calib.stats.optimize import check_target, closest_to_centre, desirability_optimum, level_set
    from calib.viz.plots_stats import level_set_plot

    t0 = time.perf_counter()
    model, s, d = load_ccd_model(study, "optimize")
    factors = s["factors"]
    ranges = {f: tuple(s["ranges"][f]) for f in factors}
    fixed = s["fixed"]
    target = study.target["angle_deg"]
    if method not in ("closest", "desirability"):
        raise UserError(f"--method {method}: use closest or desirability")
    out = _fresh(study, "optimize")
    try:
        check_target(model, target, observed=d["angle_deg"], response="angle of repose (°)")
    except UserError as err:
        raise UserError(f"optimize: {err}; then re-run `snowcal run-pb` … `run-ccd` (or choose the X0 range with "
                        "`snowcal scan-cohesion`)") from None
    closest = closest_to_centre(model, target, ranges=ranges)
    desir = desirability_optimum(model, target, ranges=ranges)
    chosen = closest if method == "closest" else desir
    ls = level_set(model, target, ranges=ranges, alpha=alpha)
    ext = ls.extents.copy()
    ext.index.name = "factor"
    ext.to_csv(out / "level_set_extents.csv")
    ls.points.to_csv(out / "level_set_points.csv", index=False)
    level_set_plot(ls, out / "level_set.png")
    x = np.array([[chosen.coded[f] for f in factors]])
    pi = model.predict_interval(x, alpha).iloc[0]
    values = all_values(study, {**fixed, **chosen.actual})
    solutions = pd.DataFrame([
        {"method": o.method, "predicted_deg": o.predicted, "distance_coded": o.distance,
         **{f"{f}_coded": o.coded[f] for f in factors}, **{f"{f}{PARAMETERS[f][1]}": o.actual[f] for f in factors}}
        for o in (closest, desir)])
    solutions.to_csv(out / "solutions.csv", index=False)
    verification = {"piles": 0}
    warnings = []
    results = []
    if verify > 0:
        if run is None:
            raise UserError("optimize: verification needs a runner")
        specs = [make_spec(study, values, replicate=r) for r in range(verify)]
        results = run(specs, f"optimize: verify ({verify} piles)")
        vt = _run_rows(results, [{"pile": i + 1, "replicate": i} for i in range(verify)])
        vt["left_minus_right_deg"] = vt["left_deg"] - vt["right_deg"]
        vt.to_csv(out / "verification.csv", index=False)
        a = vt["angle_deg"].dropna().to_numpy(float)
        n = len(a)
        failed = vt[vt["angle_deg"].isna()]
        if len(failed):
            warnings.append(f"{len(failed)} verification pile(s) gave no angle: {_failure_text(vt, 'pile')}")
        sem = float(a.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
        tcrit = float(sps.t.ppf(1 - alpha / 2, n - 1)) if n > 1 else math.nan
        verification = {
            "piles": verify, "n_ok": n, "mean_deg": float(a.mean()) if n else math.nan,
            "sd_deg": float(a.std(ddof=1)) if n > 1 else math.nan, "sem_deg": sem,
            "left_mean_deg": float(vt["left_deg"].mean()), "right_mean_deg": float(vt["right_deg"].mean()),
            "left_minus_right_deg": float(vt["left_minus_right_deg"].mean()),
            "error_deg": float(a.mean() - target) if n else math.nan,
            "error_ci95_deg": [float(a.mean() - target - tcrit * sem), float(a.mean() - target + tcrit * sem)]
            if n > 1 else None,
            "relative_error_pct": float(100 * (a.mean() - target) / target) if n else math.nan,
            "within_prediction_interval": bool(pi["lower"] <= a.mean() <= pi["upper"]) if n else None,
        }
        _plot_verify(vt, target, pi, study.target.get("sd_deg"), out / "verification.png")
        if n == 0:
            write_json(out / "partial.json", {"verification": verification, "values": values})
            raise UserError(f"optimize: none of the {verify} verification piles gave an angle — "
                            f"{_failure_text(vt, 'pile')}; the optimum lies on a cliff, narrow the ranges")
    written = None
    if write_back and study_file is not None:
        written = str(write_calibrated(study_file, values))
    ext_rows = {f: {c: float(v) for c, v in row.items()} for f, row in ext.iterrows()}
    summary = {"stage": "optimize", "target_deg": target, "method": method, "factors": factors,
               "solution": dataclasses.asdict(chosen), "closest_to_centre": dataclasses.asdict(closest),
               "desirability": dataclasses.asdict(desir), "predicted_deg": float(pi["mean"]),
               "prediction_interval_deg": [float(pi["lower"]), float(pi["upper"])], "pi_alpha": alpha,
               "level_set_extents": ext_rows, "level_set_points": len(ls.points), "band_points": len(ls.band),
               "calibrated": {f"{k}{PARAMETERS[k][1]}": v for k, v in values.items()},
               "fixed_at_middle": fixed, "verification": verification, "warnings": warnings,
               "study_file_written": written,
               "non_uniqueness_note": ("ŷ = target is a (k−1)-dimensional surface: every point of the level set "
                                       "predicts the target; the extents show how far each parameter can move"),
               "plots": ["level_set.png"] + (["verification.png"] if verify > 0 else []),
               **_accounting(results, t0)}
    write_json(out / "stage.json", summary)
    return summary


def _plot_verify(vt, target, pi, sd, path):
    from calib.viz.plots_stats import _save, plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    x = vt["pile"].to_numpy()
    ax.plot(x, vt["left_deg"], "v", c="tab:orange", label="left flank")
    ax.plot(x, vt["right_deg"], "^", c="tab:green", label="right flank")
    ax.plot(x, vt["angle_deg"], "o", c="tab:blue", ms=8, label="mean (left, right)")
    ax.axhline(target, ls="--", c="red", label=f"target {target:g}°")
    if sd:
        ax.axhspan(target - sd, target + sd, color="red", alpha=0.08, label=f"target ± SD {sd:g}°")
    ax.axhspan(pi["lower"], pi["upper"], color="tab:blue", alpha=0.1, label="95 % prediction interval")
    ax.set_xlabel("verification pile")
    ax.set_ylabel("angle of repose (°)")
    ax.set_xticks(x)
    ax.legend(fontsize=7)
    ax.set_title("Verification at the optimum")
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------- study file

def study_file(path) -> Path:
    p = Path(path)
    return p / "study.toml" if p.is_dir() else p


_TABLE = re.compile(r"^\s*\[", re.M)


def calibrated_toml(text: str, values: dict[str, float], note: str = "") -> str:
    """The study text with its `[calibrated]` table replaced (or appended); every other line kept verbatim."""
    lines = [f"[calibrated]"]
    if note:
        lines.append(f"# {note}")
    for k in PARAM_KEYS:
        if k in values:
            lines.append(f"{k}{PARAMETERS[k][1]} = {float(values[k])!r}")
    block = "\n".join(lines) + "\n"
    m = re.search(r"^\[calibrated\][^\n]*\n?", text, re.M)
    if m is None:
        sep = "" if text.endswith("\n\n") else ("\n" if text.endswith("\n") else "\n\n")
        return text + sep + block
    nxt = _TABLE.search(text, m.end())
    end = nxt.start() if nxt else len(text)
    # the user's comments inside the old table are kept (after the new keys); our own note is replaced
    kept = [ln for ln in text[m.end():end].splitlines()
            if ln.strip().startswith("#") and not ln.strip().startswith("# written by snowcal")]
    body = block + ("\n".join(kept) + "\n" if kept else "")
    tail = text[end:]
    return text[:m.start()] + body + ("\n" + tail if tail else "")


def write_calibrated(path, values: dict[str, float], by: str = "snowcal optimize") -> Path:
    """Write `[calibrated]` into the study file (validated before it replaces the file)."""
    from calib.model.study import parse

    p = study_file(path)
    text = p.read_text()
    new = calibrated_toml(text, values, note=f"written by {by} {time.strftime('%Y-%m-%d %H:%M')}")
    parse(new, str(p), p.resolve().parent)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(new)
    tmp.replace(p)
    return p


# ---------------------------------------------------------------------------------------------- 6. the whole route

def calibrate(study: Study, run: RunFn, study_path, scan: bool = False, scan_points: int = 7,
              design: str = "pb", pb_replicates: int = 1, steps: int = 6, ascent_replicates: int = 1,
              centre: int = 14, alpha: str | float = "rotatable", bounds: str = "refuse",
              outlier_rule: str = "paper", max_rounds: int = 3, verify: int = 3, drop_failed: bool = False,
              on_stage: Callable[[str, dict], None] | None = None) -> dict:
    """Chain scan (optional) → PB → ascent → CCD + outliers → optimize + verify; returns each stage's summary.

    Each stage writes its folder; a re-run reuses every cached pile, so an interrupted route resumes cheaply."""
    t0 = time.perf_counter()
    done = {}

    def note(name, s):
        done[name] = s
        if on_stage:
            on_stage(name, s)

    if scan:
        note("scan", scan_cohesion(study, run, points=scan_points))
    note("pb", run_pb(study, run, design=design, replicates=pb_replicates, x0_from_scan=scan))
    note("ascent", run_ascent(study, run, steps=steps, replicates=ascent_replicates))
    note("ccd", run_ccd(study, run, centre=centre, alpha=alpha, bounds=bounds, outlier_rule=outlier_rule,
                        max_rounds=max_rounds, drop_failed=drop_failed))
    note("optimize", optimize(study, run, study_file=study_file(study_path), verify=verify))
    total = {"stage": "calibrate", "stages": list(done), "wall_s": time.perf_counter() - t0,
             "dem_runs": sum(s.get("dem_runs", 0) for s in done.values()),
             "piles": sum(s.get("piles", 0) for s in done.values())}
    write_json(results_dir(study) / "calibrate.json", total)
    return {"summary": total, **done}
