"""The recommended route, one stage: seek the parameter value whose piles reach the target angle; verify it.

One target angle pins one parameter (by default X0, the cohesion the screening always finds); the others stay
at their study values. Every pile joins one surrogate (a local weighted line in that parameter, rising with
it), whose root ŷ = target is the next setting. The search may leave the first box within physical bounds;
a clogged or run-off pile bounds it and is recorded, never given an angle. Verification piles with fresh
seeds are added at the root in batches until their 95 % t interval is narrow enough; if it excludes the
target, they join the surrogate and the root moves. A pile budget caps the whole.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from calib.errors import UserError
from calib.model.study import PARAMETERS, SEEKABLE, Study
from calib.model.studyfile import write_calibrated
from calib.route.ccd import PHYSICAL_BOUNDS
from calib.route.results import SeekResult
from calib.route.stage import RunFn, accounting, all_values, finish, fresh, run_rows, with_units
from calib.sim.spec import make_spec
from calib.stats.root1d import LocalLine, fit_local_line, piles_for_half_width, t_interval
from calib.viz.plots_route import seek_plot

LOWER_BOUND_STATUS = "run-off"  # too little cohesion: the grains leave the platform
UPPER_BOUND_STATUS = "clogged"  # too much: the funnel jams
RESPONSES = ("sector_mean_deg", "mean_deg")  # 8 exact views averaged; one camera view (the paper's route)


@dataclass
class Options:
    """The stage's settings (checked by `check_options`)."""

    parameter: str | None = None  # None: the study's [seek] parameter
    points: int = 5
    replicates: int = 1
    step_piles: int = 2
    batch: int = 4
    tolerance_deg: float = 2.0
    budget: int = 40
    alpha: float = 0.05
    low: float | None = None
    high: float | None = None
    # the angle of a pile: the image method on 8 exact side views, averaged (what the measurement loop
    # compares); one camera view's mean_deg estimates the same mean with more scatter
    response: str = "sector_mean_deg"


def check_options(study: Study, o: Options) -> tuple[float, float]:
    """The first box (low, high) of the parameter, or a UserError naming the option."""
    if o.parameter not in SEEKABLE:
        raise UserError(
            f"seek: --parameter {o.parameter}: use one of {', '.join(SEEKABLE)}, whose rise the angle "
            "follows (the restitutions X1 and X4 are not searched this way)"
        )
    p = study.parameters[o.parameter]
    lo = p.low if o.low is None else float(o.low)
    hi = p.high if o.high is None else float(o.high)
    plo, phi = PHYSICAL_BOUNDS[o.parameter]
    if not plo <= lo < hi <= phi:
        raise UserError(
            f"seek: first box {lo:g}..{hi:g} of {o.parameter} must have low < high within its physical "
            f"bounds {plo:g}..{phi:g} (--low/--high)"
        )
    if o.points < 2 or o.replicates < 1 or o.batch < 2 or o.step_piles < 1:
        raise UserError("seek: --points ≥ 2, --replicates ≥ 1, --batch ≥ 2 and --step-piles ≥ 1 are needed")
    if not o.tolerance_deg > 0:
        raise UserError(f"seek: --tolerance-deg {o.tolerance_deg:g} must be positive")
    if o.response not in RESPONSES:
        raise UserError(f"seek: --response {o.response}: use one of {', '.join(RESPONSES)}")
    first = o.points * o.replicates
    if o.budget < first + o.batch:
        raise UserError(
            f"seek: --budget {o.budget} piles cannot hold the first design ({first}) and one verification "
            f"batch ({o.batch}); raise --budget"
        )
    return lo, hi


