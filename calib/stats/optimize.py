"""Hit a target response with a fitted quadratic: the paper's point solution, desirability, and the level set.

ŷ(x) = target is a (k−1)-dimensional surface, not a point; `level_set` samples it and reports each factor's
extent, and the wider band of settings whose 95 % prediction interval contains the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import optimize, stats

from calib.errors import UserError
from calib.stats.rsm import QuadraticRSM


@dataclass
class Optimum:
    """A coded solution, its actual values (when ranges are known) and the predicted response."""

    coded: dict[str, float]
    actual: dict[str, float] | None
    predicted: float
    distance: float  # Euclidean distance from the design centre, coded units
    method: str
    desirability: float | None = None

    @classmethod
    def at(cls, model: QuadraticRSM, x, ranges, method: str, desirability: float | None = None) -> Optimum:
        """The optimum at coded point `x` of `model`: its actual values, prediction and distance."""
        return cls(
            dict(zip(model.factors, map(float, x))),
            _actual(model, x, ranges),
            float(model.predict(x[None, :])[0]),
            float(np.sqrt(x @ x)),
            method,
            desirability,
        )


def _actual(model: QuadraticRSM, x, ranges) -> dict[str, float] | None:
    if not ranges:
        return None
    return {
        f: (ranges[f][0] + ranges[f][1]) / 2 + xi * (ranges[f][1] - ranges[f][0]) / 2
        for f, xi in zip(model.factors, x)
    }


def _box_extremes(model: QuadraticRSM, box: float, seed: int = 0, starts: int = 8) -> tuple[float, float]:
    """(min, max) of ŷ over the coded box [−box, box]^k (multistart L-BFGS-B)."""
    k = len(model.factors)
    rng = np.random.default_rng(seed)
    f = lambda x: float(model.predict(x[None, :])[0])
    best = [np.inf, -np.inf]
    for x0 in np.vstack([np.zeros(k), rng.uniform(-box, box, (starts, k))]):
        lo = optimize.minimize(f, x0, jac=model.gradient, bounds=[(-box, box)] * k, method="L-BFGS-B")
        hi = optimize.minimize(
            lambda x: -f(x), x0, jac=lambda x: -model.gradient(x), bounds=[(-box, box)] * k, method="L-BFGS-B"
        )
        best = [min(best[0], lo.fun), max(best[1], -hi.fun)]
    return best[0], best[1]


def check_target(
    model: QuadraticRSM, target: float, box: float = 1.0, observed=None, response: str = "response"
) -> None:
    """Raise UserError if the target lies outside every observed response or outside ŷ over the coded box."""
    b = model.coefficients
    lin = {f: b[L] for L, f in model.letters.items()}

    def advice(up: bool) -> str:
        f = max(lin, key=lambda n: abs(lin[n]))
        end = "high" if (lin[f] > 0) == up else "low"
        return f"widen the {end} end of {f}'s range (largest linear effect, {lin[f]:+.3g} per coded unit)"

    y = np.asarray(model.y_ if observed is None else observed, float)
    if target > y.max() or target < y.min():
        up = target > y.max()
        raise UserError(
            f"target {target:g} lies outside every {response} the design produced "
            f"[{y.min():.4g}, {y.max():.4g}]; {advice(up)}"
        )
    lo, hi = _box_extremes(model, box)
    if not lo <= target <= hi:
        raise UserError(
            f"target {target:g} is outside the model's range [{lo:.4g}, {hi:.4g}] inside the coded box "
            f"±{box:g}; {advice(target > hi)}"
        )


def nearest_achievable(
    model: QuadraticRSM, target: float, box: float = 1.0, ranges=None, starts: int = 10, seed: int = 0
) -> Optimum:
    """The setting inside the coded box whose ŷ is nearest the target: the box's arg-max (or arg-min) of ŷ
    when the target lies beyond the model's range there. Ties (ŷ reaches the target: the observations did
    not, the model extrapolates) go to the start nearest the centre."""
    k = len(model.factors)
    rng = np.random.default_rng(seed)
    f = lambda x: float((model.predict(x[None, :])[0] - target) ** 2)
    jac = lambda x: 2 * (float(model.predict(x[None, :])[0]) - target) * model.gradient(x)
    runs = [
        optimize.minimize(f, x0, jac=jac, bounds=[(-box, box)] * k, method="L-BFGS-B")
        for x0 in np.vstack([np.zeros(k), rng.uniform(-box, box, (starts, k))])
    ]
    floor = min(r.fun for r in runs)
    x = min((r.x for r in runs if r.fun <= floor + 1e-9), key=lambda v: float(v @ v))
    return Optimum.at(model, x, ranges, "nearest_achievable")


def closest_to_centre(
    model: QuadraticRSM,
    target: float,
    box: float = 1.0,
    ranges=None,
    starts: int = 10,
    seed: int = 0,
    tol: float = 1e-6,
) -> Optimum:
    """The paper's solution: minimise ‖x‖ (coded) subject to ŷ(x) = target and −box ≤ x ≤ box (SLSQP,
    multistart)."""
    check_target(model, target, box)
    k = len(model.factors)
    rng = np.random.default_rng(seed)
    cons = {
        "type": "eq",
        "fun": lambda x: float(model.predict(x[None, :])[0] - target),
        "jac": lambda x: model.gradient(x)[None, :],
    }
    best = None
    for x0 in np.vstack([np.zeros(k) + 1e-3, rng.uniform(-box, box, (starts, k))]):
        r = optimize.minimize(
            lambda x: float(x @ x),
            x0,
            jac=lambda x: 2 * x,
            constraints=[cons],
            bounds=[(-box, box)] * k,
            method="SLSQP",
            options={"ftol": 1e-10, "maxiter": 200},
        )
        gap = abs(float(model.predict(r.x[None, :])[0]) - target)
        if gap < tol and (best is None or r.x @ r.x < best @ best - 1e-12):
            best = r.x
    if best is None:
        raise UserError(
            f"no setting inside the coded box ±{box:g} reaches target {target:g}; widen the ranges"
        )
    return Optimum.at(model, best, ranges, "closest_to_centre")


def desirability_target(y, target: float, low: float, high: float, s: float = 1.0, t: float = 1.0):
    """Derringer–Suich target-is-best desirability: 1 at target, 0 outside [low, high]."""
    y = np.asarray(y, float)
    d = np.where(
        y <= target,
        ((y - low) / (target - low)) ** s if target > low else 0.0,
        ((high - y) / (high - target)) ** t if high > target else 0.0,
    )
    return np.clip(np.where((y < low) | (y > high), 0.0, d), 0.0, 1.0)


def desirability_optimum(
    model: QuadraticRSM,
    target: float,
    low: float | None = None,
    high: float | None = None,
    box: float = 1.0,
    ranges=None,
    starts: int = 8,
    seed: int = 0,
) -> Optimum:
    """Maximise target desirability in the box (Design-Expert style); ties (d = 1) broken by distance to
    centre."""
    check_target(model, target, box)
    y = model.y_
    low = y.min() if low is None else low
    high = y.max() if high is None else high
    k = len(model.factors)
    rng = np.random.default_rng(seed)
    obj = lambda x: (
        -float(desirability_target(model.predict(x[None, :]), target, low, high)[0]) + 1e-6 * float(x @ x)
    )
    best, bval = None, np.inf
    for x0 in np.vstack([np.zeros(k), rng.uniform(-box, box, (starts, k))]):
        r = optimize.minimize(
            obj, x0, bounds=[(-box, box)] * k, method="Powell", options={"xtol": 1e-8, "ftol": 1e-12}
        )
        if r.fun < bval:
            best, bval = r.x, r.fun
    pred = float(model.predict(best[None, :])[0])
    return Optimum.at(
        model, best, ranges, "desirability", float(desirability_target(pred, target, low, high))
    )


def verification_band(
    model: QuadraticRSM,
    X,
    piles: int = 1,
    alpha: float = 0.05,
    target_se: float = 0.0,
    sd_pile: float | None = None,
) -> pd.DataFrame:
    """Band for the mean of `piles` verification piles at coded points X:
    ŷ ± t·√(σ²/K + se_fit² + se_target²).

    σ² is one pile's variance (the model's MSE unless sd_pile is given), se_fit the fitted mean's SE at X,
    se_target the target's own SE (a measured angle is an estimate too). K = 1, se_target = 0 is the
    single-pile prediction interval of QuadraticRSM.predict_interval.
    """
    if piles < 1:
        raise UserError(f"verification piles = {piles}: need at least 1")
    pi = model.predict_interval(X, alpha)
    var_pile = float(model.mse_) if sd_pile is None else float(sd_pile) ** 2
    se = np.sqrt(var_pile / piles + pi["se_fit"].to_numpy() ** 2 + float(target_se) ** 2)
    t = stats.t.ppf(1 - alpha / 2, model.df_resid_)
    mean = pi["mean"].to_numpy()
    return pd.DataFrame(
        {
            "mean": mean,
            "se_fit": pi["se_fit"],
            "se_band": se,
            "lower": mean - t * se,
            "upper": mean + t * se,
            "piles": piles,
        }
    )


@dataclass
class LevelSet:
    """Samples of ŷ = target in the box, and of the band where the target lies inside the prediction
    interval."""

    points: pd.DataFrame  # coded samples on ŷ = target
    band: pd.DataFrame  # coded samples where lower ≤ target ≤ upper
    extents: pd.DataFrame  # per factor: level_min, level_max, band_min, band_max (coded, + actual if ranges)
    target: float
    alpha: float


def _project(
    model: QuadraticRSM, x: np.ndarray, target: float, box: float, iters: int = 50, tol: float = 1e-8
):
    """Newton projection of many points onto ŷ = target, clipped to the box; returns points and converged
    mask."""
    for _ in range(iters):
        r = model.predict(x) - target
        if np.all(np.abs(r) < tol):
            break
        g = model.gradient(x)
        gn = np.maximum((g**2).sum(1), 1e-12)
        x = np.clip(x - (r / gn)[:, None] * g, -box, box)
    return x, np.abs(model.predict(x) - target) < 1e-6


def level_set(
    model: QuadraticRSM,
    target: float,
    box: float = 1.0,
    n: int = 2000,
    alpha: float = 0.05,
    ranges=None,
    seed: int = 0,
    piles: int = 1,
    target_se: float = 0.0,
) -> LevelSet:
    """Sample ŷ = target inside the coded box (random starts projected onto it) and the band where the
    target lies inside the interval of a mean of `piles` piles (verification_band; 1 pile = the prediction
    interval)."""
    check_target(model, target, box)
    k = len(model.factors)
    rng = np.random.default_rng(seed)
    x, ok = _project(model, rng.uniform(-box, box, (n, k)), target, box)
    pts = pd.DataFrame(x[ok], columns=model.factors)
    cand = np.vstack([rng.uniform(-box, box, (20 * n, k)), x[ok]])
    pi = (
        model.predict_interval(cand, alpha)
        if piles == 1 and target_se == 0
        else verification_band(model, cand, piles, alpha, target_se)
    )
    inband = ((pi["lower"] <= target) & (target <= pi["upper"])).to_numpy()
    band = pd.DataFrame(cand[inband], columns=model.factors)
    ext = pd.DataFrame(
        {"level_min": pts.min(), "level_max": pts.max(), "band_min": band.min(), "band_max": band.max()}
    )
    if ranges:
        for c in list(ext.columns):
            ext[c + "_actual"] = [
                (ranges[f][0] + ranges[f][1]) / 2 + v * (ranges[f][1] - ranges[f][0]) / 2
                for f, v in ext[c].items()
            ]
    return LevelSet(pts, band, ext, target, alpha)
