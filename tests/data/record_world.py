"""Record a hidden-effect world (study, conditions, measurements, images, every run's record) as a fixture.

    python tests/data/record_world.py WORLD_DIR tests/data/hidden_polydisperse

WORLD_DIR holds st/study.toml, cond.csv, the measurements CSV(s) with their *_images folders and
provenance, and st/runs/ (the cache the commands filled). Each run keeps result.json and spec.json
only: the dumps are left out, so the recorded observables are used as they are (calib.runner
re-measures a cached run only when its dump is there).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from calib.sim.cache import write_record


def record(world: Path, dest: Path) -> int:
    if dest.exists():
        shutil.rmtree(dest)
    (dest / "st" / "runs").mkdir(parents=True)
    shutil.copy2(world / "st" / "study.toml", dest / "st" / "study.toml")
    for f in world.iterdir():
        if f.is_file() and (f.suffix == ".csv" or f.name.endswith(".provenance.json")):
            shutil.copy2(f, dest / f.name)
        elif f.is_dir() and f.name.endswith("_images"):
            shutil.copytree(f, dest / f.name)
    n = 0
    for run in sorted((world / "st" / "runs").iterdir()):
        if run.name.startswith(".") or not (run / "result.json").is_file():
            continue
        out = dest / "st" / "runs" / run.name
        out.mkdir()
        shutil.copy2(run / "spec.json", out / "spec.json")
        # the record's checksums name only the files kept (the dumps stay behind)
        rec = json.loads((run / "result.json").read_text())
        write_record(out, {k: v for k, v in rec.items() if k not in ("files", "digest")})
        n += 1
    return n


if __name__ == "__main__":
    print(record(Path(sys.argv[1]), Path(sys.argv[2])), "runs recorded")