@dataclass
class Search:
    """The state of one seek: every pile so far, the bounds the failed piles set, the current root."""

    study: Study
    run: RunFn
    o: Options
    box: tuple[float, float]
    rows: list[pd.DataFrame] = field(default_factory=list)
    results: list = field(default_factory=list)
    lower: float = 0.0
    upper: float = math.inf
    moves: list[dict] = field(default_factory=list)
    step: int = 0

    def __post_init__(self):
        self.lower, self.upper = PHYSICAL_BOUNDS[self.o.parameter][0], math.inf
        self.values = all_values(self.study)

    @property
    def width(self) -> float:
        return self.box[1] - self.box[0]

    @property
    def spent(self) -> int:
        return sum(len(r) for r in self.rows)

    def table(self) -> pd.DataFrame:
        return pd.concat(self.rows, ignore_index=True) if self.rows else pd.DataFrame()

    def piles(self, xs: list[float], phase: str, label: str) -> pd.DataFrame:
        """One pile per entry of `xs` (fresh seeds: replicate numbers continue per value), recorded."""
        xs = xs[: max(self.o.budget - self.spent, 0)]
        if not xs:
            return pd.DataFrame()
        t = self.table()
        used = {} if t.empty else t.groupby("x")["x"].size().to_dict()
        specs, extra = [], []
        for x in xs:
            r = used.get(x, 0)
            used[x] = r + 1
            specs.append(make_spec(self.study, {**self.values, self.o.parameter: x}, replicate=r))
            extra.append({"step": self.step, "phase": phase, "x": x, "replicate": r})
        res = self.run(specs, f"seek: {label} ({len(xs)} piles; {self.spent + len(xs)}/{self.o.budget})")
        self.results += res
        rows = run_rows(res, extra, self.o.response)
        self.rows.append(rows)
        self.step += 1
        for _, r in rows.iterrows():
            if r["status"] == UPPER_BOUND_STATUS:
                self.upper = min(self.upper, r["x"])
            elif r["status"] == LOWER_BOUND_STATUS:
                self.lower = max(self.lower, r["x"])
        return rows

    def ok(self) -> pd.DataFrame:
        t = self.table()
        return t[(t["status"] == "ok") & t["angle_deg"].notna()]

    def fit(self, target: float) -> LocalLine | None:
        """The surrogate over every measured pile, centred (twice) on its own root; None below 2 values."""
        ok = self.ok()
        if ok["x"].nunique() < 2:
            return None
        centre = float(ok["x"].mean())
        line = fit_local_line(ok["x"], ok["angle_deg"], centre, self.width)
        for _ in range(2):
            r = line.root(target)
            if not math.isfinite(r):
                break
            c = float(np.clip(r, ok["x"].min(), ok["x"].max()))
            line = fit_local_line(ok["x"], ok["angle_deg"], c, self.width)
        return line


def round_value(x: float) -> float:
    """A setting to 4 significant figures, so repeated piles share one value and the user reads it plainly."""
    return float(f"{x:.4g}") if x else 0.0


def next_setting(s: Search, line: LocalLine | None, target: float) -> tuple[float, str]:
    """The next value to try and why: ('verify', root), ('step', value) or ('stop', reason in the note)."""
    ok = s.ok()
    if ok.empty:
        return math.nan, "no pile gave an angle; move the first box (--low/--high)"
    xmin, xmax = float(ok["x"].min()), float(ok["x"].max())
    below = ok[ok["x"] < s.upper]
    reach = 0.5 * s.width  # how far past the measured piles one step may go
    if line is None or not math.isfinite(line.root(target)):
        up = float(ok["angle_deg"].mean()) < target  # physics: the angle rises with cohesion
        x = xmax + reach if up else xmin - reach
        why = "step"
    else:
        x, why = line.root(target), "verify"
        if x > xmax + 0.1 * s.width:
            x, why = min(x, xmax + reach), "step"
        elif x < xmin - 0.1 * s.width:
            x, why = max(x, xmin - reach), "step"
    if x >= s.upper:
        top = float(below["x"].max()) if not below.empty else s.lower
        cap = float(line.band(top, s.o.alpha)[1]) if line is not None else math.inf
        if cap < target:
            return math.nan, (
                f"piles clog at {s.upper:.4g} and the surrogate's 95 % band at {top:.4g}, the highest value"
                f" that gave a pile, tops out at {cap:.1f} deg, under the target"
            )
        if s.upper - top < 0.02 * s.width:
            return math.nan, (
                f"the target lies at or above {s.upper:.4g}, where piles clog: out of reach on this apparatus"
            )
        x, why = 0.5 * (top + s.upper), "step"
    if x <= s.lower:
        if xmin - s.lower < 0.02 * s.width:
            return (
                math.nan,
                f"the target lies at or below {s.lower:.4g}, the lowest setting that gives a pile",
            )
        x, why = 0.5 * (xmin + s.lower), "step"
    return round_value(x), why


