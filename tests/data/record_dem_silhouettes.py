"""Copy the silhouettes of real truth piles (a `synth` run's provenance) into tests/data/dem_silhouettes.

Usage: python tests/data/record_dem_silhouettes.py SET_DIR [SET_DIR ...]   (each holds m.provenance.json)
Each pile's `silhouette.png` is the runner's rendering of the settled LIGGGHTS pile; `index.csv` keeps
its recorded observables and the platform row the runner measured it with (recovered as the row at which
the silhouette's traditional angle equals the recorded one exactly).
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path

import cv2

from calib.measure import repose

OUT = Path(__file__).parent / "dem_silhouettes"


def trad_at(sil, row: int) -> float:
    """The traditional angle of a silhouette measured with its platform at `row`, as the runner does."""
    return repose.measure_mask(sil > 127, platform_row=row).traditional_deg


def main(dirs):
    OUT.mkdir(exist_ok=True)
    rows = []
    for d in map(Path, dirs):
        prov = json.loads((d / "m.provenance.json").read_text())
        for r in prov["runs"]:
            run = Path(r["deck"]).parent
            sil = cv2.imread(str(run / "silhouette.png"), cv2.IMREAD_GRAYSCALE)
            o = r["observables"]
            guess = int(repose.measure_image(sil).platform_row)
            row0 = min(
                range(max(guess - 20, 1), min(guess + 21, sil.shape[0])),
                key=lambda k: abs(
                    repose.measure_mask(sil > 127, platform_row=k).traditional_deg - o["traditional_deg"]
                ),
            )
            got = trad_at(sil, row0)
            assert abs(got - o["traditional_deg"]) < 1e-9, (run, got, o["traditional_deg"])
            name = f"{d.name}_{r['experiment']}_{r['run_key'][:8]}.png"
            shutil.copy(run / "silhouette.png", OUT / name)
            rows.append(
                dict(
                    file=name,
                    platform_row=row0,
                    **{k: o[k] for k in ("traditional_deg", "left_deg", "right_deg")},
                )
            )
    with open(OUT / "index.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


if __name__ == "__main__":
    main(sys.argv[1:])
