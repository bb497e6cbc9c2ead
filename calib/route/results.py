"""Result objects of the route's stages (ScanResult … SeekResult): what a stage found, nothing it did.

Each is a `calib.result.Result` whose `to_json()` is the stage's `stage.json` and whose `from_json()` reads
any stage.json this route ever wrote; `summary()` renders it as text and HTML.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

from calib.errors import UserError
from calib.fmt import fmt
from calib.jsonsafe import plain
from calib.result import ACCOUNTING, Result, Summary

__all__ = ["ACCOUNTING", "Summary", "StageResult", "RouteResult", "result_from_json"]


@dataclass(kw_only=True)
class StageResult(Result):
    """A route stage's result; its file is the stage folder's stage.json."""


def _view(cls, d: dict | None):
    """A typed, read-only view of a nested stage.json dict: its known keys, the others at their defaults
    (a stage.json of an older version, or a stage that verified nothing, lacks some)."""
    names = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in (d or {}).items() if k in names})


@dataclass(frozen=True)
class CCDSetup:
    """The CCD the ascent chose: factors, their (low, high) in actual units, the others' fixed values, the
    centre (best step) and its angle."""

    factors: list = field(default_factory=list)
    ranges: dict = field(default_factory=dict)
    fixed: dict = field(default_factory=dict)
    best_step: int | None = None
    centre: dict = field(default_factory=dict)
    best_angle_deg: float | None = None
    target_deg: float | None = None


@dataclass(frozen=True)
class ModelFit:
    """The headline statistics and equations of the CCD's final quadratic (None where a file lacks one)."""

    r2: float | None = None
    adj_r2: float | None = None
    pred_r2: float | None = None
    adeq_precision: float | None = None
    cv_pct: float | None = None
    std_dev: float | None = None
    model_p: float | None = None
    lack_of_fit_p: float | None = None
    coded_equation: str = ""
    actual_equation: str = ""


@dataclass(frozen=True)
class Verification:
    """Verification piles of a setting (optimum or seek): piles (0: none run), the ones with an angle, their
    mean, SD, SEM, flanks, error to the target with its 95 % interval, and the verdicts; None where the stage
    does not compute one."""

    piles: int = 0
    n_ok: int | None = None
    mean_deg: float | None = None
    sd_deg: float | None = None
    sem_deg: float | None = None
    left_mean_deg: float | None = None
    right_mean_deg: float | None = None
    left_minus_right_deg: float | None = None
    error_deg: float | None = None
    error_ci95_deg: list | None = None
    relative_error_pct: float | None = None
    within_prediction_interval: bool | None = None
    band_deg: list | None = None
    within_band: bool | None = None
    ci95_deg: list | None = None
    half_width_deg: float | None = None
    covers_target: bool | None = None


# ---------------------------------------------------------------------------------------------- stages


@dataclass(kw_only=True)
class ScanResult(StageResult):
    """1-D cohesion scan. low_J_m3/high_J_m3: scanned X0 range; points, replicates; suggested_low_J_m3 /
    suggested_high_J_m3: the longest all-ok block pulled off the cliffs (None if no point gave a pile);
    cliffs: {'low_side', 'high_side'} failure status beside the range; steepest_change: {'between_J_m3',
    'jump_deg'} or None; study_range_J_m3: the study's X0 [low, high]; target_deg."""

    STAGE: ClassVar[str] = "scan"
    parameter: str = "X0"
    unit: str = "J/m3"
    low_J_m3: float
    high_J_m3: float
    points: int
    replicates: int = 1
    suggested_low_J_m3: float | None = None
    suggested_high_J_m3: float | None = None
    cliffs: dict = field(default_factory=lambda: {"low_side": None, "high_side": None})
    steepest_change: dict | None = None
    study_range_J_m3: list = field(default_factory=list)
    target_deg: float = math.nan

    def summary(self) -> Summary:
        s = Summary(
            f"cohesion scan X0 {self.low_J_m3:.4g}–{self.high_J_m3:.4g} J/m3, {self.points} points: "
            f"{self.accounting_text()}"
        )
        c = self.cliffs
        s.line(
            f"below the range: {c.get('low_side') or 'no failures'}; "
            f"above: {c.get('high_side') or 'no failures'}"
        )
        if self.steepest_change:
            sc = self.steepest_change
            s.line(
                f"steepest change {sc['jump_deg']:.1f} deg between {sc['between_J_m3'][0]:.4g} and "
                f"{sc['between_J_m3'][1]:.4g} J/m3"
            )
        if self.suggested_low_J_m3 is not None:
            lo, hi = self.study_range_J_m3 or [math.nan, math.nan]
            s.line(
                f"suggested X0 range: low_J_m3 = {self.suggested_low_J_m3:.4g}, high_J_m3 = "
                f"{self.suggested_high_J_m3:.4g} (study: {lo:.4g}–{hi:.4g})"
            )
        return self._warnings(s)