def verify_at(s: Search, x: float, target: float, sigma: float) -> tuple[str, dict]:
    """Verification batches at x until the t interval is narrow enough ('reached'), excludes the target
    ('moved'), a pile fails there ('bound') or the budget is spent ('budget')."""
    n_next = s.o.batch
    while True:
        rows = s.piles([x] * n_next, "verify", f"verify at {s.o.parameter} = {x:.4g}")
        t = s.table()
        at = t[(t["x"] == x) & (t["phase"] != "design")]
        ci = t_interval(at.loc[at["status"] == "ok", "angle_deg"], s.o.alpha)
        if rows.empty:
            return "budget", ci
        if at["status"].isin([UPPER_BOUND_STATUS, LOWER_BOUND_STATUS]).any():
            return "bound", ci
        if ci["n"] >= 3 and not ci["ci"][0] <= target <= ci["ci"][1]:
            return "moved", ci
        if ci["half"] <= s.o.tolerance_deg:
            return "reached", ci
        sd = math.sqrt((ci["sd"] ** 2 + sigma**2) / 2) if math.isfinite(ci["sd"]) else sigma
        need = piles_for_half_width(sd, s.o.tolerance_deg, s.o.alpha)
        n_next = int(np.clip(need - ci["n"], 2, 2 * s.o.batch))
        if s.spent >= s.o.budget:
            return "budget", ci


def search(s: Search, target: float) -> tuple[str, float, dict, LocalLine | None, str]:
    """The first design, then steps and verifications until one ends the search: (outcome, value, ci,
    surrogate, note)."""
    lo, hi = s.box
    xs = [round_value(x) for x in np.linspace(lo, hi, s.o.points) for _ in range(s.o.replicates)]
    s.piles(xs, "design", f"design over {s.o.parameter} {lo:.4g}..{hi:.4g}")
    ci, x, line = {}, math.nan, None
    while s.spent < s.o.budget:
        line = s.fit(target)
        x, why = next_setting(s, line, target)
        if why not in ("step", "verify"):
            return "stopped", x, ci, line, why
        if why == "step":
            s.piles([x] * s.o.step_piles, "step", f"step to {s.o.parameter} = {x:.4g}")
            s.moves.append({"to": x, "why": "step: the root lies past the measured piles"})
            continue
        sigma = line.sigma if line is not None else math.nan
        outcome, ci = verify_at(s, x, target, sigma)
        s.moves.append({"to": x, "why": f"verified: {outcome}", "mean_deg": ci["mean"], "n": ci["n"]})
        if outcome in ("reached", "budget"):
            return outcome, x, ci, s.fit(target), ""
    return "budget", x, ci, line, ""


