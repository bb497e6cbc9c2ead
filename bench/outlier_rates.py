"""Measure the paper's Q–Q/KDE outlier rule and the Bonferroni studentised test on synthetic 38-run CCD data.

Clean data = quadratic truth + N(0, σ²) noise. Ordinary residuals do not depend on the true coefficients and
both rules are scale-free, so the rates below hold for any quadratic truth and any σ on this design.
Writes bench/outliers.md.  Usage: python bench/outlier_rates.py [--n 2000] [--seed 0]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from calib.stats.design import central_composite
from calib.stats.outliers import iterate_outliers, paper_rule, studentized_outliers
from calib.stats.rsm import QuadraticRSM

FACTORS = ["A", "B", "C", "D"]
TRUTH = {"Intercept": 40.0, "A": 2.0, "B": -1.0, "C": 0.6, "D": 0.3, "A:C": 0.5, "D^2": 0.8, "A^2": -0.4}
SIGMA = 0.5


def truth(X: pd.DataFrame) -> np.ndarray:
    """The synthetic quadratic response surface (coded units)."""
    m = QuadraticRSM(FACTORS)
    M = m._matrix(X)
    beta = np.array([TRUTH.get(t, 0.0) for t in m.term_names])
    return M @ beta


def first_pass(design, y_all, plotting="hazen", bandwidth="scott"):
    """Flags of the paper rule, first pass, for each dataset (rows of y_all)."""
    X = design[FACTORS]
    flags = np.zeros(y_all.shape, bool)
    for d, y in enumerate(y_all):
        m = QuadraticRSM(FACTORS).fit(X, y)
        flags[d] = paper_rule(m.resid_, plotting=plotting, bandwidth=bandwidth).flags
    return flags


def iteration(design, y_all, rng, weighted=True, max_reruns=10):
    """Run the re-run/average loop; returns (groups used, stopped?, extra runs) per dataset."""
    X = design[FACTORS]
    mu = truth(X)
    out = []
    for y in y_all:
        rerun = lambda rows: mu[rows.index.to_numpy()] + rng.normal(0, SIGMA, len(rows))
        rounds = iterate_outliers(
            X.assign(y=y), FACTORS, "y", rerun=rerun, max_reruns=max_reruns, weighted=weighted
        )
        extra = int(rounds[-1].data["n_rep"].sum() - len(X))
        out.append((len(rounds), not rounds[-1].flagged, extra))
    return np.array(out)


def planted(design, rng, sizes, n):
    """Power of both rules for one planted outlier of `size`·σ at a random row, and false flags on the other
    rows."""
    X = design[FACTORS]
    mu = truth(X)
    rows = []
    for size in sizes:
        hit_s = hit_p = other_s = other_p = 0
        for _ in range(n):
            y = mu + rng.normal(0, SIGMA, len(X))
            j = rng.integers(len(X))
            y[j] += rng.choice([-1, 1]) * size * SIGMA
            m = QuadraticRSM(FACTORS).fit(X, y)
            s = studentized_outliers(m).flags
            p = paper_rule(m.resid_).flags
            hit_s += s[j]
            hit_p += p[j]
            other_s += np.delete(s, j).any()
            other_p += np.delete(p, j).any()
        rows.append(
            {
                "outlier (σ)": size,
                "studentised: planted found": hit_s / n,
                "studentised: ≥1 clean row flagged": other_s / n,
                "paper rule: planted found": hit_p / n,
                "paper rule: ≥1 clean row flagged": other_p / n,
            }
        )
    return pd.DataFrame(rows)


def md_table(df: pd.DataFrame, index: bool = True) -> str:
    """Markdown table without the optional tabulate dependency."""
    d = df.reset_index() if index else df
    fmt = lambda v: f"{v:.3f}" if isinstance(v, (float, np.floating)) else str(v)
    lines = ["| " + " | ".join(map(str, d.columns)) + " |", "|" + "---|" * len(d.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in d.itertuples(index=False)]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).with_name("outliers.md")))
    a = ap.parse_args()
    t0 = time.time()
    rng = np.random.default_rng(a.seed)
    design = central_composite(FACTORS, n_centre=14, alpha="rotatable")
    mu = truth(design[FACTORS])
    y_all = mu + rng.normal(0, SIGMA, (a.n, len(design)))

    flags = first_pass(design, y_all)
    any_flag = flags.any(1).mean()
    per_ds = flags.sum(1)
    variants = {}
    for pp, bw in [("blom", "scott"), ("hazen", "silverman")]:
        variants[(pp, bw)] = first_pass(design, y_all[: min(a.n, 500)], pp, bw).any(1).mean()
    pt = design["point_type"].to_numpy()
    by_type = pd.DataFrame(
        {
            "runs": pd.Series(pt).value_counts(),
            "share of all flags": pd.Series(pt[np.nonzero(flags)[1]]).value_counts() / flags.sum(),
            "flag rate per run": pd.Series(flags.mean(0), index=pt).groupby(level=0).mean(),
        }
    ).loc[["factorial", "axial", "centre"]]
    lev = QuadraticRSM(FACTORS).fit(design[FACTORS], y_all[0]).leverage_
    by_type["leverage"] = pd.Series(lev, index=pt).groupby(level=0).mean()

    stud_clean = np.array(
        [studentized_outliers(QuadraticRSM(FACTORS).fit(design[FACTORS], y)).flags.any() for y in y_all]
    ).mean()

    n_it = min(a.n, 2000)
    it_w = iteration(design, y_all[:n_it], rng, weighted=True)
    it_u = iteration(design, y_all[: min(n_it, 500)], rng, weighted=False)
    power = planted(design, rng, [3, 4, 5, 6, 8], min(a.n, 1000))

    def it_line(it, label):
        return (
            f"| {label} | {len(it)} | {100 * (1 - it[:, 1].mean()):.1f} % | {it[:, 0].mean():.2f} | "
            f"{np.median(it[:, 2]):.0f} / {it[:, 2].mean():.1f} |"
        )

    md = f"""# Outlier rules on clean and contaminated 38-run CCD data

