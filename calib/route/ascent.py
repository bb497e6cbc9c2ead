"""Stage 3, steepest ascent: walk from the screening mean toward the target; the best step's neighbours are
the CCD."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from calib.errors import UserError
from calib.model import physics
from calib.model.study import PARAM_KEYS, Study
from calib.route.ccd import PHYSICAL_BOUNDS
from calib.route.results import AscentResult, ScreeningResult
from calib.route.stage import (
    RunFn,
    accounting,
    failure_text,
    finish,
    fresh,
    mid,
    read_stage,
    row_specs,
    run_rows,
    write_json,
)
from calib.stats import design as D
from calib.viz.plots_route import ascent_path_plot


def run_ascent(
    study: Study,
    run: RunFn,
    steps: int = 6,
    start: str = "edge",
    replicates: int = 1,
    factors: list[str] | None = None,
    max_factors: int = 4,
    beyond: int = 0,
) -> AscentResult:
    """Steepest ascent over the PB-significant factors toward the target; the best step's neighbours become
    the CCD low/high: the result's `ccd`, which `run_ccd` reads (a copy for people in
    results/ascent/ccd_ranges.json).

    With `beyond` > 0, when the path's last step is the closest and still short of the target, up to that
    many more steps run past the screening box (same spacing, inside physical bounds) — the paper's ascent
    goes on until the response passes the target."""
    t0 = time.perf_counter()
    pb = read_stage(study, "pb", "ascent")
    target = study.target["angle_deg"]
    ranges = {k: tuple(v) for k, v in pb.ranges.items()}
    chosen, warnings = choose_factors(pb, factors, max_factors)
    effects = {f: pb.effects[f] for f in chosen}
    if all(e == 0 for e in effects.values()):
        raise UserError("ascent: every chosen factor has zero effect; the screening found no direction")
    current = pb.mean_angle_deg
    out = fresh(study, "ascent")
    full = D.ascent_path(effects, current, target, ranges, steps=steps, start=start, beyond=beyond)
    path = full.iloc[:steps]
    specs, extra = row_specs(study, path, "step", path["step"], replicates)
    results = run(specs, f"ascent ({len(specs)} piles)")
    table = run_rows(results, extra)
    y = path.merge(per_step(table), left_on="step", right_index=True)["angle_deg"].to_numpy(float)
    short = short_at_the_end(y, target, current)
    more = past_the_box(study, full.iloc[steps:], chosen) if short else full.iloc[:0]
    if len(more):
        specs, extra = row_specs(study, more, "step", more["step"], replicates)
        results = results + run(specs, f"ascent past the box ({len(specs)} piles)")
        table = pd.concat([table, run_rows(results[-len(specs) :], extra)], ignore_index=True)
        path = full.iloc[: steps + len(more)]
    if short:
        warnings.append(_short_warning(len(more), beyond))
    table.to_csv(out / "runs.csv", index=False)
    steps_df = path.merge(per_step(table), left_on="step", right_index=True)
    steps_df.to_csv(out / "path.csv", index=False)
    y = _step_angles(steps_df, table, out, warnings)
    pick = D.pick_ccd_ranges(path, y, target)
    warnings += pick["warnings"]
    b = pick["best_step"] - 1
    ccd_ranges, w = ccd_ranges_around(path, y, b, chosen)
    warnings += w
    fixed = {f: float(v) for f, v in mid(ranges).items() if f not in chosen}
    ccd = {
        "factors": chosen,
        "ranges": {f: list(v) for f, v in ccd_ranges.items()},
        "fixed": fixed,
        "best_step": pick["best_step"],
        "centre": {f: pick["centre"][f] for f in chosen},
        "best_angle_deg": float(y[b]),
        "target_deg": target,
    }
    write_json(out / "ccd_ranges.json", ccd)
    ascent_path_plot(steps_df, table, target, out / "ascent.png", pick["best_step"])
    cols = ["step", *chosen, "angle_deg", "statuses"]
    result = AscentResult(
        factors=chosen,
        effects=effects,
        current_angle_deg=current,
        direction={f: int(np.sign(e) * (np.sign(target - current) or 1)) for f, e in effects.items()},
        steps=steps,
        beyond=beyond,
        steps_past_box=len(more),
        start=start,
        replicates=replicates,
        target_deg=target,
        best_step=pick["best_step"],
        best_angle_deg=float(y[b]),
        ccd=ccd,
        warnings=warnings,
        plots=["ascent.png"],
        path=steps_df[cols].to_dict("records"),
        **accounting(results, t0),
    )
    return finish(result, out)


def _short_warning(n_more: int, beyond: int) -> str:
    """The warning when the path ends short of the target: how many steps ran past the box, or the option."""
    if beyond:
        return (
            f"the end of the path was still short of the target: {n_more} step(s) ran past the "
            "screening box" + ("; the next one leaves the physical or deck limits" if n_more < beyond else "")
        )
    return (
        "the end of the path is still short of the target: `--beyond N` runs up to N steps past "
        "the screening box"
    )


def _step_angles(steps_df: pd.DataFrame, table: pd.DataFrame, out, warnings: list) -> np.ndarray:
    """Each step's angle; steps without one are named in a warning, no step with one is refused."""
    y = steps_df["angle_deg"].to_numpy(float)
    if not np.isfinite(y).any():
        raise UserError(
            f"ascent: no step gave a pile with an angle — {failure_text(table, 'step')}; "
            f"narrow the ranges or run `snowcal scan-cohesion` (runs in {out / 'runs.csv'})"
        )
    failed_steps = [int(s) for s, v in zip(steps_df["step"], y) if not np.isfinite(v)]
    if failed_steps:
        warnings.append(
            f"steps {failed_steps} gave no angle "
            f"({failure_text(table[table['step'].isin(failed_steps)], 'step')}); "
            "they are shown but not chosen"
        )
    return y


