"""Where the trust region's interval loses coverage on the cliff world (docs/diagnosis.md).

    python bench/coverage_sources.py exact [N]       # Gauss-Newton interval with the exact model
    python bench/coverage_sources.py noise F [N]     # the loop, design-pile noise scaled by F
    python bench/coverage_sources.py boot [N] [B]    # the loop, plus a parametric bootstrap of its fit

Prints 90 % coverage and the SD of z = (estimate - truth) / SD per parameter. Same worlds and repeats
(seeds 1000 + repeat) as bench/bench_calibrate_measurements.py, so the loop's rows match its share-0 rows.
2026-12-18: exact 0.91 / 0.89 (SD of z 1.10 / 1.17, N 100); noise 0.3: 0.98 / 0.93 (N 60); boot: Gauss-
Newton 0.83 / 0.70, basic bootstrap 0.83 / 0.80, SD of z 1.39 / 2.11 -> 1.28 / 1.13 (N 30, B 100).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from calib.datasets import worlds as W  # noqa: E402
from calib.stats import surrogate as SU  # noqa: E402
from calib.stats import trust  # noqa: E402

LO, HI = [6e4, 0.06], [1.4e5, 0.16]  # the bench's first box


def covers(lo, hi, truth):
    return (np.asarray(lo) <= truth) & (truth <= np.asarray(hi))


@dataclass
class ExactModel:
    """The world's exact mean in the shape invert_gls reads from a surrogate (no prediction error)."""

    world: W.World
    lows: np.ndarray
    highs: np.ndarray

    def __post_init__(self):
        self.coef = np.ones((1, self.world.conditions.shape[0] * len(self.world.observables)))

    def predict(self, theta):
        return self.world.mean(np.asarray(theta, float), self.world.conditions).reshape(-1)

    def pred_cov(self, theta):
        return np.zeros((self.coef.shape[1],) * 2)


def exact(n: int) -> tuple:
    """The loop's interval (invert_gls) with the exact mean in place of a surrogate."""
    w = W.cliff()
    model = ExactModel(w, np.array([6e4, 0.0]), np.array([3e5, 0.3]))
    rng = np.random.default_rng(11)
    hits, zs = [], []
    for _ in range(n):
        ybar, S, _ = W.measure(w, rng, 4)
        fit = SU.invert_gls(model, ybar, S)
        hits.append(covers(fit["interval"][:, 0], fit["interval"][:, 1], w.truth))
        zs.append((fit["theta"] - w.truth) / fit["sd"])
    return np.mean(hits, 0), np.std(zs, 0)


def noise(f: float, n: int) -> tuple:
    """The loop with the design piles' noise scaled by f; the measured set keeps its full noise."""
    hits, zs = [], []
    for rep in range(n):
        w = W.cliff()
        pb = W.problem(w, np.random.default_rng(1000 + rep), LO, HI)
        full = w.pile_noise
        w.pile_noise = lambda rng, m, full=full: m + f * (full(rng, m) - m)
        r = trust.solve(pb)
        iv = np.asarray(r["interval"])
        hits.append(covers(iv[:, 0], iv[:, 1], w.truth))
        zs.append((np.asarray(r["theta"]) - w.truth) / np.asarray(r["sd"]))
    return np.mean(hits, 0), np.std(zs, 0)


def boot(n: int, B: int) -> dict:
    """The loop's fit, then B refits with the surrogate's coefficients drawn from their covariance and
    the condition means from S: its SD and basic (reflected percentile) interval."""
    out = {"gn": [], "basic": [], "z_gn": [], "z_boot": []}
    for rep in range(n):
        w = W.cliff()
        pb = W.problem(w, np.random.default_rng(1000 + rep), LO, HI)
        r = trust.solve(pb)
        sur, th = r["surrogate"], np.asarray(r["theta"])
        width = r["box_high"] - r["box_low"]
        lo = np.maximum(r["box_low"] - width, pb.limit_lo)
        hi = np.minimum(r["box_high"] + width, pb.limit_hi)
        rng = np.random.default_rng(7 + rep)
        S = np.asarray(pb.S)
        S = np.diag(S) if S.ndim == 1 else S
        LS = np.linalg.cholesky(S + 1e-15 * np.eye(len(S)))
        k = sur.coef.shape[0]
        Lc = [np.linalg.cholesky(c + 1e-18 * np.eye(k)) for c in np.nan_to_num(sur.cov)]
        ths = []
        for _ in range(B):
            coef = sur.coef + np.column_stack([L @ rng.standard_normal(k) for L in Lc])
            s2 = replace(sur, coef=coef)
            ths.append(
                SU.invert_gls(s2, pb.ybar + LS @ rng.standard_normal(len(S)), S, lo, hi, x0=th)["theta"]
            )
        ths = np.array(ths)
        qlo, qhi = np.quantile(ths, [0.05, 0.95], axis=0)
        iv = np.asarray(r["interval"])
        out["gn"].append(covers(iv[:, 0], iv[:, 1], w.truth))
        out["basic"].append(covers(2 * th - qhi, 2 * th - qlo, w.truth))
        out["z_gn"].append((th - w.truth) / np.asarray(r["sd"]))
        out["z_boot"].append((th - w.truth) / ths.std(0))
    return {k: (np.mean(v, 0) if not k.startswith("z") else np.std(v, 0)) for k, v in out.items()}


if __name__ == "__main__":
    what, args = sys.argv[1], [float(a) for a in sys.argv[2:]]
    if what == "exact":
        print("exact model: coverage, SD of z", exact(int(args[0]) if args else 100))
    elif what == "noise":
        print(
            f"design noise x {args[0]}: coverage, SD of z",
            noise(args[0], int(args[1]) if len(args) > 1 else 60),
        )
    else:
        print("bootstrap:", boot(int(args[0]) if args else 30, int(args[1]) if len(args) > 1 else 100))