@dataclass(kw_only=True)
class ScreeningResult(StageResult):
    """Screening of X0–X6. design: pb | foldover | dsd; n_design_runs, replicates; factors; ranges:
    {factor: [low, high]} (coded −1/+1); error_source, error_df, ms_error; alpha; significant: factors by
    rank; effects / contribution_pct / rank / p / ss / t: {factor: value}; mean/min/max_angle_deg;
    target_deg; notes; resolution_note."""

    STAGE: ClassVar[str] = "pb"
    design: str
    n_design_runs: int
    replicates: int = 1
    factors: list[str]
    ranges: dict
    response: str = "angle_deg"
    error_source: str
    error_df: int
    ms_error: float | None = None
    alpha: float = 0.05
    significant: list[str] = field(default_factory=list)
    effects: dict = field(default_factory=dict)
    contribution_pct: dict = field(default_factory=dict)
    rank: dict = field(default_factory=dict)
    p: dict = field(default_factory=dict)
    ss: dict = field(default_factory=dict)
    t: dict = field(default_factory=dict)
    mean_angle_deg: float = math.nan
    min_angle_deg: float = math.nan
    max_angle_deg: float = math.nan
    target_deg: float = math.nan
    notes: list[str] = field(default_factory=list)
    resolution_note: str = ""

    def summary(self) -> Summary:
        s = Summary(
            f"screening ({self.design}, {self.n_design_runs} runs x {self.replicates}): "
            f"{self.accounting_text()}"
        )
        rows = []
        for f in sorted(self.effects, key=lambda f: self.rank.get(f, 99)):
            ss = self.ss.get(f)
            rows.append(
                [
                    f,
                    fmt(self.effects[f], 3),
                    "-" if ss is None else f"{ss:.3g}",
                    fmt(self.contribution_pct.get(f), 1),
                    str(self.rank.get(f, "-")),
                    fmt(self.t.get(f), 2),
                    fmt(self.p.get(f), 4),
                    "*" if f in self.significant else "",
                ]
            )
        s.table(["factor", "effect", "SS", "contrib%", "rank", "t", "p", ""], rows)
        s.line(
            f"error: {self.error_source} ({self.error_df} df); significant at α={self.alpha}: "
            f"{', '.join(self.significant) or 'none'}"
        )
        for n in self.notes:
            s.line(f"note: {n}")
        if self.resolution_note:
            s.line(f"note: {self.resolution_note}")
        return self._warnings(s)


