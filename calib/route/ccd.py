"""Stage 4, the central composite design: quadratic fit, ANOVA, the paper's outlier iteration with re-runs."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pandas as pd

from calib.errors import UserError
from calib.model.study import Study
from calib.route.results import CCDResult
from calib.route.stage import (
    RunFn,
    accounting,
    all_values,
    angle,
    design_table,
    failure_text,
    finish,
    fresh,
    read_stage,
    refuse_failed,
    results_dir,
    run_rows,
)
from calib.sim.runner import RunResult
from calib.sim.spec import RunSpec, make_spec
from calib.stats import design as D
from calib.stats.outliers import iterate_outliers, paper_rule, studentized_outliers
from calib.stats.rsm import QuadraticRSM, n_params
from calib.viz.plots_stats import contour_plots, qq_plot

# Physical bounds of each parameter, used to refuse or clip CCD axial points.
PHYSICAL_BOUNDS = {
    "X0": (0.0, math.inf),
    "X1": (1e-3, 1.0),
    "X2": (0.0, math.inf),
    "X3": (0.0, math.inf),
    "X4": (1e-3, 1.0),
    "X5": (0.0, math.inf),
    "X6": (0.0, math.inf),
}
OUTLIER_NOTE = (
    "the paper's Q–Q/KDE rule flags ≥1 point in ~99 % of clean datasets (bench/outliers.md); the "
    "studentised/Bonferroni test (5 % nominal) is reported beside it"
)


class CCDPiles:
    """The piles of one CCD: a spec per design row and replicate index, and the re-runs of flagged rows.

    Rows with identical settings (the centre runs) get replicate indices 0, 1, 2, … so each is its own pile; a
    re-run takes the next unused index of its settings group, so it never reuses another row's seeds (or
    cache).
    """

    def __init__(
        self,
        study: Study,
        coded: pd.DataFrame,
        actual: pd.DataFrame,
        factors: list[str],
        fixed: dict,
        run: RunFn,
    ):
        self.study, self.coded, self.actual, self.factors, self.fixed, self.run = (
            study,
            coded,
            actual,
            factors,
            fixed,
            run,
        )
        keys = coded[factors].round(9).apply(tuple, axis=1)
        self.first_rep = keys.groupby(keys).cumcount().to_numpy()
        self.group_of = keys.to_numpy()
        self.next_rep = keys.groupby(keys).size().astype(int).to_dict()
        self.rounds = 0
        self.rerun_results: list[RunResult] = []
        self.rerun_rows: list[dict] = []

    def spec(self, i: int, rep: int) -> RunSpec:
        vals = {**self.fixed, **{f: float(self.actual.iloc[i][f]) for f in self.factors}}
        return make_spec(self.study, all_values(self.study, vals), replicate=int(rep))

    def meta(self, i: int, rep: int, round_no: int) -> dict:
        c = self.coded.iloc[i]
        return {
            "row": i + 1,
            "std_order": int(c["std_order"]),
            "point_type": c["point_type"],
            "replicate": int(rep),
            "round": round_no,
        }

    def design_run(self) -> tuple[list[RunResult], list[dict]]:
        n = len(self.coded)
        specs = [self.spec(i, self.first_rep[i]) for i in range(n)]
        return self.run(specs, f"run-ccd ({n} piles)"), [self.meta(i, self.first_rep[i], 0) for i in range(n)]

    def __call__(self, rows: pd.DataFrame) -> list[list[float]]:
        """The re-run callback of iterate_outliers: one new pile per flagged row, its angle (or none)."""
        self.rounds += 1
        specs, meta = [], []
        for _, r in rows.iterrows():
            i = int(r["row"]) - 1
            rep = self.next_rep[self.group_of[i]]
            self.next_rep[self.group_of[i]] += 1
            specs.append(self.spec(i, rep))
            meta.append(self.meta(i, rep, self.rounds))
        res = self.run(specs, f"run-ccd outlier round {self.rounds} ({len(specs)} piles)")
        self.rerun_results.extend(res)
        self.rerun_rows.extend(meta)
        return [[angle(x)] if math.isfinite(angle(x)) else [] for x in res]


def run_ccd(
    study: Study,
    run: RunFn,
    centre: int = 14,
    alpha: str | float = "rotatable",
    bounds: str = "refuse",
    outlier_rule: str = "paper",
    max_rounds: int = 3,
    drop_failed: bool = False,
    seed_order: int | None = None,
) -> CCDResult:
    """CCD over the ascent factors, quadratic fit with ANOVA, and the paper's outlier iteration with re-runs.

    Centre runs are distinct piles (replicate index 0, 1, … → their own seeds). Each outlier round re-runs the
    flagged rows with the next replicate index (new seeds), averages, refits (WLS, weight = replicates), until
    nothing is flagged or `max_rounds` re-run rounds. Every group's data, equation and Q–Q plot are kept.
    """
    t0 = time.perf_counter()
    setup = read_stage(study, "ascent", "run-ccd").ccd_setup()
    factors = list(setup.factors)
    ranges = {f: tuple(setup.ranges[f]) for f in factors}
    fixed = setup.fixed
    target = study.target["angle_deg"]
    _check(outlier_rule, max_rounds)
    a_val = D.ccd_alpha(len(factors), alpha, centre)
    coded = D.central_composite(factors, n_centre=centre, alpha=alpha, seed=seed_order)
    actual = D.to_actual(coded, ranges)
    actual, bwarn = D.check_bounds(actual, {f: PHYSICAL_BOUNDS[f] for f in factors}, mode=bounds)
    if bwarn:  # clipped: the coded design follows the clipped actual values
        coded = D.to_coded(actual, ranges)
    out = fresh(study, "ccd")
    piles = CCDPiles(study, coded, actual, factors, fixed, run)
    results, extra = piles.design_run()
    table = run_rows(results, extra)
    design_table(coded, actual, factors).to_csv(out / "design.csv", index=False)
    data, dropped = _fit_data(table, coded, factors, drop_failed, out)
    rounds = iterate_outliers(
        data,
        factors,
        "angle_deg",
        rerun=piles if max_rounds > 0 else None,
        max_reruns=max_rounds,
        rule=outlier_rule,
        weighted=True,
        replicates="n_rep",
    )
    table = pd.concat([table, run_rows(piles.rerun_results, piles.rerun_rows)], ignore_index=True)
    table.to_csv(out / "runs.csv", index=False)
    groups = _write_groups(rounds, data, factors, outlier_rule, out)
    final = rounds[-1]
    model = final.model
    final.data.to_csv(out / "final_data.csv", index=False)
    _write_model(model, ranges, out)
    contour_plots(model, out / "contours.png", ranges=ranges, target=target)
    stopped = (
        "no outliers flagged"
        if not final.flagged
        else f"stopped at the cap of {max_rounds} re-run round(s) with rows "
        f"{[int(final.data.iloc[i]['row']) for i in final.flagged]} still flagged"
    )
    result = CCDResult(
        factors=factors,
        letters=model.letters,
        ranges={f: list(v) for f, v in ranges.items()},
        fixed=fixed,
        alpha=alpha,
        alpha_value=a_val,
        centre=centre,
        n_design_runs=len(coded),
        bounds_mode=bounds,
        bounds_warnings=bwarn,
        dropped_failed_runs=dropped,
        outlier_rule=outlier_rule,
        max_rounds=max_rounds,
        outlier_stop=stopped,
        groups=groups,
        model=model.summary_dict(ranges, "angle_deg"),
        weights="WLS, weight = replicates averaged",
        target_deg=target,
        observed_min_deg=float(np.min(final.data["angle_deg"])),
        observed_max_deg=float(np.max(final.data["angle_deg"])),
        outlier_note=OUTLIER_NOTE,
        plots=["contours.png"] + [g["qq_plot"] for g in groups],
        **accounting(list(results) + piles.rerun_results, t0),
    )
    return finish(result, out)


def _check(outlier_rule: str, max_rounds: int) -> None:
    if outlier_rule not in ("paper", "studentized"):
        raise UserError(f"--outlier-rule {outlier_rule}: use paper or studentized")
    if max_rounds < 0:
        raise UserError(f"--max-rounds must be ≥ 0, got {max_rounds}")


def _fit_data(table: pd.DataFrame, coded: pd.DataFrame, factors: list[str], drop_failed: bool, out):
    """The rows the quadratic is fitted to (coded factors, angle, n_rep = 1, row, point type) and the dropped
    rows; refuses failed piles unless `drop_failed`, and too few piles for the quadratic always."""
    ok_mask = table["angle_deg"].notna().to_numpy()
    dropped = []
    if not ok_mask.all():
        if not drop_failed:
            table.to_csv(out / "runs.csv", index=False)
            refuse_failed(
                "run-ccd",
                table,
                out,
                len(table),
                "narrow the ascent ranges (fewer/closer steps), use --axial face, or pass --drop-failed "
                "to fit without them",
                label="row",
            )
        dropped = table.loc[~ok_mask, ["row", "point_type", "status", "reason"]].to_dict("records")
    keep = np.flatnonzero(ok_mask)
    data = coded.iloc[keep][factors].reset_index(drop=True).copy()
    data["angle_deg"] = table["angle_deg"].to_numpy(float)[keep]
    data["n_rep"] = 1.0
    data["row"] = keep + 1
    data["point_type"] = coded["point_type"].to_numpy()[keep]
    if len(data) < n_params(len(factors)) + 1:
        table.to_csv(out / "runs.csv", index=False)
        raise UserError(
            f"run-ccd: only {len(data)} of {len(table)} piles have an angle, too few to fit the quadratic "
            f"in {len(factors)} factors (need {n_params(len(factors)) + 1}); failed: "
            f"{failure_text(table, 'row')}"
        )
    return data, dropped


def _write_groups(rounds, data: pd.DataFrame, factors: list[str], outlier_rule: str, out) -> list[dict]:
    """Groups 1..n: data, equation, both outlier statistics, Q–Q plot (flags of the active rule in red)."""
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
        qq_plot(
            active,
            out / f"group{g}_qq.png",
            title=f"Group {g}: Q–Q of residuals ({outlier_rule} rule flags in red)",
        )
        wide[f"theta{g}_deg"] = rd.data["angle_deg"].to_numpy()
        wide[f"n_rep{g}"] = rd.data["n_rep"].to_numpy()
        groups.append(
            {
                "group": g,
                "equation": rd.equation,
                "coefficients": rd.coefficients,
                "stats": rd.stats,
                "flagged_rows": [int(rd.data.iloc[i]["row"]) for i in rd.flagged],
                "paper_rule_rows": [int(d.iloc[i]["row"]) for i in qq.flagged],
                "paper_threshold_deg": qq.threshold,
                "studentized_rows": [int(d.iloc[i]["row"]) for i in st.flagged],
                "studentized_bound": st.bound,
                "max_abs_studentized_t": float(np.max(np.abs(st.t))),
                "qq_plot": f"group{g}_qq.png",
                "n_piles": float(rd.data["n_rep"].sum()),
            }
        )
    wide.to_csv(out / "groups.csv", index=False)
    return groups


def _write_model(model: QuadraticRSM, ranges: dict, out) -> None:
    """anova.csv and coefficients.csv (coded and actual) of the final fit."""
    an = model.anova()
    an.index.name = "source"
    an.to_csv(out / "anova.csv")
    coef = pd.DataFrame({"term": model.term_names, "coded": model.coef_, "std_error": model.bse()})
    act = model.actual_coefficients(ranges)
    coef["actual_term"] = list(act.keys())
    coef["actual"] = list(act.values())
    coef.to_csv(out / "coefficients.csv", index=False)


def load_ccd_model(study: Study, needed_by: str = "optimize"):
    """Refit the final CCD group from results/ccd (stage independence: nothing pickled): model, result,
    data."""
    s = read_stage(study, "ccd", needed_by)
    d = pd.read_csv(results_dir(study, "ccd") / "final_data.csv")
    model = QuadraticRSM(s.factors).fit(
        d[s.factors], d["angle_deg"].to_numpy(float), d["n_rep"].to_numpy(float)
    )
    return model, s, d
