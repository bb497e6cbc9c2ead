"""calib.stats.surrogate.fit_replicated / invert_gls: lack of fit, prediction variance, coverage."""

from __future__ import annotations

import numpy as np
from scipy import stats

from calib.stats import surrogate as SU


def _data(rng, f, n=12, R=3, sd=0.5):
    pts = SU.space_filling([0.0], [1.0], n, seed=int(rng.integers(100)))
    Y = np.stack([f(pts[:, 0])[:, None] + rng.normal(0, sd, (n, R))], axis=1)  # (n, 1 output, R)
    return pts, Y


def test_lack_of_fit_is_uniform_for_a_quadratic_and_small_for_a_cliff():
    rng = np.random.default_rng(0)
    quad = [
        SU.fit_replicated(*_data(rng, lambda x: 1 + 2 * x - 3 * x**2), [0.0], [1.0]).lof_p[0]
        for _ in range(300)
    ]
    assert 0.004 < np.mean(np.array(quad) < 0.05) < 0.1  # size 5 %, 300 fits: SE 1.3 %
    cliff = [
        SU.fit_replicated(*_data(rng, lambda x: 10 / (1 + np.exp(-(x - 0.6) / 0.05))), [0.0], [1.0]).lof_p[0]
        for _ in range(50)
    ]
    assert np.mean(np.array(cliff) < 0.01) > 0.9


def test_prediction_variance_matches_the_scatter_of_refits():
    rng = np.random.default_rng(1)
    f = lambda x: 1 + 2 * x - 3 * x**2
    preds, var = [], []
    for _ in range(400):
        sur = SU.fit_replicated(*_data(rng, f), [0.0], [1.0])
        preds.append(sur.predict(np.array([0.3]))[0])
        var.append(sur.pred_var(np.array([0.3]))[0])
    z = (np.array(preds) - f(0.3)) / np.sqrt(var)
    assert 0.85 < np.std(z) < 1.15
    assert abs(np.mean(np.abs(z) < stats.norm.ppf(0.95)) - 0.9) < 0.05


def test_gls_interval_covers_with_shared_piles_and_correlated_observables():
    """Two observables per condition from the same piles (correlation 0.7), condition means measured
    with correlated errors: the 90 % interval of the parameter covers in 83-97 % of 100 sets (SE 3 %)."""
    rng = np.random.default_rng(2)
    conds = np.array([0.0, 0.5, 1.0, 1.5])
    truth = 0.55

    def mean(t):  # (C*2,) outputs: condition-major, two observables
        return np.column_stack([3 * t + conds * t**2, 2 * t + 0.5 * conds]).reshape(-1)

    L = np.linalg.cholesky(np.array([[1.0, 0.7], [0.7, 1.0]]))
    obs, grp = np.tile([0, 1], 4), np.repeat(np.arange(4), 2)
    pts = SU.space_filling([0.0], [1.0], 8, seed=0)
    hits = []
    for _ in range(100):
        pile = lambda m: m + (rng.standard_normal((4, 2)) @ L.T * 0.4).reshape(-1)
        Y = np.stack([np.stack([pile(mean(p[0])) for _ in range(2)], axis=1) for p in pts])
        sur = SU.fit_replicated(pts, Y, [0.0], [1.0], obs, grp)
        rows = np.stack([pile(mean(truth)) for _ in range(4)])  # 4 measured piles per condition
        ybar = rows.mean(0)
        S = np.kron(np.eye(4), 0.16 * np.array([[1.0, 0.7], [0.7, 1.0]])) / 4
        fit = SU.invert_gls(sur, ybar, S)
        hits.append(fit["interval"][0, 0] <= truth <= fit["interval"][0, 1])
    assert 0.83 <= np.mean(hits) <= 0.97, np.mean(hits)


def test_gls_fit_does_not_depend_on_the_units_of_a_parameter():
    """A cohesion of scale 1e5 that moves the outputs little, beside a slope of scale 0.05 (the extend
    fit's case): the fit finds both, and the same point in the box when the cohesion is written in units
    of 1e5. Minimising in raw units stopped 0.04 of the box short along the cohesion."""
    conds = np.array([-1.0, 0.0, 1.0])

    def mean(u):  # u: (2,) unit-box coordinates -> (3 conditions x 2 observables,)
        angle = 20 + u[0] + 8 * u[1] * conds
        return np.column_stack([angle, 1.5 + 0.3 * u[0] ** 2 - 0.5 * u[1] + 0 * conds]).reshape(-1)

    truth_u = np.array([0.8, 0.35])
    found = []
    for scale in (1e5, 1.0):
        rng = np.random.default_rng(4)  # the same piles in both units
        lo, hi = np.array([1.0 * scale, 0.0]), np.array([1.6 * scale, 0.1])
        pts = SU.space_filling(lo, hi, 12, seed=3)
        Y = np.stack([mean((p - lo) / (hi - lo))[:, None] + rng.normal(0, 0.01, (6, 2)) for p in pts])
        sur = SU.fit_replicated(pts, Y, lo, hi)
        fit = SU.invert_gls(sur, mean(truth_u), np.full(6, 0.01), x0=0.5 * (lo + hi))
        found.append((fit["theta"] - lo) / (hi - lo))
        np.testing.assert_allclose(found[-1], truth_u, atol=0.01)
    np.testing.assert_allclose(found[0], found[1], atol=1e-3)


def test_one_target_two_parameters_is_a_level_set_not_a_nan():
    """One measured mean, two free parameters (the angle depends on a + b): neither is identified; each
    interval is its range along the level set (finite, inside the box, containing the truth's line);
    a second generator (a product response) the same. With two conditions that tell them apart, both are
    identified and get their ordinary interval."""
    rng = np.random.default_rng(3)
    lo, hi = np.array([0.0, 0.0]), np.array([1.0, 1.0])
    pts = SU.space_filling(lo, hi, 16, seed=1)
    for f in (lambda p: 10 * (p[..., 0] + p[..., 1]), lambda p: 20 * p[..., 0] * (0.5 + p[..., 1])):
        Y = np.stack([f(pts)[:, None] + rng.normal(0, 0.2, (16, 2))], axis=1)  # (16, 1 output, 2)
        sur = SU.fit_replicated(pts, Y, lo, hi)
        fit = SU.invert_gls(sur, np.array([f(np.array([0.3, 0.4]))]), np.array([[0.04]]))
        assert fit["identified"] == [False, False]
        iv = np.asarray(fit["interval"])
        assert np.all(np.isfinite(iv)) and np.all(iv[:, 0] >= lo - 1e-9) and np.all(iv[:, 1] <= hi + 1e-9)
        assert iv[0, 0] < 0.3 < iv[0, 1] and iv[1, 0] < 0.4 < iv[1, 1]
        assert fit["level_set"]["n_points"] > 10
    conds = np.array([0.0, 1.0])

    def two(p):  # two conditions: a + b and a - b + 1
        return np.stack([10 * (p[..., 0] + p[..., 1]), 10 * (p[..., 0] - p[..., 1] + 1)], axis=-1)

    Y = np.stack([two(pts)[:, c][:, None] + rng.normal(0, 0.2, (16, 2)) for c in range(len(conds))], axis=1)
    sur = SU.fit_replicated(pts, Y, lo, hi)
    fit = SU.invert_gls(sur, two(np.array([0.3, 0.4])), np.diag([0.04, 0.04]))
    assert fit["identified"] == [True, True] and fit["level_set"] is None
    assert np.all(np.isfinite(fit["sd"]))