@dataclass(kw_only=True)
class AscentResult(StageResult):
    """Steepest ascent. factors; effects: {factor: PB effect}; current_angle_deg: the PB mean; direction:
    {factor: ±1}; steps, start, replicates; target_deg; best_step, best_angle_deg; ccd: the CCD setup
    {'factors', 'ranges', 'fixed', 'best_step', 'centre', 'best_angle_deg', 'target_deg'}; path: one dict
    per step (step, factor values, angle_deg, statuses; empty in stage.json files written before it);
    beyond: steps allowed past the screening box, steps_past_box: how many ran (path has steps + those)."""

    STAGE: ClassVar[str] = "ascent"
    factors: list[str]
    effects: dict
    current_angle_deg: float
    direction: dict
    steps: int
    beyond: int = 0
    steps_past_box: int = 0
    start: str = "edge"
    replicates: int = 1
    target_deg: float = math.nan
    best_step: int
    best_angle_deg: float
    ccd: dict
    path: list[dict] = field(default_factory=list)

    def summary(self) -> Summary:
        s = Summary(
            f"steepest ascent over {', '.join(self.factors)} from {self.current_angle_deg:.2f} deg toward "
            f"{self.target_deg:g} deg: {self.accounting_text()}"
        )
        for r in self.path:
            vals = "  ".join(f"{f}={r[f]:.4g}" for f in self.factors)
            s.line(
                f"step {int(r['step'])}: {vals}  angle {fmt(r.get('angle_deg'))} deg  "
                f"[{r.get('statuses', '')}]"
                f"{'  <- best' if int(r['step']) == self.best_step else ''}"
            )
        rng = ", ".join(f"{f} {lo:.4g}–{hi:.4g}" for f, (lo, hi) in self.ccd["ranges"].items())
        s.line(f"CCD ranges: {rng}")
        return self._warnings(s)

    def ccd_setup(self) -> CCDSetup:
        """The CCD this ascent chose (what `run_ccd` reads)."""
        return _view(CCDSetup, self.ccd)


@dataclass(kw_only=True)
class CCDResult(StageResult):
    """CCD + outlier iteration. factors, letters, ranges, fixed; alpha (as asked), alpha_value, centre,
    n_design_runs; bounds_mode, bounds_warnings; dropped_failed_runs: [{'row', 'point_type', 'status',
    'reason'}]; outlier_rule, max_rounds, outlier_stop; groups: one dict per outlier group (group, equation,
    stats, flagged_rows, studentized_rows, studentized_bound, qq_plot, …); model: the final fit's
    QuadraticRSM.summary_dict (r2, adj_r2, pred_r2, adeq_precision, cv_pct, model_p, lack_of_fit_p,
    coded_equation, actual_equation, anova, …); weights; target_deg; observed_min_deg/observed_max_deg."""

    STAGE: ClassVar[str] = "ccd"
    factors: list[str]
    letters: dict
    ranges: dict
    fixed: dict
    alpha: Any = "rotatable"
    alpha_value: float
    centre: int
    n_design_runs: int
    bounds_mode: str = "refuse"
    bounds_warnings: list[str] = field(default_factory=list)
    dropped_failed_runs: list[dict] = field(default_factory=list)
    outlier_rule: str = "paper"
    max_rounds: int = 3
    outlier_stop: str = ""
    groups: list[dict] = field(default_factory=list)
    model: dict
    weights: str = ""
    target_deg: float = math.nan
    observed_min_deg: float = math.nan
    observed_max_deg: float = math.nan
    outlier_note: str = ""

    def summary(self) -> Summary:
        m = self.fit()
        s = Summary(
            f"CCD over {', '.join(self.factors)} ({self.n_design_runs} runs, α = {self.alpha_value:.4g}, "
            f"{self.centre} centre): {self.accounting_text()}"
        )
        for w in self.bounds_warnings:
            s.line(f"warning: {w}")
        for d in self.dropped_failed_runs:
            s.line(f"dropped (--drop-failed) row {d['row']} {d['point_type']}: {d['status']}: {d['reason']}")
        for g in self.groups:
            s.line(
                f"group {g['group']}: R² {g['stats']['r2']:.3f}  {self.outlier_rule} rule flags rows "
                f"{g['flagged_rows'] or 'none'}; studentised (Bonferroni |t| > {g['studentized_bound']:.2f}) "
                f"rows {g['studentized_rows'] or 'none'}"
            )
        s.line(self.outlier_stop)
        s.line(
            f"final: R² {m.r2:.4f}  adj {m.adj_r2:.4f}  pred {fmt(m.pred_r2, 4)}  adeq precision "
            f"{m.adeq_precision:.3g}  CV {m.cv_pct:.3g} %  model p {m.model_p:.3g}  lack-of-fit p "
            f"{fmt(m.lack_of_fit_p, 3)}"
        )
        s.line(f"coded:  {m.coded_equation}")
        s.line(f"actual: {m.actual_equation}")
        return self._warnings(s)

    def fit(self) -> ModelFit:
        """The final quadratic's statistics and equations."""
        return _view(ModelFit, self.model)