Generated by `python bench/outlier_rates.py --n {a.n} --seed {a.seed}` ({time.time() - t0:.0f} s).
Design: rotatable CCD, k = 4, α = 2, 16 factorial + 8 axial + 14 centre = 38 runs. Truth: a quadratic
({", ".join(f"{k} {v:g}" for k, v in TRUTH.items())}) + N(0, {SIGMA}²). \
Ordinary residuals do not depend on the
true coefficients and both rules are scale-free, so these rates hold for any quadratic truth and any σ.
Paper rule as implemented in `calib.outliers.paper_rule`: Z(i) = Φ⁻¹((i − 0.5)/n), reference line μ + σZ(i)
(sample mean / sd of residuals), Gaussian KDE of Δ with Scott bandwidth, Δq at KDE-CDF = 0.95, flag Δ ≥ Δq.

## Paper rule, first pass, clean data ({a.n} datasets)

- datasets with ≥ 1 flag: **{100 * any_flag:.1f} %** (every one of them is a false flag)
- flags per dataset: mean {per_ds.mean():.2f}, \
distribution {dict(sorted(pd.Series(per_ds).value_counts().to_dict().items()))}
- variants on the first {min(a.n, 500)} datasets: \
Blom positions + Scott {100 * variants[("blom", "scott")]:.1f} %,
  (i − 0.5)/n + Silverman {100 * variants[("hazen", "silverman")]:.1f} %

Which design points get flagged (low leverage → larger ordinary-residual variance → flagged more):

{md_table(by_type.rename_axis("point type"))}

## Paper rule with re-runs (flagged rows re-simulated with new noise, replicates averaged, refit)

| fitting | datasets | not stopped within 10 re-run rounds | groups used (mean) | extra runs median / mean |
|---|---|---|---|---|
{it_line(it_w, "WLS, weight = replicates")}
{it_line(it_u, "OLS on averages (paper)")}

The rule flags the ≈5 % most extreme |Δ| by construction, so averaging never \
makes it go quiet except by chance.

## Externally studentised residuals, Bonferroni bound (two-sided, α = 0.05/n, t with n − p − 1 = 22 df)

- clean data, datasets with ≥ 1 flag: **{100 * stud_clean:.1f} %** (nominal ≤ 5 %)

One planted outlier of ±size·σ at a random row ({min(a.n, 1000)} datasets per size):

{md_table(power, index=False)}
"""
    Path(a.out).write_text(md)


if __name__ == "__main__":
    main()
