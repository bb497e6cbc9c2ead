"""Stage 1, the cohesion scan: a 1-D scan of X0 that finds where piles stop running off and start to clog."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from calib.errors import UserError
from calib.model.study import Study
from calib.route.results import ScanResult
from calib.route.stage import RunFn, accounting, all_values, finish, fresh, run_rows
from calib.sim.spec import make_spec
from calib.viz.plots_route import scan_plot


def scan_cohesion(
    study: Study,
    run: RunFn,
    points: int = 9,
    low: float | None = None,
    high: float | None = None,
    replicates: int = 1,
) -> ScanResult:
    """1-D scan of X0 (others at their study value): statuses and angle vs k, and a suggested X0 range.

    The pile's response to k is a cliff: below it piles run off / slump, above it the funnel jams. The
    suggested range is the longest block of consecutive scan points where every replicate gave a measured
    pile, pulled in by one grid step on each side that borders a failed point (the cliff lies somewhere
    between two grid points and moves with the other parameters), so that neither end of the range sits on the
    cliff.
    """
    t0 = time.perf_counter()
    p = study.parameters["X0"]
    low, high = _check(
        points, 0.5 * p.low if low is None else float(low), 1.5 * p.high if high is None else float(high)
    )
    out = fresh(study, "scan")
    ks = np.linspace(low, high, points)
    specs, extra = _design(study, ks, replicates)
    results = run(specs, "scan-cohesion")
    table = run_rows(results, extra)
    table.to_csv(out / "runs.csv", index=False)
    per = per_point(table)
    per.to_csv(out / "points.csv", index=False)
    sugg = suggest_range(per, ks)
    target = study.target["angle_deg"]
    have = sugg["suggested_low_J_m3"] is not None
    scan_plot(
        per,
        table,
        (sugg["suggested_low_J_m3"], sugg["suggested_high_J_m3"]) if have else None,
        target,
        out / "scan.png",
    )
    res = ScanResult(
        low_J_m3=low,
        high_J_m3=high,
        points=points,
        replicates=replicates,
        **sugg,
        study_range_J_m3=[p.low, p.high],
        target_deg=target,
        plots=["scan.png"],
        **accounting(results, t0),
    )
    return finish(res, out)


def _check(points: int, low: float, high: float) -> tuple[float, float]:
    if not 0 <= low < high:
        raise UserError(f"scan-cohesion: --low-J-m3 {low:g} must be ≥ 0 and below --high-J-m3 {high:g}")
    if points < 3:
        raise UserError(f"scan-cohesion: --points must be at least 3, got {points}")
    return low, high


def _design(study: Study, ks: np.ndarray, replicates: int):
    base = all_values(study)
    specs, extra = [], []
    for i, k in enumerate(ks):
        for r in range(replicates):
            specs.append(make_spec(study, {**base, "X0": float(k)}, replicate=r))
            extra.append({"point": i + 1, "replicate": r, "X0_J_m3_scan": float(k)})
    return specs, extra


def per_point(table: pd.DataFrame) -> pd.DataFrame:
    """One row per scan point: X0, piles, measured piles, mean and SD angle, statuses, all_ok."""
    per = (
        table.groupby("point")
        .agg(
            X0_J_m3=("X0_J_m3_scan", "first"),
            n=("status", "size"),
            n_ok=("angle_deg", lambda a: int(a.notna().sum())),
            angle_deg=("angle_deg", "mean"),
            angle_sd_deg=("angle_deg", "std"),
            statuses=("status", lambda s: ",".join(sorted(set(s)))),
        )
        .reset_index()
    )
    per["all_ok"] = per["n_ok"] == per["n"]
    return per


def _longest_ok_block(ok) -> tuple[int, int]:
    """(first, last) index of the longest run of True in `ok`; last < first when there is none."""
    best, cur = (0, -1), None
    for i, good in enumerate(ok):
        if good and cur is None:
            cur = i
        if (not good or i == len(ok) - 1) and cur is not None:
            end = i if good else i - 1
            if end - cur > best[1] - best[0]:
                best = (cur, end)
            cur = None
    return best


def suggest_range(per: pd.DataFrame, ks: np.ndarray) -> dict:
    """suggested_low_J_m3 / suggested_high_J_m3, cliffs, steepest_change and warnings of a scan."""
    ok = per["all_ok"].to_numpy()
    best = _longest_ok_block(ok)
    warnings = []
    statuses = per["statuses"].tolist()
    below = [s for s, g in zip(statuses[: best[0]], ok[: best[0]]) if not g]
    above = [s for s, g in zip(statuses[best[1] + 1 :], ok[best[1] + 1 :]) if not g]
    cliffs = {"low_side": below[-1] if below else None, "high_side": above[0] if above else None}
    if best[1] < best[0]:
        return {
            "suggested_low_J_m3": None,
            "suggested_high_J_m3": None,
            "cliffs": cliffs,
            "warnings": [
                "no scan point gave a measured pile; widen or move the scan range "
                "(--low-J-m3/--high-J-m3) or check the other parameters"
            ],
        }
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
    return {
        "suggested_low_J_m3": lo,
        "suggested_high_J_m3": hi,
        "cliffs": cliffs,
        "steepest_change": steep,
        "warnings": warnings,
    }
