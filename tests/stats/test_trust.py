"""Trust-region calibration (calib.stats.trust) on two independent analytic worlds with a known truth.

The truth lies outside the first box (a base parameter and an effect strength): the loop must walk
there, end interior and cover the truth with its 90 % interval in most repeats. Repeats are few here
(bench/calibrate_measurements.md has >= 50); the bounds still fail an interval that is too narrow:
with true coverage 0.9, P(fewer than 5 of 8 covered) = 0.005; with intervals half as wide (coverage
about 0.6) the chance to pass is 0.6.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.datasets import worlds as W
from calib.stats import trust

WORLDS = {
    # truth (1.7e5 J/m3, 0.04 /degC); first box X0 [6e4, 1.4e5], slope [0.06, 0.16]: both outside
    "cliff": (W.cliff, [6e4, 0.06], [1.4e5, 0.16]),
    # truth (0.9, 0.25); first box [0.2, 0.5] x [0, 0.1]; heavy tails and a model discrepancy
    "powerlaw": (W.powerlaw, [0.2, 0.0], [0.5, 0.1]),
}


def _repeats(name, n, seed0=0, **kw):
    make, lo, hi = WORLDS[name]
    w = make()
    out = []
    for rep in range(n):
        pb = W.problem(w, np.random.default_rng(seed0 + rep), lo, hi)
        out.append(trust.solve(pb, **kw))
    return w, lo, hi, out


@pytest.mark.parametrize("name", list(WORLDS))
def test_walks_out_of_the_first_box_ends_interior_and_covers_the_truth(name):
    w, lo, hi, res = _repeats(name, 8, seed0=11)
    assert np.all((w.truth < np.array(lo)) | (w.truth > np.array(hi)))  # both outside the first box
    conv = [r["converged"] for r in res]
    assert sum(conv) >= 6, [r["reasons"] for r in res]
    for r in res:
        assert r["rounds"][0]["action"].startswith("moved")  # the first box held no optimum
        assert not any(b and not lim for b, lim in zip(r["at_bound"], r["at_limit"]))
        assert all(rr["piles"] >= 0 for rr in r["rounds"]) and r["piles"] == sum(
            rr["piles"] for rr in r["rounds"]
        )
    iv = np.array([r["interval"] for r in res])  # (reps, d, 2)
    cover = (iv[:, :, 0] <= w.truth) & (w.truth <= iv[:, :, 1])
    assert np.all(cover.sum(axis=0) >= 5), cover
    # and the intervals are not uselessly wide: the median half-width is below half the first box's width
    half = np.median((iv[:, :, 1] - iv[:, :, 0]) / 2, axis=0)
    assert np.all(half < 0.5 * (np.array(hi) - np.array(lo))), half


def test_reused_points_cost_no_piles():
    """A re-run on the same problem evaluates nothing new (the cache), and round costs add up."""
    make, lo, hi = WORLDS["cliff"]
    pb = W.problem(make(), np.random.default_rng(3), lo, hi)
    r1 = trust.solve(pb)
    n = pb.piles()
    r2 = trust.solve(pb)
    assert pb.piles() == n and r2["piles"] == 0
    np.testing.assert_allclose(r2["theta"], r1["theta"])


def test_a_fit_that_cannot_converge_says_so():
    """One round, truth outside the box: the optimum is on a bound, converged is false, the reason named."""
    make, lo, hi = WORLDS["cliff"]
    pb = W.problem(make(), np.random.default_rng(4), lo, hi)
    r = trust.solve(pb, max_rounds=1)
    assert r["converged"] is False
    assert any("bound of the search box" in s for s in r["reasons"])
    assert any(r["at_bound"]) and not any(r["at_limit"])


def test_strength_at_its_physical_limit_is_stated():
    """The truth wants a negative strength (cohesion falling towards 0 degC), the catalogue's limit is 0:
    the strength ends on its limit, flagged as such (not as a box bound), and the loop stops there."""
    w = W.cliff(truth=(1.7e5, -0.03))
    pb = W.problem(w, np.random.default_rng(5), [6e4, 0.02], [1.4e5, 0.12])
    r = trust.solve(pb)
    assert r["at_limit"][1] and r["theta"][1] == pytest.approx(0.0, abs=1e-9)
    assert not r["at_limit"][0]
    assert not any("bound of the search box" in s for s in r["reasons"])
    # the interval stops at the limit (a Wald interval around 0 would reach below it)
    assert r["interval"][1][0] == 0.0 and r["fit"]["interval"][1][0] < 0.0 < r["interval"][1][1]


def test_no_effect_in_the_truth_is_covered():
    """Slope 0 in the truth: the interval of the strength contains 0 (its null)."""
    w = W.cliff(truth=(1.7e5, 0.0))
    pb = W.problem(w, np.random.default_rng(5), [6e4, 0.02], [1.4e5, 0.12])
    r = trust.solve(pb)
    assert r["at_limit"][1] or r["interval"][1][0] <= 0.0 <= r["interval"][1][1]
    assert r["interval"][0][0] <= 1.7e5 <= r["interval"][0][1]


@pytest.mark.parametrize("verify", [2, trust.VERIFY_MAX])
def test_every_design_point_has_seeds_of_its_own(verify):
    """No two surrogate points share a replicate index (a seed), and none shares one with a verification
    pile: a shared seed makes every point's piles err together, an offset no variance counts. More
    verification piles than VERIFY_MAX would take the next round's seeds: refused."""
    make, lo, hi = WORLDS["cliff"]
    pb = W.problem(make(), np.random.default_rng(6), lo, hi)
    seen, inner = [], pb.evaluate

    def evaluate(points, replicates):
        seen.extend(tuple(map(int, r)) for r in np.atleast_2d(replicates))
        assert len(np.atleast_2d(replicates)) == len(np.atleast_2d(points))
        return inner(points, replicates)

    pb.evaluate = evaluate
    r = trust.solve(pb, verify=verify)
    assert len(r["rounds"]) > 1 and len(seen) > 20
    flat = [i for rep in seen for i in rep]
    assert len(flat) == len(set(flat)), "two piles of the loop share a replicate index"
    with pytest.raises(ValueError, match="verify"):
        trust.solve(pb, verify=trust.VERIFY_MAX + 1)


