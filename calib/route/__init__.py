"""The calibration routes: the paper's, one module per stage (scan → screening → ascent → CCD + outliers →
optimum), and the recommended one, `seek` (one parameter, a pooled surrogate, verification by CI).

Every stage reads the files the previous stage wrote under `<study>/results/<stage>/` and writes its own (CSV,
JSON, PNG), so any stage can be re-run or inspected alone. Simulations go through an injectable
`run(specs, label)` callable (default `make_runner`: `calib.sim.batch.run_batch` on the study's run cache, so
a re-run stage reuses every finished pile). Each stage returns its result object (calib.route.results), whose
`to_json()` is the stage's stage.json and whose `summary()` renders it.

Failed piles (clogged / run-off / crashed / timeout) have no angle of repose. Screening and the CCD refuse to
analyse a design with failed runs (the error names every failed run and its reason); nothing is imputed.
`run_ccd` can drop them only when asked (`drop_failed=True`), and then lists them in its result.
"""

from calib.model.studyfile import calibrated_toml, study_file, write_calibrated
from calib.route.ascent import run_ascent
from calib.route.ccd import PHYSICAL_BOUNDS, load_ccd_model, run_ccd
from calib.route.chain import run_route, run_seek_route
from calib.route.optimum import optimize
from calib.route.results import (
    AscentResult,
    CCDResult,
    OptimumResult,
    RouteResult,
    ScanResult,
    ScreeningResult,
    SeekResult,
    StageResult,
    Summary,
    result_from_json,
)
from calib.route.scan import scan_cohesion
from calib.route.screening import run_pb
from calib.route.seek import RESPONSES as SEEK_RESPONSES
from calib.route.seek import Options as SeekOptions
from calib.route.seek import seek
from calib.route.stage import (
    RESPONSE,
    ROUTES,
    STAGES,
    RunFn,
    all_values,
    make_runner,
    mid,
    read_stage,
    results_dir,
    study_ranges,
    write_json,
)

__all__ = [
    "scan_cohesion",
    "run_pb",
    "run_ascent",
    "run_ccd",
    "optimize",
    "run_route",
    "run_seek_route",
    "seek",
    "SeekOptions",
    "SEEK_RESPONSES",
    "SeekResult",
    "ROUTES",
    "load_ccd_model",
    "make_runner",
    "read_stage",
    "results_dir",
    "all_values",
    "study_ranges",
    "mid",
    "write_json",
    "RESPONSE",
    "STAGES",
    "RunFn",
    "PHYSICAL_BOUNDS",
    "StageResult",
    "ScanResult",
    "ScreeningResult",
    "AscentResult",
    "CCDResult",
    "OptimumResult",
    "RouteResult",
    "Summary",
    "result_from_json",
    "study_file",
    "calibrated_toml",
    "write_calibrated",
]
