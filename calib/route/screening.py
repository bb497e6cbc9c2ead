"""Stage 2, screening of X0–X6: a Plackett–Burman (or foldover, or definitive screening) design and its
effects."""

from __future__ import annotations

import time

import pandas as pd

from calib.errors import UserError
from calib.model.study import PARAM_KEYS, PARAMETERS, Study
from calib.route.results import ScreeningResult
from calib.route.stage import (
    RunFn,
    accounting,
    design_table,
    finish,
    fresh,
    read_stage,
    refuse_failed,
    row_specs,
    run_rows,
    study_ranges,
)
from calib.stats import design as D
from calib.stats.screening import PBResult, analyze_dsd, analyze_pb
from calib.viz.plots_route import main_effects_plot
from calib.viz.plots_stats import pareto_effects

PB_RESOLUTION_NOTE = (
    "PB12 is resolution III: every two-factor interaction is partially aliased (±1/3) with the "
    "main effects of the other factors; use --design foldover to clear main effects of "
    "two-factor interactions"
)


def run_pb(
    study: Study,
    run: RunFn,
    design: str = "pb",
    replicates: int = 1,
    alpha: float = 0.05,
    ranges: dict | None = None,
    x0_from_scan: bool = False,
) -> ScreeningResult:
    """Screening of X0–X6 (coded −1/+1 = low/high): run, then effects, SS, contribution %, rank, t, p, Pareto
    chart.

    PB12 / foldover: error from the dummy (unused) columns, pooled with pure error of replicates when
    `replicates` > 1 (calib.stats.screening.analyze_pb; which one is stated in `error_source`). DSD: residual
    of the main-effects fit (calib.stats.screening.analyze_dsd).
    """
    t0 = time.perf_counter()
    rng, notes = _ranges(study, replicates, ranges, x0_from_scan)
    out = fresh(study, "pb")
    factors = list(PARAM_KEYS)
    coded = D.screening_design(design, factors)
    actual = D.to_actual(coded, rng)
    specs, extra = row_specs(study, actual, "run", coded["std_order"], replicates)
    results = run(specs, f"run-pb ({design}, {len(specs)} piles)")
    table = run_rows(results, extra)
    table.to_csv(out / "runs.csv", index=False)
    design_table(coded, actual, factors).to_csv(out / "design.csv", index=False)
    refuse_failed(
        "run-pb",
        table,
        out,
        len(table),
        "narrow the ranges in the study file (for X0 run `snowcal scan-cohesion` and use its suggestion, "
        "or `run-pb --x0-from-scan`)",
    )
    data = pd.concat(
        [
            coded.loc[coded.index.repeat(replicates)].reset_index(drop=True),
            table[["run", "replicate", "angle_deg"]],
        ],
        axis=1,
    )
    data.to_csv(out / "data.csv", index=False)
    res = _analyse(design, coded, data, factors, alpha)
    eff = effects_table(res)
    eff.to_csv(out / "effects.csv")
    pareto_effects(res, out / "pareto.png", title=f"{design.upper()} effects on the angle of repose (°)")
    main_effects_plot(data, factors, out / "main_effects.png")
    y = data["angle_deg"].to_numpy(float)
    result = ScreeningResult(
        design=design,
        n_design_runs=len(coded),
        replicates=replicates,
        factors=factors,
        ranges={k: list(v) for k, v in rng.items()},
        response="angle_deg",
        error_source=res.error_source,
        error_df=res.error_df,
        ms_error=res.ms_error,
        alpha=alpha,
        significant=res.significant,
        effects=res.effects(),
        contribution_pct=eff["contribution_pct"].to_dict(),
        rank=eff["rank"].to_dict(),
        p=eff["p"].to_dict(),
        ss=eff["ss"].to_dict(),
        t=eff["t"].to_dict(),
        mean_angle_deg=float(y.mean()),
        min_angle_deg=float(y.min()),
        max_angle_deg=float(y.max()),
        target_deg=study.target["angle_deg"],
        notes=notes,
        resolution_note=PB_RESOLUTION_NOTE if design == "pb" else "",
        plots=["pareto.png", "main_effects.png"],
        **accounting(results, t0),
    )
    return finish(result, out)


def _ranges(study: Study, replicates: int, ranges: dict | None, x0_from_scan: bool):
    """The screening ranges (the study's, or given, X0 optionally from the scan) and notes on where they came
    from."""
    if replicates < 1:
        raise UserError(f"run-pb: --replicates must be ≥ 1, got {replicates}")
    rng = dict(ranges or study_ranges(study))
    notes = []
    if x0_from_scan:
        sc = read_stage(study, "scan", "run-pb --x0-from-scan")
        if sc.suggested_low_J_m3 is None:
            raise UserError(
                "run-pb: the cohesion scan suggested no X0 range (no scan point gave a pile); "
                "re-run `snowcal scan-cohesion` with another --low-J-m3/--high-J-m3"
            )
        rng["X0"] = (sc.suggested_low_J_m3, sc.suggested_high_J_m3)
        notes.append(f"X0 range {rng['X0'][0]:.4g}–{rng['X0'][1]:.4g} J/m3 taken from the cohesion scan")
    for k, (lo, hi) in rng.items():
        if not lo < hi:
            raise UserError(f"run-pb: {k} low {lo:g} must be below high {hi:g}")
    return rng, notes


def _analyse(
    design: str, coded: pd.DataFrame, data: pd.DataFrame, factors: list[str], alpha: float
) -> PBResult:
    if design == "dsd":
        return analyze_dsd(data, "angle_deg", factors, alpha)
    return analyze_pb(data, "angle_deg", factors, dummies=D.dummy_columns(coded), alpha=alpha)


def effects_table(res: PBResult) -> pd.DataFrame:
    """The effects table as written to effects.csv: one row per factor, its parameter name first."""
    eff = res.table.copy()
    eff.insert(0, "parameter", [PARAMETERS[f][0] for f in eff.index])
    eff.index.name = "factor"
    return eff
