"""The reference curve and the error difference read off it, on two worlds made independently of each other
and of DEM: a sigmoid cohesion response with Gaussian piles on a replicated grid plus clustered answers'
piles, and a power law with Student-t piles whose SD grows along x, at scattered values. Bounds are from
Monte Carlo counts; each fails a plain quadratic or a plain percentile bootstrap (noted where measured)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from calib.stats.refcurve import error_difference, fit_ref_curve, lack_of_fit_p


def sigmoid(x):
    return 20 + 15 / (1 + np.exp(-(x - 1.1e5) / 1.5e4))


def power(x):
    return 10 * (x / 5e4) ** 0.9


def world(name: str, rng):
    if name == "sigmoid":
        x = np.concatenate([np.repeat(np.linspace(8e4, 1.5e5, 12), 6), rng.normal(1.12e5, 8e3, 150)])
        return x, sigmoid(x) + rng.normal(0, 2.5, len(x)), sigmoid
    x = np.concatenate([rng.uniform(6e4, 1.6e5, 300), np.repeat([9e4, 1.2e5, 1.5e5], 8)])
    sd = 1.5 + 2.0 * (x - 6e4) / 1e5
    return x, power(x) + sd * rng.standard_t(5, len(x)) / np.sqrt(5 / 3), power


@pytest.mark.parametrize("name", ["sigmoid", "power"])
def test_curve_covers_the_mean_and_beats_ten_verification_piles(name):
    """Pointwise 95 % intervals cover the true mean (measured 0.94 on both; a quadratic covers the sigmoid
    0.74), and the curve's SE is about a third of a 10-pile SEM: the reason to read errors off it."""
    rng = np.random.default_rng(3)
    hits, ratio = [], []
    for _ in range(150):
        x, y, f = world(name, rng)
        c = fit_ref_curve(x, y)
        t = rng.uniform(np.percentile(x, 10), np.percentile(x, 90), 4)
        hits += list(np.abs(c.predict(t) - f(t)) <= 1.96 * c.se(t))
        ratio.append(np.mean(c.se(t)) / (c.sigma / np.sqrt(10)))
    cover = np.mean(hits)  # 600 points, SE 0.009
    assert 0.91 <= cover <= 0.98, cover
    assert np.mean(ratio) < 0.45, np.mean(ratio)


def test_lack_of_fit_finds_a_missing_bend_and_passes_a_true_line():
    rng = np.random.default_rng(5)
    x = np.repeat(np.linspace(0, 1, 10), 5)
    for curve, bent in ((lambda v: 2 * v, False), (lambda v: 2 * v + 3 * (v - 0.5) ** 2, True)):
        y = curve(x) + rng.normal(0, 0.1, len(x))
        line = np.polyval(np.polyfit(x, y, 1), x)
        p = lack_of_fit_p(x, y, line, 2)
        assert (p < 0.01) if bent else (p > 0.01), p
    assert np.isnan(lack_of_fit_p(np.arange(5.0), np.arange(5.0), np.arange(5.0), 2))  # no replicate group


def test_too_few_values_is_a_clear_error():
    with pytest.raises(ValueError, match="needs piles at 5 values"):
        fit_ref_curve([1, 1, 2, 2], [1, 2, 3, 4])


@pytest.mark.parametrize("name", ["sigmoid", "power"])
def test_error_difference_covers_and_decides(name):
    """Two calibrators answer 10 times each around the root; the CI of their mean-error difference covers
    the population difference (computed from the true curve) and excludes zero when one is worse.
    Measured (200 sets): coverage 0.91-0.97, size 3-5.5 % at equal methods, power 0.61-0.73 at the
    two unequal ones. Without the √(n/(n−1)) spread the power world's size was 7 %."""
    rng = np.random.default_rng(11)
    f = sigmoid if name == "sigmoid" else power
    target = 30.0 if name == "sigmoid" else float(power(1.2e5))
    root = brentq(lambda v: f(v) - target, 6e4, 1.6e5)
    cases = {"equal": (0.0, 8e3, 8e3), "worse": (-1e4, 6e3, 1e4)}
    for label, (shift, sa, sb) in cases.items():
        draw = rng.normal(size=400000)
        truth = (
            np.abs(f(root + sa * draw) - target).mean() - np.abs(f(root + shift + sb * draw) - target).mean()
        )
        covered = excluded = 0
        for k in range(100):
            x, y, _ = world(name, rng)
            c = fit_ref_curve(x, y)
            a = [(v, c) for v in rng.normal(root, sa, 10)]
            b = [(v, c) for v in rng.normal(root + shift, sb, 10)]
            lo, hi = error_difference(a, b, target, n_boot=1000, seed=k)["ci"]
            covered += lo <= truth <= hi
            excluded += lo > 0 or hi < 0
        assert covered >= 86, (label, covered)  # nominal 95 of 100; binomial SE 2.2
        if label == "equal":
            assert excluded <= 10, excluded
        else:
            assert excluded >= 45, excluded


def test_error_difference_reads_each_answer_off_its_own_curve():
    """An answer whose curve (fitted without its own piles) differs is read off that curve, not another's."""
    rng = np.random.default_rng(2)
    x = np.repeat(np.linspace(0, 1, 8), 4)
    c1 = fit_ref_curve(x, 10 * x + rng.normal(0, 0.01, len(x)))
    c2 = fit_ref_curve(x, 10 * x + 1 + rng.normal(0, 0.01, len(x)))
    r = error_difference([(0.5, c1), (0.5, c2)], [(0.2, c1), (0.3, c1)], 5.0, n_boot=200)
    assert r["errors_a"] == pytest.approx([0.0, 1.0], abs=0.02)
    assert r["errors_b"] == pytest.approx([3.0, 2.0], abs=0.02)
    assert r["difference"] == pytest.approx(-2.0, abs=0.03)