@dataclass(kw_only=True)
class OptimumResult(StageResult):
    """Optimum + verification. target_deg, method, factors; solution / closest_to_centre / desirability:
    {'method', 'coded', 'actual', 'predicted', 'distance', …}; predicted_deg, prediction_interval_deg
    [lower, upper], pi_alpha; level_set_extents: {factor: {'level_min', 'level_max', 'level_min_actual', …}};
    level_set_points, band_points; calibrated: {'X0_J_m3': …, 'X1': …} all seven; fixed_at_middle;
    verification: {'piles', 'n_ok', 'mean_deg', 'sd_deg', 'sem_deg', 'left_mean_deg', 'right_mean_deg',
    'left_minus_right_deg', 'error_deg', 'error_ci95_deg', 'relative_error_pct',
    'within_prediction_interval', 'band_deg', 'within_band'} ({'piles': 0} without verification); band_deg is
    the band for the mean of the n_ok piles (σ²/K + se_fit²); study_file_written (path or None).
    target_reached False: the model cannot reach the target inside the box; solution is the nearest
    setting (method 'nearest_achievable'), there is no level set and nothing is written."""

    STAGE: ClassVar[str] = "optimize"
    target_deg: float
    method: str = "closest"
    target_reached: bool = True
    factors: list[str]
    solution: dict
    closest_to_centre: dict = field(default_factory=dict)
    desirability: dict = field(default_factory=dict)
    predicted_deg: float
    prediction_interval_deg: list
    pi_alpha: float = 0.05
    level_set_extents: dict = field(default_factory=dict)
    level_set_points: int = 0
    band_points: int = 0
    calibrated: dict
    fixed_at_middle: dict = field(default_factory=dict)
    verification: dict = field(default_factory=lambda: {"piles": 0})
    study_file_written: str | None = None
    non_uniqueness_note: str = ""

    def summary(self) -> Summary:
        lo, hi = self.prediction_interval_deg
        s = Summary(
            f"optimum for {self.target_deg:g} deg ({self.method}): predicted {self.predicted_deg:.2f} deg, "
            f"95 % PI {lo:.2f}–{hi:.2f}"
        )
        if not self.target_reached:  # why: in the warning below
            s.line(
                f"TARGET NOT REACHED: the prediction at the nearest setting is {self.predicted_deg:.2f} deg "
                f"({self.predicted_deg - self.target_deg:+.2f}); no level set"
            )
        else:
            s.line(
                "level set ŷ = target (actual units): "
                + "; ".join(
                    f"{f} {e['level_min_actual']:.4g}–{e['level_max_actual']:.4g} "
                    f"(PI band {e['band_min_actual']:.4g}–"
                    f"{e['band_max_actual']:.4g})"
                    for f, e in self.level_set_extents.items()
                )
            )
        v = self.verified()
        if v.piles:
            ci = v.error_ci95_deg
            s.line(
                f"verification: {v.n_ok}/{v.piles} piles, mean {fmt(v.mean_deg)} deg (left "
                f"{fmt(v.left_mean_deg)}, right {fmt(v.right_mean_deg)}, "
                f"L−R {fmt(v.left_minus_right_deg)}), "
                f"SEM {fmt(v.sem_deg)}, error {fmt(v.error_deg)} deg"
                + (f" (95 % CI {ci[0]:.2f} … {ci[1]:.2f})" if ci else "")
            )
            band = v.band_deg
            if band:
                s.line(
                    f"band for a mean of {v.n_ok} piles: {band[0]:.2f} … {band[1]:.2f} deg — the mean is "
                    + ("inside" if v.within_band else "OUTSIDE")
                )
        label = "calibrated" if self.target_reached else "nearest setting (not written)"
        s.line(f"{label}: " + ", ".join(f"{k}={val:.5g}" for k, val in self.calibrated.items()))
        if self.study_file_written:
            s.line(f"wrote [calibrated] to {self.study_file_written}")
        return self._warnings(s)

    def verified(self) -> Verification:
        """The verification piles at the chosen setting (piles 0: none were run)."""
        return _view(Verification, self.verification)


