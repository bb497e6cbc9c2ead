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