def short_at_the_end(y: np.ndarray, target: float, current: float) -> bool:
    """True when the path's last step is the one closest to the target and has not passed it."""
    if not np.isfinite(y[-1]):
        return False
    sgn_t = np.sign(target - current) or 1.0
    return int(np.nanargmin(np.abs(y - target))) == len(y) - 1 and sgn_t * (target - y[-1]) > 0


def past_the_box(study: Study, extra: pd.DataFrame, chosen: list[str]) -> pd.DataFrame:
    """The leading steps of `extra` whose moving factors stay inside the physical bounds and that the deck
    accepts (e.g. a restitution above LIGGGHTS' floor, or the realised one's)."""
    n = 0
    for i in range(len(extra)):
        vals = {f: float(extra.iloc[i][f]) for f in chosen}
        if any(not PHYSICAL_BOUNDS[f][0] <= v <= PHYSICAL_BOUNDS[f][1] for f, v in vals.items()):
            break
        if any(f in ("X1", "X4") and v <= physics.LIGGGHTS_MIN_RESTITUTION for f, v in vals.items()):
            break
        try:
            row_specs(study, extra.iloc[i : i + 1], "step", extra["step"].iloc[i : i + 1], 1)
        except UserError:
            break
        n += 1
    return extra.iloc[:n]


def choose_factors(
    pb: ScreeningResult, factors: list[str] | None, max_factors: int
) -> tuple[list[str], list[str]]:
    """The ascent factors (given, else the significant ones, topped up to 2 and capped at `max_factors` by
    contribution) and warnings saying why."""
    warnings = []
    if factors:
        bad = [f for f in factors if f not in PARAM_KEYS]
        if bad:
            raise UserError(f"ascent: --factors {', '.join(bad)} unknown (known: {', '.join(PARAM_KEYS)})")
        chosen = list(factors)
        warnings.append(f"factors chosen by the user: {', '.join(chosen)}")
    else:
        chosen = list(pb.significant)
        by_rank = sorted(PARAM_KEYS, key=lambda f: pb.rank[f])
        if len(chosen) < 2:
            extra = [f for f in by_rank if f not in chosen][: 2 - len(chosen)]
            warnings.append(
                f"only {len(chosen)} factor(s) significant at α = {pb.alpha} "
                f"({pb.error_source} error); added {', '.join(extra)} by contribution so the CCD "
                "has at least 2 factors — consider more PB replicates or a foldover"
            )
            chosen += extra
        if len(chosen) > max_factors:
            dropped = chosen[max_factors:]
            chosen = chosen[:max_factors]
            warnings.append(
                f"{len(pb.significant)} significant factors; kept the {max_factors} with the largest "
                f"contribution, {', '.join(dropped)} held at the middle level (--max-factors)"
            )
    if len(chosen) < 2:
        raise UserError("ascent: the CCD needs at least 2 factors; give --factors X0,X2,...")
    return chosen, warnings


def per_step(table: pd.DataFrame) -> pd.DataFrame:
    """Mean and SD angle, measured piles, piles, statuses and failure reasons of each step."""
    return table.groupby("step").agg(
        angle_deg=("angle_deg", "mean"),
        angle_sd_deg=("angle_deg", "std"),
        n_ok=("angle_deg", lambda a: int(a.notna().sum())),
        n=("status", "size"),
        statuses=("status", lambda s: ",".join(sorted(set(s)))),
        reasons=("reason", lambda s: " | ".join(x for x in s if x)),
    )


def ccd_ranges_around(path: pd.DataFrame, y: np.ndarray, b: int, chosen: list[str]):
    """CCD low/high of each factor: the steps either side of the best step `b` (0-based). A neighbour that
    failed would put CCD corners on the cliff, so that side is pulled halfway to the best step."""
    ranges, warnings = {}, []
    for f in chosen:
        lo_i, hi_i = max(b - 1, 0), min(b + 1, len(path) - 1)
        a, c = float(path.iloc[lo_i][f]), float(path.iloc[hi_i][f])
        best_v = float(path.iloc[b][f])
        for idx in (lo_i, hi_i):
            if not np.isfinite(y[idx]) and idx != b:
                half = (float(path.iloc[idx][f]) + best_v) / 2
                if idx == lo_i:
                    a = half
                else:
                    c = half
                if f == chosen[0]:
                    warnings.append(
                        f"step {idx + 1} next to the best step failed; its side of the CCD range was "
                        "pulled halfway to the best step"
                    )
        if a == c:  # best step at an end with both neighbours equal: span the neighbouring step
            a, c = float(path.iloc[max(b - 1, 0)][f]), float(path.iloc[min(b + 1, len(path) - 1)][f])
        ranges[f] = (min(a, c), max(a, c))
    return ranges, warnings
