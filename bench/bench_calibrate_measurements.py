"""Coverage of the trust-region calibration on worlds with a known truth -> bench/calibrate_measurements.md.

Two independent analytic worlds (calib.datasets.worlds: a sigmoid cliff with correlated Gaussian pile
noise; a power law with Student-t / multiplicative noise and a model discrepancy), the truth outside
the first box in both parameters. Per world: N repeats (new measurements and new piles each), the
share that converged, ended interior, the 90 % interval coverage per parameter (with its binomial SE),
mean rounds and piles. Each world three ways: pile noise of its own per pile (seed share 0); 80 % of a
pile's noise variance fixed by its seed (seed share 0.8, as DEM seeds fix the packing) with the loop's
seeds per surrogate point; and the same with the seeds shared across points, as the loop did before
2026-12-17 (`shared`). The verification column is the share of verification tests at the optimum that
rejected at alpha = 0.01 (its size where the surrogate is right). Usage:
python bench/bench_calibrate_measurements.py [N]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from calib.datasets import worlds as W  # noqa: E402
from calib.stats import trust  # noqa: E402

WORLDS = {"cliff": (W.cliff, [6e4, 0.06], [1.4e5, 0.16]), "powerlaw": (W.powerlaw, [0.2, 0.0], [0.5, 0.1])}


CHANGES = [
    "## Changes",
    "",
    "- 2026-12-17: the loop gives every surrogate point seeds of its own (`trust.design_replicates`);",
    "  before, every point used replicates 0 .. R-1. The `share 0` rows are the same numbers as before",
    "  (bit-identical). With 80 % of a pile's variance fixed by its seed, shared seeds made the verification",
    "  at the optimum reject 15.8 % (cliff) and 33 % (power law) of its tests at alpha = 0.01, against 3.3 %",
    "  and 5.9 % with seeds per point, and cost 10-15 % more piles (more rounds). Their 90 % coverage was",
    "  higher (0.90-0.93 against 0.75-0.93): with one offset common to every point the surrogate's shape is",
    "  nearly exact, which hides the shortfall of the Gauss-Newton interval that is there without any seed",
    "  noise (share 0: SD of z 1.1-1.6, coverage 0.73-0.87). That under-coverage is the open problem, not",
    "  the seeding.",
    "- 2026-12-18: `invert_gls` minimises in unit-box coordinates (in raw units L-BFGS-B could stop with X0,",
    "  scale 1e5, short of its optimum beside a slope of scale 0.05), and intervals are cut at a parameter's",
    "  physical limit. Power law: every row the same. Cliff: the fit now reaches the chi2 minimum and its",
    "  intervals are 7-18 % narrower (median half-width of X0 at share 0: 1.65e4 -> 1.36e4); coverage fell",
    "  by 0.05 in both share-0 rows (slope 0.733 -> 0.683), rose by 0.02-0.05 in three rows, and the SD",
    "  of z rose in five of six (slope at share 0: 1.63 -> 1.97). Each coverage move is about one SE.",
    "  0.2 fewer rounds, 5 % fewer piles. The raw-unit stop had widened the intervals by accident; the",
    "  under-coverage of the Gauss-Newton interval is plainer now, and still the open problem.",
    "",
]


def shared_seeds(pb):
    """The loop's seeds before 2026-12-17: every surrogate point back on replicates 0 .. R-1 (the
    verification piles keep theirs)."""
    inner, base = pb.evaluate, trust.DESIGN_REPLICATE

    def evaluate(points, replicates):
        reps = np.asarray(replicates)
        return inner(points, np.where(reps >= base, (reps - base) % reps.shape[1], reps))

    pb.evaluate = evaluate
    return pb


def run(name, n, seed0=1000, seed_share=0.0, shared=False):
    make, lo, hi = WORLDS[name]
    w = make()
    rows = []
    for rep in range(n):
        pb = W.problem(w, np.random.default_rng(seed0 + rep), lo, hi, seed_share=seed_share)
        r = trust.solve(shared_seeds(pb) if shared else pb)
        iv = r["interval"]
        rows.append(
            {
                "conv": r["converged"],
                "interior": not any(b and not lim for b, lim in zip(r["at_bound"], r["at_limit"])),
                "cover": (iv[:, 0] <= w.truth) & (w.truth <= iv[:, 1]),
                "z": (r["theta"] - w.truth) / r["sd"],
                "rounds": len(r["rounds"]),
                "piles": r["piles"],
                "half": (iv[:, 1] - iv[:, 0]) / 2,
                "ver": [x["verification_p"] for x in r["rounds"] if x.get("verification_p") is not None],
            }
        )
    return w, lo, hi, rows


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 60
    t0 = time.perf_counter()
    lines = [
        "# Trust-region calibration against measurements: coverage on worlds with a known truth",
        "",
        f"`python bench/bench_calibrate_measurements.py {n}` "
        f"({n} repeats per world; analytic stand-ins, not DEM:",
        "`calib.datasets.worlds`). The first box excludes the truth in both parameters. 90 % intervals:",
        "estimate +- q SD, q = t(M - d). SE of a coverage = sqrt(p (1 - p) / n).",
        "",
        "| world | seeds | parameter | truth | first box | converged | interior | coverage 90 % (SE) "
        "| SD of z | median half-width | rounds | piles | verification rejects (tests) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ways = [("share 0", 0.0, False), ("share 0.8, per point", 0.8, False), ("share 0.8, shared", 0.8, True)]
    for name, (label, share, shared) in ((nm, wy) for nm in WORLDS for wy in ways):
        w, lo, hi, rows = run(name, n, seed_share=share, shared=shared)
        ver = np.array([p for r in rows for p in r["ver"]])
        cov = np.array([r["cover"] for r in rows])
        z = np.array([r["z"] for r in rows])
        half = np.array([r["half"] for r in rows])
        for i, p in enumerate(w.names):
            c = cov[:, i].mean()
            lines.append(
                f"| {name} | {label} | {p} | {w.truth[i]:.4g} | [{lo[i]:.4g}, {hi[i]:.4g}] | "
                f"{np.mean([r['conv'] for r in rows]):.2f} | {np.mean([r['interior'] for r in rows]):.2f} | "
                f"{c:.3f} ({np.sqrt(c * (1 - c) / n):.3f}) | {np.std(z[:, i]):.2f} | "
                f"{np.median(half[:, i]):.3g} | "
                f"{np.mean([r['rounds'] for r in rows]):.1f} | {np.mean([r['piles'] for r in rows]):.0f} | "
                f"{np.mean(ver < 0.01):.3f} ({len(ver)}) |"
            )
    lines += ["", f"Wall time {time.perf_counter() - t0:.0f} s (shared machine).", "", *CHANGES]
    out = Path(__file__).with_name("calibrate_measurements.md")
    out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