def seek(
    study: Study,
    run: RunFn,
    study_file: Path | None = None,
    options: Options | None = None,
    write_back: bool = True,
) -> SeekResult:
    """Seek the value of one parameter whose verified piles reach the study's target angle; write
    `[calibrated]` only when the target is reached."""
    t0 = time.perf_counter()
    o = options or Options()
    if o.parameter is None:
        o = dataclasses.replace(o, parameter=study.seek["parameter"])
    box = check_options(study, o)
    target = float(study.target["angle_deg"])
    out = fresh(study, "seek")
    s = Search(study, run, o, box)
    outcome, x, ci, line, note = search(s, target)
    table = s.table()
    table.to_csv(out / "runs.csv", index=False)
    reached = outcome == "reached"
    values = all_values(study, {o.parameter: x}) if math.isfinite(x) else all_values(study)
    grid = surrogate_table(line, s, table, o.alpha)
    grid.to_csv(out / "surrogate.csv", index=False)
    verified = (ci["mean"], ci["half"], ci["n"]) if ci else None
    seek_plot(table, grid, target, x, verified, o.parameter, PARAMETERS[o.parameter][1], out / "seek.png")
    written = None
    if reached and write_back and study_file is not None:
        written = str(write_calibrated(study_file, values, by="snowcal seek"))
    sd = ci["sd"] if ci else math.nan
    res = SeekResult(
        target_deg=target,
        parameter=o.parameter,
        response=o.response,
        unit=PARAMETERS[o.parameter][1].lstrip("_"),
        first_box=list(box),
        value=x if math.isfinite(x) else None,
        target_reached=reached,
        outcome=outcome,
        stop_note=note,
        verification=_verification(ci, target),
        tolerance_deg=o.tolerance_deg,
        budget=o.budget,
        bounds={"lower": s.lower, "upper": s.upper if math.isfinite(s.upper) else None},
        failed_piles=_failed(table),
        left_first_box=bool(table["x"].max() > box[1] or table["x"].min() < box[0]),
        surrogate=_line_dict(line, target),
        moves=s.moves,
        piles_for_1_deg=piles_for_half_width(sd, 1.0, o.alpha),
        piles_for_tolerance=piles_for_half_width(sd, o.tolerance_deg, o.alpha),
        calibrated=with_units(values) if reached else {},
        study_file_written=written,
        plots=["seek.png"],
        **accounting(s.results, t0),
    )
    return finish(res, out)


def surrogate_table(line: LocalLine | None, s: Search, table: pd.DataFrame, alpha: float) -> pd.DataFrame:
    """The surrogate and its confidence band on a grid over every value tried (empty without a fit)."""
    if line is None or table.empty:
        return pd.DataFrame(columns=["x", "fit_deg", "lower_deg", "upper_deg"])
    g = np.linspace(min(table["x"].min(), s.box[0]), max(table["x"].max(), s.box[1]), 60)
    lo, hi = line.band(g, alpha)
    return pd.DataFrame({"x": g, "fit_deg": line.predict(g), "lower_deg": lo, "upper_deg": hi})


def _verification(ci: dict, target: float) -> dict:
    if not ci:
        return {"piles": 0}
    return {
        "piles": ci["n"],
        "mean_deg": ci["mean"],
        "sd_deg": ci["sd"],
        "sem_deg": ci["sem"],
        "ci95_deg": ci["ci"],
        "half_width_deg": ci["half"] if math.isfinite(ci["half"]) else None,
        "error_deg": ci["mean"] - target,
        "covers_target": bool(ci["ci"][0] <= target <= ci["ci"][1]),
    }


def _failed(table: pd.DataFrame) -> list[dict]:
    bad = table[(table["status"] != "ok") | table["angle_deg"].isna()]
    return [
        {"x": float(r["x"]), "status": r["status"], "reason": str(r["reason"]), "phase": r["phase"]}
        for _, r in bad.iterrows()
    ]


def _line_dict(line: LocalLine | None, target: float) -> dict:
    if line is None:
        return {}
    return {
        "kind": "local weighted line (Gaussian kernel around the root)",
        "centre": line.centre,
        "bandwidth": line.bandwidth,
        "intercept_deg": line.a,
        "slope_deg_per_unit": line.b,
        "slope_t": line.slope_t(),
        "pile_sd_deg": line.sigma,
        "n_eff": line.n_eff,
        "root": line.root(target),
        "root_se": line.root_se(target),
    }
