"""The routes chained: the paper's ([scan] → screening → ascent → CCD + outliers → optimum + verification)
and the recommended one (seek: one noise-aware stage)."""

from __future__ import annotations

import time
from collections.abc import Callable

from calib.model.study import Study
from calib.model.studyfile import study_file
from calib.route.ascent import run_ascent
from calib.route.ccd import run_ccd
from calib.route.optimum import optimize
from calib.route.results import RouteResult, StageResult
from calib.route.scan import scan_cohesion
from calib.route.screening import run_pb
from calib.route.seek import Options, seek
from calib.route.stage import RunFn, results_dir


def run_route(
    study: Study,
    run: RunFn,
    study_path,
    scan: bool = False,
    scan_points: int = 7,
    design: str = "pb",
    pb_replicates: int = 1,
    steps: int = 6,
    ascent_replicates: int = 1,
    beyond: int = 0,
    centre: int = 14,
    alpha: str | float = "rotatable",
    bounds: str = "refuse",
    outlier_rule: str = "paper",
    max_rounds: int = 3,
    verify: int = 3,
    drop_failed: bool = False,
    on_stage: Callable[[str, StageResult], None] | None = None,
) -> RouteResult:
    """Chain the stages; returns the route's totals (its `stage_results`: each stage's result), written to
    `results/calibrate.json`, and calls `on_stage(name, result)` as each stage finishes. Each stage writes
    its folder; a re-run reuses every cached pile, so an interrupted route resumes cheaply."""
    t0 = time.perf_counter()
    stages: list[tuple[str, Callable[[], StageResult]]] = []
    if scan:
        stages.append(("scan", lambda: scan_cohesion(study, run, points=scan_points)))
    stages += [
        ("pb", lambda: run_pb(study, run, design=design, replicates=pb_replicates, x0_from_scan=scan)),
        ("ascent", lambda: run_ascent(study, run, steps=steps, replicates=ascent_replicates, beyond=beyond)),
        (
            "ccd",
            lambda: run_ccd(
                study,
                run,
                centre=centre,
                alpha=alpha,
                bounds=bounds,
                outlier_rule=outlier_rule,
                max_rounds=max_rounds,
                drop_failed=drop_failed,
            ),
        ),
        ("optimize", lambda: optimize(study, run, study_file=study_file(study_path), verify=verify)),
    ]
    done: dict[str, StageResult] = {}
    for name, stage in stages:
        done[name] = stage()
        if on_stage:
            on_stage(name, done[name])
    total = RouteResult(
        stages=list(done),
        wall_s=time.perf_counter() - t0,
        dem_runs=sum(s.dem_runs for s in done.values()),
        piles=sum(s.piles for s in done.values()),
        stage_results=done,
    )
    total.save(results_dir(study) / "calibrate.json")
    return total


def run_seek_route(
    study: Study,
    run: RunFn,
    study_path,
    options: Options | None = None,
    on_stage: Callable[[str, StageResult], None] | None = None,
) -> RouteResult:
    """The recommended route: the seek stage alone (calls `on_stage('seek', result)`); returns its totals
    and writes them to `results/calibrate.json` like `run_route`."""
    t0 = time.perf_counter()
    res = seek(study, run, study_file=study_file(study_path), options=options)
    if on_stage:
        on_stage("seek", res)
    total = RouteResult(
        route="seek",
        stages=["seek"],
        wall_s=time.perf_counter() - t0,
        dem_runs=res.dem_runs,
        piles=res.piles,
        target_reached=res.target_reached,
        stage_results={"seek": res},
    )
    total.save(results_dir(study) / "calibrate.json")
    return total
