"""Re-record the single hidden-effect runs of tests/data/hidden on the current deck and code.

    PYTHONPATH=. nice -n 10 python tests/data/record_hidden.py WORK_DIR

Each folder's spec is rebuilt by make_spec from its recorded inputs (parameters, seed, effects,
apparatus, conditions; the tiny study's material), run once, and its spec.json, in.deck and a
trimmed result.json written back.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from calib.model.presets import init_study
from calib.model.study import load
from calib.sim.runner import run_pile
from calib.sim.spec import RunSpec, make_spec

HERE = Path(__file__).parent / "hidden"
KEEP = (
    "mean_deg",
    "left_deg",
    "right_deg",
    "sector_mean_deg",
    "height_mm",
    "n_kept",
    "n_inserted",
    "mass_kept_g",
    "discharge_s",
)


def main(work: Path) -> None:
    if not (work / "st" / "study.toml").exists():
        init_study(work / "st", "tiny")
    st = load(work / "st")
    for name in ("polydisperse", "sintering", "polydisperse_p5.5"):
        folder = HERE / name
        old = RunSpec.from_dict(json.loads((folder / "spec.json").read_text()))
        spec = make_spec(
            st,
            old.values,
            seed=old.seed,
            seed_rule="replicate",
            effects=old.effects,
            apparatus_overrides=old.apparatus,
            conditions=old.conditions,
            radius=old.material["radius"],
        )
        assert spec.material == old.material, (name, spec.material, old.material)
        spec = RunSpec.from_dict({**spec.to_dict(), "study_name": old.study_name})
        r = run_pile(spec, work / "runs")
        run = Path(r.run_dir)
        shutil.copy2(run / "in.deck", folder / "in.deck")
        shutil.copy2(run / "spec.json", folder / "spec.json")
        rec = {
            k: v
            for k, v in r.to_dict().items()
            if k in ("key", "status", "seed", "np", "build", "values", "steps")
        }
        rec["observables"] = {
            k: r.observables[k] for k in KEEP if k in r.observables and r.observables[k] == r.observables[k]
        }  # NaN (no pile) left out
        (folder / "result.json").write_text(json.dumps(rec, indent=1) + "\n")
        print(name, r.status, r.steps, rec["observables"])


if __name__ == "__main__":
    main(Path(sys.argv[1]))
