"""Re-record the tiny recorded piles (pile_x0_1e5, pile_x0_1.3e5, pile_x0_2e5, clogged_x0_2e5) from real runs.

    PYTHONPATH=. nice -n 10 python tests/data/record_piles.py WORK_DIR
    PYTHONPATH=. python tests/data/record_piles.py --remeasure

Runs `snowcal simulate` on a fresh tiny study in WORK_DIR/S (the same commands as tests/data/README.md)
and copies final.vtk, spec.json, series.txt, screen.txt and result.json of each run into tests/data.
--remeasure: no LIGGGHTS run; measures the recorded dumps again with the current measuring code
(`runner.remeasure`) and rewrites each result.json, for a deliberate change of the measurement.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

from calib.model.presets import init_study
from calib.model.study import load
from calib.sim import runner
from calib.sim.simulate import simulate
from calib.sim.spec import RunSpec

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


def remeasure_all() -> None:
    for name in PILES:
        src = HERE / name
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp) / name
            shutil.copytree(src, work)
            spec = RunSpec.from_dict(json.loads((work / "spec.json").read_text()))
            res = runner.RunResult.from_dict(json.loads((work / "result.json").read_text()), cached=True)
            res.run_dir = str(work)
            res = runner.remeasure(spec, work, res)
            rec = res.to_dict()
            rec["run_dir"] = json.loads((src / "result.json").read_text())["run_dir"]
            (src / "result.json").write_text(json.dumps(rec, indent=1) + "\n")
        print(name, res.status, res.observables.get("n_kept"), res.observables.get("sector_mean_deg"))


if __name__ == "__main__":
    if sys.argv[1:] == ["--remeasure"]:
        remeasure_all()
    else:
        main(Path(sys.argv[1]))
