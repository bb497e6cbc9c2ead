"""Record large real piles (run folders of `snowcal simulate`) into tests/data/large_piles.

    python tests/data/record_large.py RUN_DIR [RUN_DIR ...]

Each RUN_DIR is a finished run (result.json, spec.json, final.vtk). It is re-measured first if its
observables predate the current measuring code, then final.npz (every grain), spec.json and result.json
are copied to large_piles/d<grains across>_<overrides>_s<seed>. The dumps themselves stay behind.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from calib.sim import runner  # noqa: E402
from calib.sim.spec import RunSpec  # noqa: E402

BASE = {"X0": 120000.0, "X1": 0.25, "X2": 0.5, "X3": 0.125, "X4": 0.25, "X5": 0.4, "X6": 0.125}


def name_of(spec: RunSpec) -> str:
    across = round(spec.apparatus["platform_diameter"] / (2 * spec.material["radius"]))
    changed = [f"{k}_{v:g}" for k, v in sorted(spec.values.items()) if BASE.get(k) != v]
    return "_".join([f"d{across}", *changed, f"s{spec.seed}"])


def record(run: Path, dest_root: Path) -> Path:
    spec = RunSpec.from_dict(json.loads((run / "spec.json").read_text()))
    res = runner.load_cached(run, retry_failed=False)
    if res is None or res.status != "ok":
        raise SystemExit(f"{run}: not a finished ok run")
    if runner.is_stale(res):
        res = runner.remeasure(spec, run, res)
    dest = dest_root / name_of(spec)
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("final.npz", "spec.json", "result.json"):
        shutil.copy2(run / f, dest / f)
    return dest


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(record(Path(arg), HERE / "large_piles"))
