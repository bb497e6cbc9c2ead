"""Re-run the recorded polydisperse world's four commands on its recorded runs and keep only what they read.

    PYTHONPATH=. python tests/data/rerun_poly_world.py WORK_DIR [--jobs N]

For a change that needs some new runs (e.g. new seeds for extend's surrogate points) without the ~400
piles of record_poly_world.py: the recording is copied to WORK_DIR/w, compare, diagnose, extend and plan
run there (missing runs are simulated), and every run they read, old or new, is recorded into
tests/data/hidden_polydisperse; runs no command reads any more are left out. 2026-12-17: 150 new
piles, 204 kept, 42 min on two shared cores; 2026-12-18 (invert_gls in unit-box coordinates): 42 new,
204 kept, about 10 min. The recording is written into the tests/data of the checkout this script runs from.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from calib.sim import runner

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from record_poly_world import commands, run_command  # noqa: E402  (the same commands and --jobs as a full recording)


def rerun(work: Path) -> Path:
    world, kept = work / "w", work / "kept"
    for d in (world, kept):
        if d.exists():
            shutil.rmtree(d)
    shutil.copytree(HERE / "hidden_polydisperse", world)
    read: set[str] = set()
    load = runner.load_cached

    def noting(final, retry_failed):
        read.add(Path(final).name)
        return load(final, retry_failed)

    runner.load_cached = noting
    try:
        for args in commands(world):
            run_command(args)
    finally:
        runner.load_cached = load
    shutil.copytree(world, kept, ignore=shutil.ignore_patterns("runs"))
    (kept / "st" / "runs").mkdir()
    for run in (world / "st" / "runs").iterdir():
        if run.name in read and (run / "result.json").is_file():
            shutil.copytree(run, kept / "st" / "runs" / run.name)
    return kept


if __name__ == "__main__":
    kept = rerun(Path(sys.argv[1]))
    from record_world import record

    print(record(kept, HERE / "hidden_polydisperse"), "runs recorded")