@dataclass(kw_only=True)
class SeekResult(StageResult):
    """The recommended route's one stage: seek one parameter's value whose piles reach the target.
    target_deg; parameter, unit; response: the pile's angle (sector_mean_deg: 8 exact views averaged;
    mean_deg: one camera view); first_box: [low, high] of the first design; value: the setting found (None
    when none); target_reached; outcome: reached | budget | stopped; stop_note: why it stopped early;
    verification: {piles, mean_deg, sd_deg, sem_deg, ci95_deg, half_width_deg, error_deg, covers_target}
    at `value`; tolerance_deg: the half-width asked for; budget: the pile budget; bounds: {lower, upper}
    the failed piles set (upper: lowest clogged value, None if none clogged); failed_piles: [{x, status,
    reason, phase}]; left_first_box; surrogate: the final local line (intercept, slope, pile SD, root and
    its SE); moves: [{to, why, ...}] in order; piles_for_1_deg / piles_for_tolerance: verification piles a
    1-deg / a tolerance_deg half-width would need at the measured SD; calibrated: all seven values with
    units (only when reached)."""

    STAGE: ClassVar[str] = "seek"
    target_deg: float
    parameter: str = "X0"
    response: str = "mean_deg"
    unit: str = "J_m3"
    first_box: list = field(default_factory=list)
    value: float | None = None
    target_reached: bool = False
    outcome: str = ""
    stop_note: str = ""
    verification: dict = field(default_factory=lambda: {"piles": 0})
    tolerance_deg: float = 2.0
    budget: int = 0
    bounds: dict = field(default_factory=dict)
    failed_piles: list = field(default_factory=list)
    left_first_box: bool = False
    surrogate: dict = field(default_factory=dict)
    moves: list = field(default_factory=list)
    piles_for_1_deg: int = 0
    piles_for_tolerance: int = 0
    calibrated: dict = field(default_factory=dict)
    study_file_written: str | None = None

    def summary(self) -> Summary:
        v = self.verified()
        name = f"{self.parameter} ({self.unit.replace('_', '/')})"
        head = "TARGET REACHED" if self.target_reached else "TARGET NOT REACHED"
        s = Summary(f"seek {self.target_deg:g} deg by {name}: {head}; {self.accounting_text()}")
        if self.value is not None:
            what = "value found" if self.target_reached else "last setting verified (not calibrated)"
            s.line(f"{what}: {self.parameter} = {self.value:.4g} {self.unit.replace('_', '/')}")
        if v.piles:
            ci = v.ci95_deg or [math.nan, math.nan]
            s.line(
                f"verification: {v.piles} fresh piles there, mean {fmt(v.mean_deg)} deg, 95 % CI "
                f"{fmt(ci[0])} … {fmt(ci[1])} (half-width {fmt(v.half_width_deg)}, asked "
                f"≤ {self.tolerance_deg:g}), SD {fmt(v.sd_deg)} deg; the CI "
                + ("covers" if v.covers_target else "does NOT cover")
                + " the target"
            )
        s.line(f"piles spent: {self.piles} of a budget of {self.budget}")
        if self.stop_note:
            s.line(f"stopped: {self.stop_note}")
        elif not self.target_reached:
            s.line("stopped: the pile budget was spent before the verification interval was narrow enough")
        b = self.bounds or {}
        if b.get("upper") is not None:
            s.line(f"piles clog at {self.parameter} = {b['upper']:.4g}: the search stays below it")
        if self.left_first_box:
            lo, hi = self.first_box
            s.line(f"the search left the first box {lo:.4g}..{hi:.4g} (physical bounds kept)")
        s.line(
            f"one target angle pins one parameter: {self.parameter} was calibrated, the other six stay at "
            "their study values"
        )
        if v.piles and self.piles_for_1_deg:
            s.line(
                f"more piles: the half-width falls as 1/√n, so at this SD a 1-deg interval needs about "
                f"{self.piles_for_1_deg} verification piles"
                + (
                    f" (a {self.tolerance_deg:g}-deg one {self.piles_for_tolerance})"
                    if self.piles_for_tolerance
                    else ""
                )
                + "; a larger apparatus (more grains across) lowers the pile SD itself"
            )
        if self.study_file_written:
            s.line(f"wrote [calibrated] to {self.study_file_written}")
        return self._warnings(s)

    def verified(self) -> Verification:
        """The verification piles at the value found (piles 0: none were run)."""
        return _view(Verification, self.verification)


