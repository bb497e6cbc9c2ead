"""Re-record the tiny recorded piles (pile_x0_1e5, pile_x0_1.3e5, pile_x0_2e5, clogged_x0_2e5) from real runs.

    PYTHONPATH=. nice -n 10 python tests/data/record_piles.py WORK_DIR

Runs `snowcal simulate` on a fresh tiny study in WORK_DIR/S (the same commands as tests/data/README.md)
and copies final.vtk, spec.json, series.txt, screen.txt and result.json of each run into tests/data.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from calib.model.presets import init_study
from calib.model.study import load
from calib.sim.simulate import simulate

HERE = Path(__file__).parent
# folder -> (overrides, replicates, which replicate to keep)
PILES = {
    "pile_x0_1e5": ({}, 1, 0),
    "pile_x0_1.3e5": ({"X0": 1.3e5}, 1, 0),
    "pile_x0_2e5": ({"X0": 2e5}, 2, 1),
    "clogged_x0_2e5": ({"X0": 2e5}, 2, 0),
}
FILES = ("final.vtk", "spec.json", "series.txt", "screen.txt", "result.json")


def main(work: Path) -> None:
    if not (work / "S" / "study.toml").exists():
        init_study(work / "S", "tiny")
    st = load(work / "S")
    for name, (over, reps, keep) in PILES.items():
        res = simulate(st, over, replicates=reps)[keep]
        dest = HERE / name
        if dest.exists():
            shutil.rmtree(dest)
        dest.mkdir()
        for f in FILES:
            shutil.copy2(Path(res.run_dir) / f, dest / f)
        print(
            name, res.status, res.seed, res.observables.get("n_kept"), res.observables.get("sector_mean_deg")
        )


if __name__ == "__main__":
    main(Path(sys.argv[1]))
