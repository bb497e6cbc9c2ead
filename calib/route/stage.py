"""What every stage of the route shares: folder, runner, runs table, refusal of failed piles, writing.

A stage is: check its options → build a design → run it → tabulate the piles → analyse → plot → write its
files → return its result object. The steps each stage has in common live here as small functions.
Library code: nothing here prints; progress is whatever callback factory the caller passes to `make_runner`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from calib.errors import UserError
from calib.jsonsafe import plain
from calib.model.study import PARAM_KEYS, PARAMETERS, Study, runs_dir
from calib.route.results import RESULTS, RouteResult, StageResult
from calib.sim.batch import RunFn, batch_runner
from calib.sim.runner import RunResult
from calib.sim.spec import make_spec

RESPONSE = "mean_deg"  # image-method mean of the left and right flank angles
STAGES = ("scan", "pb", "ascent", "ccd", "optimize")  # the paper's route, in order
ROUTES = {"seek": ("seek",), "paper": STAGES}  # `snowcal calibrate --route`: the stages each route runs
COMMAND = {
    "scan": "scan-cohesion",
    "pb": "run-pb",
    "ascent": "ascent",
    "ccd": "run-ccd",
    "optimize": "optimize",
    "seek": "seek",
}


def make_runner(
    study: Study,
    progress_factory=None,
    jobs: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    retry_failed: bool = False,
) -> RunFn:
    """The default runner: `calib.sim.batch.batch_runner` on `<study>/runs` (the run function the
    measurement loop's Predictor takes too); `progress_factory(label)` is opened once per batch."""
    return batch_runner(
        runs_dir(study),
        progress_factory=progress_factory,
        jobs=jobs,
        executor=executor,
        scheduler=scheduler,
        retry_failed=retry_failed,
    )


# ---------------------------------------------------------------------------------------------- folders and
# files


def results_dir(study: Study, stage: str | None = None) -> Path:
    base = Path(study.root) / "results"
    return base / stage if stage else base


def fresh(study: Study, stage: str) -> Path:
    """The stage folder, emptied of the files an earlier run wrote, so that neither later stages nor the
    report read an outdated result (stage.json, or an output this run does not write again)."""
    out = results_dir(study, stage)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.iterdir():
        if old.is_file():
            old.unlink()
    return out


def write_json(path: Path, obj) -> Path:
    path = Path(path)
    path.write_text(json.dumps(plain(obj), indent=1) + "\n")
    return path


def finish(result: StageResult, out: Path) -> StageResult:
    """Write the result as `<out>/stage.json` (the last file a stage writes) and return it."""
    result.save(out / "stage.json")
    return result


def read_stage(study: Study, stage: str, needed_by: str) -> StageResult:
    """The result of a finished stage (its stage.json), or a UserError naming the command to run first."""
    p = results_dir(study, stage) / "stage.json"
    if not p.is_file():
        raise UserError(
            f"{needed_by}: no finished {stage} stage in {p.parent}; run `snowcal {COMMAND[stage]}` first"
        )
    return RESULTS[stage].from_json(json.loads(p.read_text()))


def _json_object(path: Path) -> dict | None:
    """The JSON object in `path`, or None when it is missing, unreadable or not an object."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return d if isinstance(d, dict) else None


def load_stage(study: Study, stage: str) -> StageResult | None:
    """A finished stage's result for a reader of the results (the report): None when its stage.json is
    missing or no JSON object; a UserError when it is one this code cannot read as that stage's result."""
    d = _json_object(results_dir(study, stage) / "stage.json")
    return None if d is None else RESULTS[stage].from_json(d)


def load_route(study: Study) -> RouteResult | None:
    """The whole route's totals (`results/calibrate.json`), or None when there is none with a wall time."""
    d = _json_object(results_dir(study) / "calibrate.json")
    if (
        d is None
        or not isinstance(d.get("wall_s"), (int, float))
        or d.get("stage", "calibrate") != "calibrate"
    ):
        return None
    return RouteResult.from_json(d)


# ---------------------------------------------------------------------------------------------- parameters


def all_values(study: Study, overrides: dict | None = None) -> dict[str, float]:
    """All seven parameter values (study value or calibrated), then overrides: every spec names all seven."""
    return {k: float(v) for k, v in study.values(overrides).items()}


def study_ranges(study: Study) -> dict[str, tuple[float, float]]:
    return {k: (p.low, p.high) for k, p in study.parameters.items()}


def mid(ranges: dict) -> dict[str, float]:
    return {k: (lo + hi) / 2 for k, (lo, hi) in ranges.items()}


def with_units(values: dict) -> dict:
    """{'X0': v} → {'X0_J_m3': v}: the parameter names as the user reads them."""
    return {f"{k}{PARAMETERS[k][1]}": v for k, v in values.items()}


# ---------------------------------------------------------------------------------------------- runs → table


def observable(r: RunResult, key: str) -> float:
    """An observable of an ok run as a float (NaN when missing, None or the run failed)."""
    v = r.observables.get(key) if r.status == "ok" else None
    try:
        return float(v) if v is not None else math.nan
    except (TypeError, ValueError):
        return math.nan


def angle(r: RunResult, response: str = RESPONSE) -> float:
    return observable(r, response)


def run_rows(results: Sequence[RunResult], extra: Sequence[dict], response: str = RESPONSE) -> pd.DataFrame:
    """One row per pile: the design columns in `extra`, status, angles (angle_deg: the `response`
    observable), seed, cache key, time, parameters."""
    rows = []
    for r, e in zip(results, extra):
        row = dict(e)
        row.update(
            {
                "status": r.status,
                "reason": r.reason,
                "angle_deg": angle(r, response),
                "left_deg": observable(r, "left_deg"),
                "right_deg": observable(r, "right_deg"),
                "seed": r.seed,
                "key": r.key,
                "cached": bool(r.cached),
                "wall_s": r.wall_s,
                "run_dir": r.run_dir,
            }
        )
        row.update({f"{k}{PARAMETERS[k][1]}": r.values.get(k, math.nan) for k in PARAM_KEYS})
        rows.append(row)
    return pd.DataFrame(rows)


def row_specs(study: Study, table: pd.DataFrame, label: str, labels, replicates: int):
    """One spec per design row and replicate (parameters not in the row at their study values)."""
    specs, extra = [], []
    for i in range(len(table)):
        vals = {f: float(table.iloc[i][f]) for f in PARAM_KEYS if f in table.columns}
        for r in range(replicates):
            specs.append(make_spec(study, all_values(study, vals), replicate=r))
            extra.append({label: int(labels.iloc[i]), "replicate": r})
    return specs, extra


def design_table(coded: pd.DataFrame, actual: pd.DataFrame, factors: Sequence[str]) -> pd.DataFrame:
    """The coded design with the actual value of each factor beside it (named with its unit)."""
    out = coded.copy()
    for f in factors:
        out[f"{f}{PARAMETERS[f][1]}"] = actual[f]
    return out


def accounting(results: Sequence[RunResult], t0: float) -> dict:
    """piles, dem_runs, cached_runs, liggghts_s, wall_s of a stage that started at perf_counter() `t0`."""
    new = [r for r in results if not r.cached]
    lig = [r.liggghts_s for r in new if r.liggghts_s is not None and math.isfinite(r.liggghts_s)]
    return {
        "piles": len(results),
        "dem_runs": len(new),
        "cached_runs": len(results) - len(new),
        "liggghts_s": float(sum(lig)),
        "wall_s": time.perf_counter() - t0,
    }


# ---------------------------------------------------------------------------------------------- failed piles


def no_angle(table: pd.DataFrame) -> pd.Series:
    """Rows without an angle of repose: failed piles and ok piles the image method could not measure."""
    return (table["status"] != "ok") | table["angle_deg"].isna()


def failure_text(table: pd.DataFrame, label: str = "run") -> str:
    """'run 3 (clogged: funnel jammed …); …' for every row without an angle."""
    parts = []
    bad = pd.concat(
        [table[table["status"] != "ok"], table[(table["status"] == "ok") & table["angle_deg"].isna()]]
    )
    for _, r in bad.iterrows():
        why = r["reason"] if r["status"] != "ok" else "no angle measured"
        parts.append(f"{label} {r[label]} ({r['status']}: {str(why)[:90]})")
    return "; ".join(parts)


def refuse_failed(stage: str, table: pd.DataFrame, out: Path, n_total: int, hint: str, label: str = "run"):
    """A UserError naming every pile without an angle (nothing is imputed); returns when there is none."""
    n_bad = int(no_angle(table).sum())
    if n_bad == 0:
        return
    retry = (
        " crashed/timed-out runs can be retried with --retry-failed;"
        if table["status"].isin(["crashed", "timeout"]).any()
        else ""
    )
    raise UserError(
        f"{stage}: {n_bad} of {n_total} piles have no angle of repose — {failure_text(table, label)}. "
        f"A clogged or run-off pile has no angle, so the stage is not analysed (nothing is imputed);"
        f"{retry} {hint} (all runs in {out / 'runs.csv'})"
    )