@dataclass(kw_only=True)
class RouteResult(StageResult):
    """A whole route's totals, `results/calibrate.json`. route: 'seek', or '' for the paper's chain (whose
    file names no route); stages: the stages run, in order; target_reached: the seek route's verdict (its
    file records it; the paper's chain leaves it to optimize/stage.json, so it is None there); piles,
    dem_runs, wall_s: the whole route's. `stage_results` (not written) holds the stages' result objects of a
    route just run. The file keeps only these keys, in the order the routes write them."""

    STAGE: ClassVar[str] = "calibrate"
    route: str = ""
    stages: list[str] = field(default_factory=list)
    target_reached: bool | None = None
    stage_results: dict = field(default_factory=dict, repr=False, compare=False)

    def to_json(self) -> dict:
        d: dict[str, Any] = {"stage": self.STAGE}
        if self.route:
            d["route"] = self.route
        d.update(stages=self.stages, wall_s=self.wall_s, dem_runs=self.dem_runs, piles=self.piles)
        if self.target_reached is not None:
            d["target_reached"] = self.target_reached
        return plain({**d, **self.extra})

    def reached(self) -> bool:
        """Whether the route reached its target: its own verdict, else its optimum's (True when unknown)."""
        if self.target_reached is not None:
            return self.target_reached
        opt = self.stage_results.get("optimize")
        return True if opt is None else bool(opt.target_reached)

    def summary(self) -> Summary:
        if self.route == "seek":
            head = "route seek finished" + ("" if self.reached() else " WITHOUT reaching the target")
        else:
            head = "route finished" + (
                "" if self.reached() else " WITHOUT reaching the target (see optimize above)"
            )
        return Summary(f"{head}: {self.piles} piles ({self.dem_runs} new DEM runs) in {self.wall_s:.0f} s")


RESULTS: dict[str, type[StageResult]] = {
    c.STAGE: c
    for c in (ScanResult, ScreeningResult, AscentResult, CCDResult, OptimumResult, SeekResult, RouteResult)
}


def result_from_json(d: dict) -> StageResult:
    """Any stage's result from its stage.json dict (dispatch on 'stage')."""
    try:
        cls = RESULTS[d["stage"]]
    except KeyError:
        raise UserError(
            f"stage.json names no known stage ({d.get('stage')!r}); known: {', '.join(RESULTS)}"
        ) from None
    return cls.from_json(d)
