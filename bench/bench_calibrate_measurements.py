"""Coverage of the trust-region calibration on worlds with a known truth -> bench/calibrate_measurements.md.

Three independent analytic worlds (calib.datasets.worlds: a sigmoid cliff with correlated Gaussian pile
noise; a power law with Student-t / multiplicative noise and a model discrepancy; a mean a quadratic
fits exactly, with skewed pile noise), the truth outside
the first box in both parameters. Per world: N repeats (new measurements and new piles each), the
share that converged, ended interior, the 90 % interval coverage per parameter (with its binomial SE),
mean rounds and piles. Each world three ways: pile noise of its own per pile (seed share 0); 80 % of a
pile's noise variance fixed by its seed (seed share 0.8, as DEM seeds fix the packing) with the loop's
seeds per surrogate point; and the same with the seeds shared across points, as the loop did before
2026-12-17 (`shared`). The verification column is the share of verification tests at the optimum that
rejected at alpha = 0.01 (its size where the surrogate is right). Usage:
python bench/bench_calibrate_measurements.py [N]   (the table in the .md: N = 200)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from calib.datasets import worlds as W  # noqa: E402
from calib.stats import trust  # noqa: E402

WORLDS = {
    "cliff": (W.cliff, [6e4, 0.06], [1.4e5, 0.16]),
    "powerlaw": (W.powerlaw, [0.2, 0.0], [0.5, 0.1]),
    "smooth": (W.smooth, [0.1, 0.6], [0.3, 0.9]),
}


CHANGES = [
    "## Changes",
    "",
    "- 2026-12-22: the reported interval is the profile interval over the surrogate, its prediction",
    "  covariance taken at each value tried (`surrogate.profile_interval`), and a verified optimum whose",
    "  interval runs past the searched range (half a box width beyond the box) widens the box by its width",
    "  on that side and repeats the round, at most twice (`trust.MAX_EXTEND`). Gauss-Newton stays beside",
    "  it. New third world `smooth`, whose mean a quadratic fits exactly (skewed pile noise). Before, share",
    "  0: Gauss-Newton covered the cliff 0.775 / 0.738 (last stop, 200 repeats), the smooth world",
    "  0.80 / 0.56 with mean z -0.36 / +1.57 (seeds 5000..). On the smooth world the cause is plain: the",
    "  surrogate's slope in the weakly acting X1 is noise (43 against a true 3.8 deg per unit at one",
    "  condition: a high-leverage axis pile 3.5 SD high under the skewed noise), so Gauss-Newton reads X1",
    "  as pinned (SD 0.027, where the true model gives the same data 0.10); the fit with the true model",
    "  covers 0.95 / 0.95. The profile alone, without the extension rounds (100 repeats, smooth / cliff /",
    "  power law): searched a box width beyond the box 0.94 / 0.95, 0.94 / 0.93, 0.88 / 0.91 but 2-4x wider",
    "  than Gauss-Newton; half a width beyond 0.92 / 0.85, 0.94 / 0.89, 0.88 / 0.87, about 2x wider, its",
    "  ends at that range in about half the repeats (a quadratic's error grows fast beyond its points);",
    "  inside the box only, ends at its edge in 40-80 %. With the extension rounds the ends are open in",
    "  0-4 % and the widths are 1.1-1.4x Gauss-Newton's. Cost: piles about 267 -> 350 on the cliff",
    "  (+31 %), 493 -> 511 on the power law, 378 -> 461 on the smooth world, share 0.",
    "  Not met: smooth X1 covers 0.81 (0.028) with SD of z 1.9 (the slope noise is not all in the profile);",
    "  mean z +0.5 on the cliff (the fit with the true model: +0.03, so it is the quadratic's shape on the",
    "  sigmoid) and +0.29 for X2 on the power law (true model: +0.31, the discrepancy's pseudo-truth).",
    "  On DEM (`calib.validate.extend`) the extension rounds are off for now (`max_extend=0`): the recorded",
    "  worlds hold the runs of the loop without them.",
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
        iv, gn = r["interval"], r["interval_gauss_newton"]
        q = r["fit"]["quantile"]
        err = r["theta"] - w.truth
        # z against the interval's own half-width on the truth's side (its SD equivalent)
        side = np.where(err > 0, r["theta"] - iv[:, 0], iv[:, 1] - r["theta"])
        rows.append(
            {
                "conv": r["converged"],
                "interior": not any(b and not lim for b, lim in zip(r["at_bound"], r["at_limit"])),
                "cover": (iv[:, 0] <= w.truth) & (w.truth <= iv[:, 1]),
                "z": err / r["sd"],
                "zp": err / np.maximum(side / q, 1e-300),
                "cover_gn": (gn[:, 0] <= w.truth) & (w.truth <= gn[:, 1]),
                "half_gn": (gn[:, 1] - gn[:, 0]) / 2,
                "open": np.asarray(r["interval_open"]).any(axis=1),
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
        f"({n} repeats per world and seeding; analytic stand-ins, not DEM:",
        "`calib.datasets.worlds`, three independent constructions). The first box excludes the truth in both",
        "parameters. The reported 90 % interval is the profile interval with the surrogate's prediction",
        "covariance taken at each value tried (`surrogate.profile_interval`); the Gauss-Newton interval",
        "(estimate +- t(M - d) SD) is beside it. z = (estimate - truth) / SD, with the SD the interval's",
        "half-width on the truth's side over t (for Gauss-Newton its SD). SE of a coverage =",
        "sqrt(p (1 - p) / n). Open: share of repeats with an interval end left at the searched range (the",
        "fitted box widened by half its width each side) short of a physical limit.",
        "",
        "| world | seeds | parameter | truth | first box | converged | coverage 90 % (SE) | mean z | SD of z "
        "| median half-width | open | Gauss-Newton: coverage | mean z | SD of z | median half-width "
        "| rounds | piles | verification rejects (tests) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ways = [("share 0", 0.0, False), ("share 0.8, per point", 0.8, False), ("share 0.8, shared", 0.8, True)]
    for name, (label, share, shared) in ((nm, wy) for nm in WORLDS for wy in ways):
        w, lo, hi, rows = run(name, n, seed_share=share, shared=shared)
        ver = np.array([p for r in rows for p in r["ver"]])
        keys = ("cover", "cover_gn", "z", "zp", "half", "half_gn", "open")
        col = {k: np.array([r[k] for r in rows]) for k in keys}
        for i, p in enumerate(w.names):
            c, g = col["cover"][:, i].mean(), col["cover_gn"][:, i].mean()
            lines.append(
                f"| {name} | {label} | {p} | {w.truth[i]:.4g} | [{lo[i]:.4g}, {hi[i]:.4g}] | "
                f"{np.mean([r['conv'] for r in rows]):.2f} | "
                f"{c:.3f} ({np.sqrt(c * (1 - c) / n):.3f}) | {np.mean(col['zp'][:, i]):+.2f} | "
                f"{np.std(col['zp'][:, i]):.2f} | {np.median(col['half'][:, i]):.3g} | "
                f"{np.mean(col['open'][:, i]):.2f} | "
                f"{g:.3f} | {np.mean(col['z'][:, i]):+.2f} | {np.std(col['z'][:, i]):.2f} | "
                f"{np.median(col['half_gn'][:, i]):.3g} | "
                f"{np.mean([r['rounds'] for r in rows]):.1f} | {np.mean([r['piles'] for r in rows]):.0f} | "
                f"{np.mean(ver < 0.01):.3f} ({len(ver)}) |"
            )
    lines += ["", f"Wall time {time.perf_counter() - t0:.0f} s (shared machine).", "", *CHANGES]
    out = Path(__file__).with_name("calibrate_measurements.md")
    out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
