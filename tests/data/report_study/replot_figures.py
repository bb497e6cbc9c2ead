"""Redraw the recorded study's contour, level-set and ascent figures with the current plotting code.

No LIGGGHTS: the final CCD model is refitted from groups.csv (the last outlier group, as the stage did).
`PYTHONPATH=. python tests/data/report_study/replot_figures.py tests/data/report_study/st/results`
"""

import json
import sys
from pathlib import Path

import pandas as pd

from calib.stats.optimize import level_set
from calib.stats.rsm import QuadraticRSM
from calib.viz.plots_route import ascent_path_plot
from calib.viz.plots_stats import contour_plots, level_set_plot


def main(res: Path) -> None:
    st = json.loads((res / "ccd/stage.json").read_text())
    g = pd.read_csv(res / "ccd/groups.csv")
    ranges = {k: tuple(v) for k, v in st["ranges"].items()}
    last = max(int(c[5:-4]) for c in g.columns if c.startswith("theta") and c.endswith("_deg"))
    y, w = g[f"theta{last}_deg"].to_numpy(float), g[f"n_rep{last}"].to_numpy(float)
    m = QuadraticRSM(st["factors"]).fit(g[st["factors"]], y, w)
    contour_plots(m, res / "ccd/contours.png", ranges=ranges, target=st["target_deg"])
    level_set_plot(level_set(m, st["target_deg"], ranges=ranges), res / "optimize/level_set.png")
    a = json.loads((res / "ascent/stage.json").read_text())
    steps, table = pd.read_csv(res / "ascent/path.csv"), pd.read_csv(res / "ascent/runs.csv")
    ascent_path_plot(steps, table, a["target_deg"], res / "ascent/ascent.png", a["best_step"])


if __name__ == "__main__":
    main(Path(sys.argv[1]))
