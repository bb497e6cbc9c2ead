"""Stage 5, the optimum: solve ŷ = target, sample the level set, verify with piles, write `[calibrated]`."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats as sps

from calib.errors import UserError
from calib.model.study import PARAMETERS, Study
from calib.model.studyfile import write_calibrated
from calib.route.ccd import load_ccd_model
from calib.route.results import OptimumResult
from calib.route.stage import (
    RunFn,
    accounting,
    all_values,
    failure_text,
    finish,
    fresh,
    run_rows,
    with_units,
    write_json,
)
from calib.sim.spec import make_spec
from calib.stats.optimize import (
    check_target,
    closest_to_centre,
    desirability_optimum,
    level_set,
    nearest_achievable,
    verification_band,
)
from calib.viz.plots_route import verification_plot
from calib.viz.plots_stats import level_set_plot

NON_UNIQUENESS_NOTE = (
    "ŷ = target is a (k−1)-dimensional surface: every point of the level set predicts the "
    "target; the extents show how far each parameter can move"
)


def optimize(
    study: Study,
    run: RunFn | None,
    study_file: Path | None = None,
    verify: int = 3,
    method: str = "closest",
    alpha: float = 0.05,
    write_back: bool = True,
    require_target: bool = False,
) -> OptimumResult:
    """Solve ŷ = target (closest to centre and desirability), sample the level set, verify with K piles,
    and write `[calibrated]` into the study file.

    A target the model cannot reach inside the box is a finding, not bad input: the nearest setting is
    verified and reported with the gap, and `[calibrated]` is not written (`require_target` refuses instead).
    """
    t0 = time.perf_counter()
    model, s, d = load_ccd_model(study, "optimize")
    factors = s.factors
    ranges = {f: tuple(s.ranges[f]) for f in factors}
    target = study.target["angle_deg"]
    if method not in ("closest", "desirability"):
        raise UserError(f"--method {method}: use closest or desirability")
    out = fresh(study, "optimize")
    warnings, unreached = [], None
    try:
        check_target(model, target, observed=d["angle_deg"], response="angle of repose (°)")
    except UserError as err:
        unreached = (
            f"{err}; then re-run `snowcal run-pb` … `run-ccd` "
            "(or choose the X0 range with `snowcal scan-cohesion`)"
        )
        if require_target:
            raise UserError(f"optimize: {unreached}") from None
    if unreached is None:
        closest = closest_to_centre(model, target, ranges=ranges)
        desir = desirability_optimum(model, target, ranges=ranges)
        chosen = closest if method == "closest" else desir
        ls = level_set(model, target, ranges=ranges, alpha=alpha)
        ext = ls.extents.copy()
        ext.index.name = "factor"
        ext.to_csv(out / "level_set_extents.csv")
        ls.points.to_csv(out / "level_set_points.csv", index=False)
        level_set_plot(ls, out / "level_set.png")
        optima, n_level, n_band, plots = [closest, desir], len(ls.points), len(ls.band), ["level_set.png"]
    else:
        chosen = nearest_achievable(model, target, ranges=ranges)
        closest = desir = None
        ext, optima, n_level, n_band, plots = pd.DataFrame(), [chosen], 0, 0, []
        where = (
            f"ŷ reaches it only by extrapolating past every observed response, at {chosen.predicted:.2f}°"
            if abs(chosen.predicted - target) < 1e-3
            else f"the nearest the model reaches inside the box is {chosen.predicted:.2f}° "
            f"({chosen.predicted - target:+.2f}° from the target)"
        )
        warnings.append(
            f"TARGET NOT REACHED: {unreached}. {where[0].upper()}{where[1:]}; [calibrated] is not written"
            + (" (the study file's older [calibrated] table stays as it was)" if study.calibrated else "")
            + ("; the verification piles are run there" if verify > 0 else "")
        )
    pi = model.predict_interval(np.array([[chosen.coded[f] for f in factors]]), alpha).iloc[0]
    values = all_values(study, {**s.fixed, **chosen.actual})
    solutions_table(optima, factors).to_csv(out / "solutions.csv", index=False)
    verification, results = {"piles": 0}, []
    if verify > 0:
        verification, results = _verify(
            study, run, values, verify, model, chosen, factors, target, pi, alpha, out, warnings, unreached
        )
    written = None
    if write_back and study_file is not None and unreached is None:
        written = str(write_calibrated(study_file, values))
    result = OptimumResult(
        target_deg=target,
        method=method if unreached is None else chosen.method,
        target_reached=unreached is None,
        factors=factors,
        solution=dataclasses.asdict(chosen),
        closest_to_centre=dataclasses.asdict(closest) if closest else {},
        desirability=dataclasses.asdict(desir) if desir else {},
        predicted_deg=float(pi["mean"]),
        prediction_interval_deg=[float(pi["lower"]), float(pi["upper"])],
        pi_alpha=alpha,
        level_set_extents={f: {c: float(v) for c, v in row.items()} for f, row in ext.iterrows()},
        level_set_points=n_level,
        band_points=n_band,
        calibrated=with_units(values),
        fixed_at_middle=s.fixed,
        verification=verification,
        warnings=warnings,
        study_file_written=written,
        non_uniqueness_note=NON_UNIQUENESS_NOTE if unreached is None else "",
        plots=plots + (["verification.png"] if verify > 0 else []),
        **accounting(results, t0),
    )
    return finish(result, out)


def _verify(study, run, values, verify, model, chosen, factors, target, pi, alpha, out, warnings, unreached):
    """`verify` piles at the chosen setting: verification.csv and .png, their statistics and the band a mean
    of K piles must fall in; (verification, results). None of them gives an angle: partial.json, refused."""
    if run is None:
        raise UserError("optimize: verification needs a runner")
    results = run(
        [make_spec(study, values, replicate=r) for r in range(verify)],
        f"optimize: verify ({verify} piles)",
    )
    vt = run_rows(results, [{"pile": i + 1, "replicate": i} for i in range(verify)])
    vt["left_minus_right_deg"] = vt["left_deg"] - vt["right_deg"]
    vt.to_csv(out / "verification.csv", index=False)
    if vt["angle_deg"].isna().any():
        warnings.append(
            f"{int(vt['angle_deg'].isna().sum())} verification pile(s) gave no angle: "
            f"{failure_text(vt, 'pile')}"
        )
    verification = verification_stats(vt, target, pi, alpha)
    if verification["n_ok"] > 0:
        # a mean of K piles is compared with σ²/K + se_fit², not with a single pile's interval
        band = verification_band(
            model, np.array([[chosen.coded[f] for f in factors]]), piles=verification["n_ok"], alpha=alpha
        ).iloc[0]
        verification["band_deg"] = [float(band["lower"]), float(band["upper"])]
        verification["within_band"] = bool(band["lower"] <= verification["mean_deg"] <= band["upper"])
    verification_plot(vt, target, pi, study.target.get("sd_deg"), out / "verification.png")
    if verification["n_ok"] == 0:
        write_json(out / "partial.json", {"verification": verification, "values": values})
        raise UserError(
            f"optimize: none of the {verify} verification piles gave an angle — "
            f"{failure_text(vt, 'pile')}; the "
            + ("optimum" if unreached is None else "nearest setting")
            + " lies on a cliff, narrow the ranges"
        )
    return verification, results


def solutions_table(optima, factors: list[str]) -> pd.DataFrame:
    """One row per optimum: method, prediction, coded distance from the centre, coded and actual values."""
    return pd.DataFrame(
        [
            {
                "method": o.method,
                "predicted_deg": o.predicted,
                "distance_coded": o.distance,
                **{f"{f}_coded": o.coded[f] for f in factors},
                **{f"{f}{PARAMETERS[f][1]}": o.actual[f] for f in factors},
            }
            for o in optima
        ]
    )


def verification_stats(vt: pd.DataFrame, target: float, pi, alpha: float) -> dict:
    """Mean, SD, SEM, left/right means, error against the target with its t interval, and whether the mean
    lies in the model's prediction interval `pi` (lower, upper) — over the piles that gave an angle."""
    a = vt["angle_deg"].dropna().to_numpy(float)
    n = len(a)
    sem = float(a.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    tcrit = float(sps.t.ppf(1 - alpha / 2, n - 1)) if n > 1 else math.nan
    return {
        "piles": len(vt),
        "n_ok": n,
        "mean_deg": float(a.mean()) if n else math.nan,
        "sd_deg": float(a.std(ddof=1)) if n > 1 else math.nan,
        "sem_deg": sem,
        "left_mean_deg": float(vt["left_deg"].mean()),
        "right_mean_deg": float(vt["right_deg"].mean()),
        "left_minus_right_deg": float(vt["left_minus_right_deg"].mean()),
        "error_deg": float(a.mean() - target) if n else math.nan,
        "error_ci95_deg": [float(a.mean() - target - tcrit * sem), float(a.mean() - target + tcrit * sem)]
        if n > 1
        else None,
        "relative_error_pct": float(100 * (a.mean() - target) / target) if n else math.nan,
        "within_prediction_interval": bool(pi["lower"] <= a.mean() <= pi["upper"]) if n else None,
    }
