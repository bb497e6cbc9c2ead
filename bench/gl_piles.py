"""Run a list of piles for bench/gl_driver.py (which lives in GrainLearning's own venv): one batch.

    python bench/gl_piles.py STUDY.toml IN.json OUT.json     # IN: [{"X0": v, "replicate": k}, ...]
OUT: [{"status": ..., "mean_deg": ...}, ...] in the order of IN; mean_deg holds the 8-view mean angle
(sector_mean_deg), the observable every method is verified by.
"""

from __future__ import annotations

import json
import math
import sys

import calib


def main(study_file: str, inp: str, out: str, jobs: int = 2) -> None:
    study = calib.load_study(study_file)
    todo = json.loads(open(inp).read())
    specs = [
        calib.make_spec(study, {"X0": p["X0"]}, replicate=p["replicate"], seed_rule="replicate") for p in todo
    ]
    runs = calib.run_batch(specs, study.root / "runs", jobs=jobs)
    rows = [{"status": r.status, "mean_deg": r.observables.get("sector_mean_deg", math.nan)} for r in runs]
    with open(out, "w") as fh:
        json.dump(rows, fh)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]) if len(sys.argv) > 4 else 2)
