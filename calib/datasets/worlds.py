"""Worlds with a known answer for the trust-region calibration: analytic responses with pile noise.

Stand-ins, not piles. Each world has conditions, observables, a mean response of the parameters, a
pile-noise model (what one DEM pile scatters by) and a measurement set drawn from the truth. Two
independent constructions, so an estimator is never tuned to one generator:
- `cliff`: sintering-like. A sigmoid cliff in the effective cohesion k exp(slope (T - T_ref)) at four
  temperatures; angle and height; Gaussian pile noise correlated between the observables of a pile.
- `powerlaw`: polydisperse-like. A power law in a friction-like parameter and a quadratic in a spread,
  at six apparatus conditions; angle, discharge time and mass; heavy-tailed (Student t, 4 dof) and
  multiplicative noise; the truth carries a condition-level discrepancy that the model lacks
  (so the fit is overdispersed and the uncertainty must include it).
- `smooth`: a mean that a quadratic fits exactly (per condition a quadratic in both parameters), five
  drop heights, angle and height, skewed (centred gamma) pile noise: where the surrogate has no shape
  error, what is left of an interval's shortfall is its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calib.stats.trust import Problem


@dataclass
class World:
    name: str
    names: list
    observables: list
    conditions: np.ndarray  # (C, c) condition values
    mean: Callable  # mean(theta (d,), conditions) -> (C, J)
    pile_noise: Callable  # pile_noise(rng, mean (C, J)) -> one pile per condition (C, J)
    truth: np.ndarray
    limit_lo: np.ndarray
    limit_hi: np.ndarray
    discrepancy: np.ndarray | None = None  # (C, J) added to the truth only


def _cliff_mean(theta, cond):
    x0, slope = theta
    T = cond[:, 0]
    k = x0 * np.exp(slope * (T + 10.0))
    angle = 16.0 + 24.0 / (1.0 + np.exp(-(k - 1.3e5) / 3.0e4))
    height = 2.0 + 0.09 * angle + 1.5 * np.tanh(x0 / 1.5e5)
    return np.column_stack([angle, height])


def _cliff_noise(rng, m):
    z = rng.standard_normal(m.shape)
    z[:, 1] = 0.6 * z[:, 0] + 0.8 * z[:, 1]  # observables of one pile are correlated
    return m + z * np.array([2.5, 0.25])


def cliff(truth=(1.7e5, 0.04)) -> World:
    return World(
        "cliff",
        ["X0", "sintering.slope_per_C"],
        ["angle_deg", "height_mm"],
        np.array([[-18.0], [-12.0], [-6.0], [-2.0]]),
        _cliff_mean,
        _cliff_noise,
        np.asarray(truth, float),
        np.array([0.0, 0.0]),
        np.array([np.inf, 0.3]),
    )


def _power_mean(theta, cond):
    mu, spread = theta
    D, H = cond[:, 0], cond[:, 1]
    angle = 20.0 + 14.0 * np.abs(mu) ** 0.7 + 2.0 * (7.0 / D) + 0.1 * H
    discharge = 0.05 * (1.0 + 6.0 * spread**2 * (9.0 / D) ** 2) * (1.0 + 0.3 * mu)
    mass = 1e-3 * D**2 * (0.5 + 0.4 * mu / (0.3 + mu)) * (1.0 - 0.5 * spread)
    return np.column_stack([angle, discharge, mass])


def _power_noise(rng, m):
    t = rng.standard_t(4, m.shape) / np.sqrt(2.0)  # unit variance, heavy tails
    out = m.copy()
    out[:, 0] = m[:, 0] + 2.0 * t[:, 0]
    out[:, 1] = m[:, 1] * np.exp(0.04 * t[:, 1])
    out[:, 2] = m[:, 2] * np.exp(0.03 * t[:, 2])
    return out


def powerlaw(truth=(0.9, 0.25), discrepancy: float = 1.0) -> World:
    cond = np.array([[5.5, 6.0], [7.0, 6.0], [9.0, 6.0], [5.5, 10.0], [7.0, 10.0], [9.0, 10.0]])
    # a model error no parameter can absorb: a wiggle in platform x drop height, `discrepancy` x the noise
    wig = np.sin(1.7 * cond[:, 0] + 0.5 * cond[:, 1])
    disc = discrepancy * np.column_stack([1.0 * wig, 0.0015 * wig, 0.0 * wig])
    return World(
        "powerlaw",
        ["X2", "polydisperse.spread"],
        ["angle_deg", "discharge_s", "mass_g"],
        cond,
        _power_mean,
        _power_noise,
        np.asarray(truth, float),
        np.array([0.0, 0.0]),
        np.array([np.inf, 0.35]),
        disc,
    )


def _smooth_mean(theta, cond):
    a, b = theta
    H = cond[:, 0]
    angle = 24.0 + 12.0 * a + 5.0 * b - 5.0 * a * a + 3.0 * a * b + 0.08 * H * (a - 2.0 * b)
    height = 3.0 + 0.8 * a - 0.6 * b * b + 0.01 * H * (1.0 + a * b)
    return np.column_stack([angle, height])


def _smooth_noise(rng, m):
    g = (rng.gamma(4.0, 1.0, m.shape) - 4.0) / 2.0  # unit variance, skewed
    return m + g * np.array([2.0, 0.15])


def smooth(truth=(0.6, 0.35)) -> World:
    return World(
        "smooth",
        ["X3", "X1"],
        ["angle_deg", "height_mm"],
        np.array([[20.0], [40.0], [60.0], [80.0], [100.0]]),
        _smooth_mean,
        _smooth_noise,
        np.asarray(truth, float),
        np.array([0.0, 0.0]),
        np.array([1.0, 1.0]),
    )


def measure(world: World, rng, rows_per_condition: int = 4, reading=None):
    """Measured rows drawn from the truth: condition means ybar (C*J,), their covariance S, rows (n, C, J).

    S as a user's measurement set gives it: per observable the pooled within-condition variance of the
    rows, and their pooled correlation between observables (one pile gives all of them)."""
    m = world.mean(world.truth, world.conditions)
    if world.discrepancy is not None:
        m = m + world.discrepancy
    rows = np.stack([world.pile_noise(rng, m) for _ in range(rows_per_condition)])  # (n, C, J)
    # the stated SD of one measured value: what a user would state, from the rows' own pooled scatter
    sd = np.sqrt(np.mean(np.var(rows, axis=0, ddof=1), axis=0))  # (J,)
    ybar = rows.mean(axis=0)
    dev = (rows - ybar).reshape(-1, rows.shape[2])
    corr = np.corrcoef(dev.T)
    C = rows.shape[1]
    S = np.kron(np.eye(C), corr * np.outer(sd, sd)) / rows_per_condition
    return ybar.reshape(-1), S, rows


def problem(
    world: World, rng, box_lo, box_hi, rows_per_condition: int = 4, seed_share: float = 0.0
) -> Problem:
    """A trust.Problem on this world; its evaluator caches piles per (point, replicate) like the run cache.

    seed_share: the fraction of a pile's noise variance that its replicate index (its seed) fixes, as a
    DEM seed fixes the packing: piles of one replicate index at different points share that part (the
    same random numbers applied at each point's mean). 0: every pile's noise is its own."""
    ybar, S, _ = measure(world, rng, rows_per_condition)
    C, J = world.conditions.shape[0], len(world.observables)
    cache: dict = {}
    sim_rng = np.random.default_rng(rng.integers(2**32))
    seed_base = int(rng.integers(2**32)) if seed_share > 0 else 0

    def pile(m, r):
        own = world.pile_noise(sim_rng, m)
        if seed_share <= 0:
            return own
        shared = world.pile_noise(np.random.default_rng([seed_base, int(r)]), m)
        return m + np.sqrt(seed_share) * (shared - m) + np.sqrt(1 - seed_share) * (own - m)

    def evaluate(points, replicates):
        replicates = np.atleast_2d(replicates)
        out = np.full((len(points), C * J, replicates.shape[1]), np.nan)
        for i, t in enumerate(np.atleast_2d(points)):
            m = world.mean(np.asarray(t, float), world.conditions)
            for k, r in enumerate(replicates[i]):
                key = (tuple(np.round(t, 12)), int(r))
                if key not in cache:
                    cache[key] = pile(m, r).reshape(-1)
                out[i, :, k] = cache[key]
        return out

    return Problem(
        list(world.names),
        np.asarray(box_lo, float),
        np.asarray(box_hi, float),
        world.limit_lo,
        world.limit_hi,
        ybar,
        S,
        np.tile(np.arange(J), C),
        np.repeat(np.arange(C), J),
        evaluate,
        lambda: len(cache) * C,
        list(world.observables),
    )
