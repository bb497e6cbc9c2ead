"""Measure the seek stage (the recommended route) on two synthetic worlds with a known root and pile noise.

Worlds (angle of X0 in J/m3, plus N(0, SD²) pile noise, SD 3° like a small-preset pile): a logistic cohesion
cliff (root 1.76e5, outside the tiny preset's first box 6e4..1.4e5, so the search must leave it) and a power
law (root 1.02e5, inside). Each repeat is a whole seek with its own seeds. Reported per world: share reached,
coverage of the true mean response at the value found by the verification's 95 % CI (among reached), share
whose CI covers the target, |true response − target|, piles spent. Writes bench/seek.md.
Usage: python bench/seek_coverage.py [--repeats 200] [--sd 3]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

import calib.route.seek as seek_module
from calib import route
from calib.model.presets import init_study
from calib.model.seeds import next_prime
from calib.model.study import load
from calib.sim.runner import RunResult

WORLDS = {
    "cliff": (lambda k: 20 + 30 / (1 + math.exp(-(k - 1.6e5) / 2.0e4)), 40.75),
    "power": (lambda k: 45 * (k / 2.0e5) ** 0.6, 30.0),
}


class Fake:
    def __init__(self, f, sd):
        self.f, self.sd = f, sd

    def __call__(self, specs, label):
        out = []
        for spec in specs:
            v = dict(spec.values)
            key = hashlib.sha256(json.dumps([v, spec.seed], sort_keys=True).encode()).hexdigest()[:20]
            y = self.f(v["X0"]) + np.random.default_rng(int(key[:12], 16)).normal(0, self.sd)
            out.append(
                RunResult(
                    status="ok",
                    reason="",
                    observables={"mean_deg": y, "sector_mean_deg": y, "left_deg": y, "right_deg": y},
                    key=key,
                    run_dir="",
                    seed=spec.seed,
                    np=1,
                    build="fake",
                    values=v,
                    wall_s=0.0,
                    liggghts_s=0.0,
                )
            )
        return out


def one(world: str, seed: int, sd: float, folder: Path) -> dict:
    f, target = WORLDS[world]
    p = init_study(folder / f"{world}{seed}", "tiny")
    text = p.read_text().replace("angle_deg = 40.75", f"angle_deg = {target}")
    p.write_text(text.replace("seed = 15485863", f"seed = {seed}"))
    r = route.seek(load(p), Fake(f, sd), study_file=p, write_back=False)
    v = r.verification
    ci = v.get("ci95_deg") or [math.nan, math.nan]
    true = f(r.value) if r.value is not None else math.nan
    return {
        "reached": r.target_reached,
        "covers_truth": bool(ci[0] <= true <= ci[1]),
        "covers_target": bool(v.get("covers_target")),
        "true_error": abs(true - target),
        "piles": r.piles,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--sd", type=float, default=3.0)
    ap.add_argument("--out", default=str(Path(__file__).with_name("seek.md")))
    a = ap.parse_args()
    seek_module.seek_plot = lambda *args, **kw: None  # the figure is not measured here
    rows, t0 = [], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for world in WORLDS:
            res = [one(world, next_prime(10007 + 7919 * i), a.sd, Path(tmp)) for i in range(a.repeats)]
            n = len(res)
            reached = [r for r in res if r["reached"]]
            share = np.mean([r["reached"] for r in res])
            cov = np.mean([r["covers_truth"] for r in reached]) if reached else math.nan
            err = np.array([r["true_error"] for r in reached])
            piles = np.array([r["piles"] for r in res])
            q1, med, q3 = np.percentile(piles, [25, 50, 75])
            rows.append(
                f"| {world} | {n} | {share:.3f} ± {math.sqrt(share * (1 - share) / n):.3f} | "
                f"{cov:.3f} ± {math.sqrt(cov * (1 - cov) / max(len(reached), 1)):.3f} | "
                f"{np.median(err):.2f} (90 % ≤ {np.percentile(err, 90):.2f}) | "
                f"{med:.0f} ({q1:.0f}–{q3:.0f}) |"
            )
    text = (
        "# The seek stage on synthetic worlds (bench/seek_coverage.py)\n\n"
        f"Pile noise SD {a.sd:g}°, tiny preset's first box, stage defaults (5 design values × 1 pile, "
        "verification batches from 4, tolerance 2°, budget 40). ± is the Monte Carlo SE.\n\n"
        "| world | repeats | reached | 95 % CI covers the true response at the value found (of reached) | "
        "|true response − target| °, median | piles, median (IQR) |\n|---|---|---|---|---|---|\n"
        + "\n".join(rows)
        + f"\n\nWall time {time.perf_counter() - t0:.0f} s.\n"
    )
    Path(a.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
