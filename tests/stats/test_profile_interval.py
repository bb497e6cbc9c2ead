"""The trust region's reported interval: a profile over the surrogate with its error taken where each value
is tried (surrogate.profile_interval). Checked against Gauss-Newton where the two must agree (a model
linear in the parameters, a surrogate with no error to speak of) and against a truth on a world whose
mean a quadratic fits exactly, where Gauss-Newton's interval falls short (bench/calibrate_measurements.md).
"""

from __future__ import annotations

import numpy as np

from calib.datasets import worlds as W
from calib.stats import surrogate as SU
from calib.stats import trust
from calib.validate.fit_result import FitResult


def _linear_surrogate(rng):
    """Three conditions x one observable, linear in two parameters, piles with a negligible scatter."""
    lo, hi = np.array([0.0, 0.0]), np.array([1.0, 1.0])
    pts = SU.space_filling(lo, hi, 20, seed=3)
    A = np.array([[2.0, 0.5], [1.0, -1.5], [0.3, 2.5]])
    mean = pts @ A.T + 10.0
    Yrep = mean[:, :, None] + 1e-7 * rng.standard_normal((len(pts), 3, 3))
    return SU.fit_replicated(pts, Yrep, lo, hi), A, lo, hi


def test_profile_equals_gauss_newton_for_a_linear_model_with_an_exact_surrogate():
    """chi2 is exactly quadratic in theta and the surrogate carries no error: the profile's end where chi2
    rises by phi F(1, M - d) is the Gauss-Newton end theta +- t(M - d) SD, since t^2 = F(1, .)."""
    rng = np.random.default_rng(0)
    sur, A, lo, hi = _linear_surrogate(rng)
    ybar = A @ np.array([0.4, 0.3]) + 10.0 + np.array([0.05, -0.04, 0.03])
    S = np.array([0.02, 0.03, 0.025]) ** 2
    fit = SU.invert_gls(sur, ybar, S, lo, hi, level=0.90)
    prof = SU.profile_interval(sur, ybar, S, fit, np.array([-5.0, -5.0]), np.array([5.0, 5.0]))
    assert not prof["open"].any()
    np.testing.assert_allclose(prof["interval"], fit["interval"], rtol=0, atol=2e-4)


def test_profile_is_wider_where_the_surrogate_is_unsure_beyond_its_points():
    """The same fit with noisy piles: the profile takes the surrogate's growing error away from the optimum,
    so it is never narrower than Gauss-Newton on either side, and it contains the optimum."""
    rng = np.random.default_rng(1)
    lo, hi = np.array([0.0, 0.0]), np.array([1.0, 1.0])
    pts = SU.space_filling(lo, hi, 12, seed=3)
    A = np.array([[2.0, 0.5], [1.0, -1.5], [0.3, 2.5]])
    Yrep = (pts @ A.T + 10.0)[:, :, None] + 0.3 * rng.standard_normal((len(pts), 3, 2))
    sur = SU.fit_replicated(pts, Yrep, lo, hi)
    ybar = A @ np.array([0.4, 0.3]) + 10.0
    S = np.full(3, 0.05**2)
    fit = SU.invert_gls(sur, ybar, S, lo, hi, level=0.90)
    iv = SU.profile_interval(sur, ybar, S, fit, np.array([-5.0, -5.0]), np.array([5.0, 5.0]))["interval"]
    gn = fit["interval"]
    assert np.all(iv[:, 0] <= fit["theta"]) and np.all(fit["theta"] <= iv[:, 1])
    assert np.all(iv[:, 0] <= gn[:, 0] + 1e-6) and np.all(iv[:, 1] >= gn[:, 1] - 1e-6)


def test_covers_on_a_world_a_quadratic_fits_exactly_where_gauss_newton_does_not():
    """Truth outside the first box, skewed pile noise, a weakly acting second parameter: over 16 repeats
    the profile covers X1 at least 12 times (true coverage 0.85 passes with 0.92; Gauss-Newton's 0.56,
    bench/calibrate_measurements.md, would pass with 0.06), and at least as often as Gauss-Newton."""
    w = W.smooth()
    cover, cover_gn = [], []
    for rep in range(16):
        r = trust.solve(W.problem(w, np.random.default_rng(700 + rep), [0.1, 0.6], [0.3, 0.9]))
        assert r["interval_method"] == "profile"
        iv, gn = r["interval"], r["interval_gauss_newton"]
        cover.append((iv[:, 0] <= w.truth) & (w.truth <= iv[:, 1]))
        cover_gn.append((gn[:, 0] <= w.truth) & (w.truth <= gn[:, 1]))
    cover, cover_gn = np.array(cover), np.array(cover_gn)
    assert cover[:, 1].sum() >= 12, cover.sum(axis=0)
    assert np.all(cover.sum(axis=0) >= cover_gn.sum(axis=0))


def test_an_open_interval_widens_the_box_until_the_extensions_are_spent():
    """A verified optimum whose profile interval runs past the searched range (short of a physical limit)
    is not the end: the box widens on that side and the round repeats. An end is left open only when the
    loop has spent its extensions or its rounds."""
    w = W.smooth()
    extended = 0
    for rep in range(10):
        r = trust.solve(W.problem(w, np.random.default_rng(900 + rep), [0.1, 0.6], [0.3, 0.9]))
        acts = [x["action"] for x in r["rounds"]]
        n_ext = sum(a.startswith("extended") for a in acts)
        extended += n_ext > 0
        for k, a in enumerate(acts):
            if a.startswith("extended"):  # the next box is wider on the open side
                lo0, hi0 = np.array(r["rounds"][k]["box_low"]), np.array(r["rounds"][k]["box_high"])
                lo1, hi1 = np.array(r["rounds"][k + 1]["box_low"]), np.array(r["rounds"][k + 1]["box_high"])
                assert np.any(hi1 - lo1 > hi0 - lo0 + 1e-12)
        if np.any(r["interval_open"]):
            assert n_ext == trust.MAX_EXTEND or len(acts) == 8, acts
    assert extended >= 2  # the step is exercised on this world


def test_the_result_says_profile_and_which_end_is_open(tmp_path):
    """`calibrate --measurements` prints the interval's kind and an end the surrogate's points do not bound;
    both survive the result file."""
    res = FitResult(names=["X0", "X3"], theta=[1.3e5, 0.3], sd=[6e3, 0.02],
                    interval=[[1.2e5, 1.5e5], [0.27, 0.33]], interval_method="profile",
                    interval_open=[[False, True], [False, False]], identified=[True, True],
                    converged=True, n_runs=20, n_new_runs=20)  # fmt: skip
    back = FitResult.load(res.save_in(tmp_path))
    lines = back.lines()
    x0 = next(s for s in lines if s.startswith("X0 = "))
    x3 = next(s for s in lines if s.startswith("X3 = "))
    assert "90 % profile interval 1.2e+05 .. 1.5e+05" in x0 and "open above" in x0 and "below" not in x0
    assert "open" not in x3
