"""The camera route's traditional angle against the runner's exact one: photographs (synth's photo_like)
of the recorded DEM silhouettes in tests/data/dem_silhouettes, plus any synth sets given, measured by
the calib on sys.path; writes a CSV of errors, or plots two such CSVs (before / after a change).

    python bench/camera_route.py errors OUT.csv [SET_DIR ...]
    python bench/camera_route.py plot BEFORE.csv AFTER.csv OUT.png
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def errors(out: str, sets: list[str]) -> None:
    from calib.datasets.synth import photo_like
    from calib.measure import repose

    rows = []
    folder = ROOT / "tests" / "data" / "dem_silhouettes"
    rng = np.random.default_rng(0)
    for r in csv.DictReader(open(folder / "index.csv")):
        sil = cv2.imread(str(folder / r["file"]), cv2.IMREAD_GRAYSCALE)
        for k in range(2):
            p = repose.measure_image(photo_like(sil, rng))
            rows.append(("recorded", f"{r['file']}#{k}", p.traditional_deg - float(r["traditional_deg"])))
    for d in map(Path, sets):
        prov = json.loads((d / "m.provenance.json").read_text())
        image = {m["experiment"]: m["image"] for m in csv.DictReader(open(d / "m.csv"))}
        for run in prov["runs"]:
            p = repose.measure_image(str(d / image[run["experiment"]]))
            rows.append(
                (
                    "live",
                    f"{d.name}/{run['experiment']}",
                    p.traditional_deg - run["observables"]["traditional_deg"],
                )
            )
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["source", "photo", "error_deg"])
        w.writerows(rows)


def plot(before: str, after: str, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    read = lambda p: {
        s: np.array([float(r["error_deg"]) for r in csv.DictReader(open(p)) if r["source"] == s])
        for s in ("live", "recorded")
    }  # noqa: E731
    b, a = read(before), read(after)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=False)
    bins = np.arange(-5.25, 5.3, 0.5)
    for ax, src, title in zip(
        axes,
        ("live", "recorded"),
        ("photos of 16 live synth sets", "recorded DEM silhouettes, 2 photos each"),
    ):
        if not len(b[src]):
            ax.set_visible(False)
            continue
        for v, lab, c in ((b[src], "before", "tab:red"), (a[src], "after", "tab:blue")):
            ax.hist(
                np.clip(v, -5, 5),
                bins=bins,
                alpha=0.55,
                color=c,
                label=f"{lab}: mean {v.mean():+.2f}, mean |e| {np.abs(v).mean():.2f} deg",
            )
        ax.axvline(0, color="k", lw=0.8)
        ax.set_title(f"{title} (n = {len(a[src])})", fontsize=9)
        ax.set_xlabel("photo - runner, traditional angle (deg)")
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("photos")
    fig.suptitle("The platform's top found at the band's half level: the camera route's bias", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    if sys.argv[1] == "errors":
        errors(sys.argv[2], sys.argv[3:])
    else:
        plot(*sys.argv[2:5])
