"""Benchmark the whole calibration route with real LIGGGHTS: DEM runs and wall time per stage, and the
final error.

    python bench/bench_calibrate.py                  # tiny preset, reduced counts (≈ 5–10 min on 2 cores)
    python bench/bench_calibrate.py --preset small   # the demo study with the full counts (hours)

Writes bench/calibrate.md (or --out). Every run starts from an empty run cache in a fresh folder
(--workdir), so the numbers are cold-cache costs. Tiny-preset angles are toys: the tiny study's target and
X0 range are set as in tests/e2e/test_calibrate_e2e.py so that piles neither clog nor run off.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from calib import route  # noqa: E402
from calib.cli.common import progress_bar  # noqa: E402
from calib.model.presets import init_study  # noqa: E402
from calib.model.study import load  # noqa: E402

sys.path.insert(0, str(HERE))
from recorded import kept_changes  # noqa: E402

TINY = {
    "target": 24.0,
    "x0": (1.2e5, 1.0e5, 1.4e5),
    "centre": 3,
    "max_rounds": 2,
    "verify": 2,
    "bounds": "clip",
}
SMALL = {"target": None, "x0": None, "centre": 14, "max_rounds": 3, "verify": 3, "bounds": "refuse"}


def make_study(folder: Path, preset: str, cfg: dict) -> Path:
    p = init_study(folder, preset)
    t = p.read_text()
    if cfg["target"] is not None:
        t = t.replace("angle_deg = 40.75", f"angle_deg = {cfg['target']}")
    if cfg["x0"] is not None:
        v, lo, hi = cfg["x0"]
        t = re.sub(r"value_J_m3 = [0-9.e+]+", f"value_J_m3 = {v}", t)
        t = re.sub(r"low_J_m3 = [0-9.e+]+", f"low_J_m3 = {lo}", t)
        t = re.sub(r"high_J_m3 = [0-9.e+]+", f"high_J_m3 = {hi}", t)
    p.write_text(t)
    return p


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", choices=["tiny", "small"], default="tiny")
    ap.add_argument("--workdir", default=None, help="folder for the study (default: a new temporary folder)")
    ap.add_argument("--out", default=str(HERE / "calibrate.md"))
    ap.add_argument("--centre", type=int, default=None)
    ap.add_argument("--max-rounds", type=int, default=None)
    ap.add_argument("--verify", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=None)
    a = ap.parse_args(argv)
    cfg = dict(TINY if a.preset == "tiny" else SMALL)
    for k in ("centre", "max_rounds", "verify"):
        if getattr(a, k) is not None:
            cfg[k] = getattr(a, k)
    work = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix=f"snowcal-bench-{a.preset}-"))
    path = make_study(work / "study", a.preset, cfg)
    st = load(path)
    run = route.make_runner(st, progress_factory=progress_bar, jobs=a.jobs)
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t0 = time.perf_counter()
    total = route.run_route(
        st,
        run,
        path,
        centre=cfg["centre"],
        max_rounds=cfg["max_rounds"],
        verify=cfg["verify"],
        bounds=cfg["bounds"],
    )
    wall = time.perf_counter() - t0
    out = total.stage_results  # each stage's result object, by stage name
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    rows = []
    for name in ("pb", "ascent", "ccd", "optimize"):
        s = out[name]
        rows.append(
            f"| {name} | {s['piles']} | {s['dem_runs']} | {s['wall_s']:.0f} | {s['liggghts_s']:.0f} |"
        )
    tot = total
    v = out["optimize"]["verification"]
    ccd = out["ccd"]
    ci = v.get("error_ci95_deg")
    lof_p = ccd["model"]["lack_of_fit_p"]
    lines = [
        "# Calibration route benchmark (`bench/bench_calibrate.py`)",
        "",
        f"Preset **{a.preset}**, {st.n_grains} grains per pile, target {st.target['angle_deg']:g}°; "
        f"{cores} cores, runs 2 at a time by default; LIGGGHTS from Debian; {platform.platform()}; "
        f"{time.strftime('%Y-%m-%d')}. Cold cache (fresh study folder). "
        f"Options: centre runs {cfg['centre']}, "
        f"≤ {cfg['max_rounds']} outlier re-run rounds ({ccd['outlier_rule']} rule), "
        f"{cfg['verify']} verification "
        f"piles, axial bounds {cfg['bounds']}. Load average at start {load0:.1f} / at end "
        f"{os.getloadavg()[0] if hasattr(os, 'getloadavg') else float('nan'):.1f} "
        "(wall times scale with other work on the machine).",
        "",
        "| stage | piles | new DEM runs | wall time (s) | LIGGGHTS time summed over runs (s) |",
        "|---|---|---|---|---|",
        *rows,
        f"| **whole route** | {tot['piles']} | {tot['dem_runs']} | {wall:.0f} | "
        f"{sum(out[n]['liggghts_s'] for n in ('pb', 'ascent', 'ccd', 'optimize')):.0f} |",
        "",
        f"- PB significant factors: {', '.join(out['pb']['significant']) or 'none'} "
        f"(error from {out['pb']['error_source']}, {out['pb']['error_df']} df); CCD factors: "
        f"{', '.join(ccd['factors'])}"
        + (f" — {'; '.join(out['ascent']['warnings'])}" if out["ascent"]["warnings"] else ""),
        f"- CCD: {ccd['n_design_runs']} design runs, {len(ccd['groups'])} group(s); {ccd['outlier_stop']}; "
        f"final R² {ccd['model']['r2']:.3f}, pred R² {ccd['model']['pred_r2']:.3f}, lack-of-fit p "
        f"{lof_p if lof_p is None else round(lof_p, 3)}",
        (
            "- **Target not reached inside the box**: nothing written; the verification (if any) is at "
            "the nearest setting"
            if not out["optimize"].get("target_reached", True)
            else "- Target reached inside the box"
        ),
        f"- Predicted angle at the optimum {out['optimize']['predicted_deg']:.2f}° (95 % PI "
        f"{out['optimize']['prediction_interval_deg'][0]:.2f}–{out['optimize']['prediction_interval_deg'][1]:.2f}°)",
        f"- **Verification: {v['n_ok']}/{v['piles']} piles, mean {v['mean_deg']:.2f}° (left−right "
        f"{v['left_minus_right_deg']:.2f}°), SEM {v['sem_deg']:.2f}°, error to target {v['error_deg']:+.2f}°"
        + (f" (95 % CI {ci[0]:+.2f} … {ci[1]:+.2f}°)" if ci else "")
        + "**",
        (
            "- Calibrated: "
            if out["optimize"].get("target_reached", True)
            else "- Nearest setting (not written): "
        )
        + ", ".join(f"{k} = {val:.4g}" for k, val in out["optimize"]["calibrated"].items()),
        "",
        "Tiny-preset angles are grain-scale toys (about 13 grains across the platform); these numbers "
        "measure the cost and the plumbing of the route, not the quality of a calibration. "
        "`--preset small` gives the demo's "
        "counts (PB 12 + ascent 6 + CCD 22–38 + re-runs + 3 verification ≈ 45–70 piles of ~1 min/core).",
        "",
    ]
    # the hand-written sections (Changes, the make demo runs) stay when the table is regenerated
    lines += kept_changes(Path(a.out))
    Path(a.out).write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
