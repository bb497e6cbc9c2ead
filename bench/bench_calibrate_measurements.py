"""Coverage of the trust-region calibration on worlds with a known truth -> bench/calibrate_measurements.md.

Two independent analytic worlds (calib.validate.worlds: a sigmoid cliff with correlated Gaussian pile
noise; a power law with Student-t / multiplicative noise and a model discrepancy), the truth outside
the first box in both parameters. Per world: N repeats (new measurements and new piles each), the
share that converged, ended interior, the 90 % interval coverage per parameter (with its binomial SE),
mean rounds and piles. Usage: python bench/bench_calibrate_measurements.py [N]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from calib.stats import trust  # noqa: E402
from calib.validate import worlds as W  # noqa: E402

WORLDS = {"cliff": (W.cliff, [6e4, 0.06], [1.4e5, 0.16]), "powerlaw": (W.powerlaw, [0.2, 0.0], [0.5, 0.1])}


def run(name, n, seed0=1000):
    make, lo, hi = WORLDS[name]
    w = make()
    rows = []
    for rep in range(n):
        pb = W.problem(w, np.random.default_rng(seed0 + rep), lo, hi)
        r = trust.solve(pb)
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
        "`calib.validate.worlds`). The first box excludes the truth in both parameters. 90 % intervals:",
        "estimate +- q SD, q = t(M - d). SE of a coverage = sqrt(p (1 - p) / n).",
        "",
        "| world | parameter | truth | first box | converged | interior | coverage 90 % (SE) | SD of z "
        "| median half-width | rounds | piles |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in WORLDS:
        w, lo, hi, rows = run(name, n)
        cov = np.array([r["cover"] for r in rows])
        z = np.array([r["z"] for r in rows])
        half = np.array([r["half"] for r in rows])
        for i, p in enumerate(w.names):
            c = cov[:, i].mean()
            lines.append(
                f"| {name} | {p} | {w.truth[i]:.4g} | [{lo[i]:.4g}, {hi[i]:.4g}] | "
                f"{np.mean([r['conv'] for r in rows]):.2f} | {np.mean([r['interior'] for r in rows]):.2f} | "
                f"{c:.3f} ({np.sqrt(c * (1 - c) / n):.3f}) | {np.std(z[:, i]):.2f} | "
                f"{np.median(half[:, i]):.3g} | "
                f"{np.mean([r['rounds'] for r in rows]):.1f} | {np.mean([r['piles'] for r in rows]):.0f} |"
            )
    lines += ["", f"Wall time {time.perf_counter() - t0:.0f} s (shared machine).", ""]
    out = Path(__file__).with_name("calibrate_measurements.md")
    out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