def test_verification_keeps_its_size_when_seeds_fix_most_of_the_pile_noise():
    """As DEM seeds do (seed_share 0.8 of the pile variance): verification at the optimum rejects at its
    level, not more. bench/calibrate_measurements.md (60 repeats): P(p < 0.01) 0.034 with a seed per point,
    0.162 with the replicate indices shared across points (the old loop). Here 16 repeats: 0 of 29 tests
    rejected per point, 5 of 35 shared; the bound is at most 1."""
    make, lo, hi = WORLDS["cliff"]
    w, ps = make(), []
    for rep in range(16):
        r = trust.solve(W.problem(w, np.random.default_rng(100 + rep), lo, hi, seed_share=0.8))
        ps += [rr["verification_p"] for rr in r["rounds"] if rr.get("verification_p") is not None]
    assert len(ps) >= 24
    assert sum(p < 0.01 for p in ps) <= 1, sorted(ps)[:5]


def _u_problem(rng, vertex: float):
    """One parameter, two observables at four conditions that share their piles; the mean turns at
    `vertex` (a U), the measured means lie below its minimum: the chi2 optimum is the turn, where the
    slopes vanish and the Gauss-Newton SD is unbounded although 8 means face 1 parameter."""
    T = np.array([[-20.0], [-14.0], [-8.0], [-3.0]])

    def mean(theta, cond):
        x = np.log(theta[0] / vertex)
        return np.column_stack(
            [np.full(len(cond), 28.0 + 60.0 * x * x), np.full(len(cond), 34.0 + 80.0 * x * x)]
        )

    def noise(r, m):
        return m + r.standard_normal((1, m.shape[1])) * np.array([0.3, 0.2])  # one pile for every condition

    below = np.full((4, 2), -4.0)  # the measured means: 4 degrees under the turn
    obs = ["angle_deg", "angle_traditional_deg"]
    w = W.World("u", ["X0"], obs, T, mean, noise, np.array([vertex]), np.array([1e3]), np.array([1e7]), below)
    return W.problem(w, rng, [8.4e4], [1.16e5], rows_per_condition=3)


def test_an_optimum_where_the_surrogate_turns_widens_the_box_once():
    """Enough means but an unresolved parameter: the box is widened once (not declared a level set at
    once, as a noise-shaped quadratic in a narrow box made a live calibration do); a response that still
    turns there is then said to be not identified, after one round more, not many."""
    r = trust.solve(_u_problem(np.random.default_rng(8), 1.0e5))
    actions = [rr["action"] for rr in r["rounds"]]
    assert sum(a.startswith("widened") for a in actions) == 1, actions
    i = next(k for k, a in enumerate(actions) if a.startswith("widened"))
    w0 = r["rounds"][i]["box_high"][0] - r["rounds"][i]["box_low"][0]
    w1 = r["rounds"][i + 1]["box_high"][0] - r["rounds"][i + 1]["box_low"][0]
    assert w1 > 1.5 * w0  # the next round's box is wider
    assert r["converged"] is False and any("not identified" in s for s in r["reasons"])
    assert any("even over a widened box" in s for s in r["reasons"]), r["reasons"]
    one = trust.solve(_u_problem(np.random.default_rng(8), 1.0e5), max_rounds=2)  # no round to widen in
    assert not any(rr["action"].startswith("widened") for rr in one["rounds"])
    assert any("no round was left to widen the box" in s for s in one["reasons"]), one["reasons"]
