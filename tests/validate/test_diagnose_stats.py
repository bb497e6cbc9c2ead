"""Statistics of calib.diagnose and calib.surrogate on a fast stand-in response model.

The stand-in (calib.diagnose.standin_response) is a cheap analytic function of one base parameter,
the conditions and a hidden effect, plus Gaussian noise -- NOT a pile. It lets the tests measure the
false-positive rate and the power of the whole test procedure over many synthetic datasets.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.stats import surrogate as SU
from calib.validate import diagnose as D

TEMPS = np.repeat([-18.0, -12.0, -6.0, -2.0], 2)
PLAT = np.full_like(TEMPS, 7.0)


def dataset(rng, strength, sigma=1.0, theta_true=1.0, theta_model=0.9, probe_noise=0.5, kind="sintering"):
    """One synthetic diagnosis: measured y, model f, base signature J, two candidates' signatures."""
    y = D.standin_response(theta_true, TEMPS, PLAT, strength, kind) + rng.normal(0, sigma, TEMPS.size)
    f = D.standin_response(theta_model, TEMPS, PLAT) + rng.normal(0, 0.3, TEMPS.size)
    h = 0.2
    J = (
        (
            D.standin_response(theta_model + h, TEMPS, PLAT)
            - D.standin_response(theta_model, TEMPS, PLAT)
            + rng.normal(0, probe_noise, TEMPS.size)
        )
        / h
    )[:, None]
    step = 0.04
    s_sint = (
        D.standin_response(theta_model, TEMPS, PLAT, step, "sintering")
        - D.standin_response(theta_model, TEMPS, PLAT)
        + rng.normal(0, probe_noise, TEMPS.size)
    ) / step
    s_off = (
        D.standin_response(theta_model, TEMPS, PLAT, 0.5, "offset")
        - D.standin_response(theta_model, TEMPS, PLAT)
        + rng.normal(0, probe_noise, TEMPS.size)
    ) / 0.5
    sig = np.full(TEMPS.size, np.hypot(sigma, 0.3))
    cands = {
        "sintering": {"s": s_sint, "nested": True, "bounded": True, "shift": None},
        "offset": {"s": s_off, "nested": True, "bounded": True, "shift": None},
    }
    groups = np.repeat(np.arange(4), 2)
    return y, f, sig, J, cands, groups


def rates(strength, n=600, alpha=0.01, seed=0, **kw):
    rng = np.random.default_rng(seed)
    hits = {"sintering": 0, "offset": 0, "any": 0, "first": 0}
    for _ in range(n):
        res = D.diagnose_arrays(*dataset(rng, strength, **kw), alpha=alpha)
        sig = {e["name"]: e["significant"] for e in res["effects"]}
        hits["sintering"] += sig["sintering"]
        hits["offset"] += sig["offset"]
        hits["any"] += any(sig.values())
        hits["first"] += res["effects"][0]["name"] == "sintering" and sig["sintering"]
    return {k: v / n for k, v in hits.items()}


def test_mixture_p_values_uniform_under_null():
    """Bounded LR: P(p < a) = a under the null (50:50 chi2_0 / chi2_1 mixture), without overdispersion."""
    rng = np.random.default_rng(3)
    n, ps = 30, []
    for _ in range(4000):
        r = rng.normal(size=n)
        J = rng.normal(size=(n, 2))
        s = rng.normal(size=n)
        ps.append(D.lr_test(r, J, s, bounded=True, overdispersion=False)["p_value"])
    ps = np.array(ps)
    assert abs(np.mean(ps == 1.0) - 0.5) < 0.04  # half the fits hit the bound
    for a in (0.05, 0.1, 0.2):
        assert abs(np.mean(ps < a) - a) < 0.015, (a, np.mean(ps < a))
    # the naive chi2_1 p value would be twice as large: the mixture halves it
    two = [
        D.lr_test(rng.normal(size=n), None, rng.normal(size=n), bounded=False)["p_value"] for _ in range(2000)
    ]
    assert abs(np.mean(np.array(two) < 0.1) - 0.1) < 0.025


def test_holm():
    adj = D.holm([0.01, 0.04, 0.03, 0.5])
    np.testing.assert_allclose(adj, [0.04, 0.09, 0.09, 0.5])
    assert list(D.holm([0.2])) == [0.2]


def test_bic_and_cosines():
    assert D.bic(10.0, 2, 100) == pytest.approx(10 + 2 * np.log(100))
    J = np.array([[1.0, 0], [0, 1], [0, 0]])
    assert D.cosine_to_span(np.array([1.0, 1, 0]), J) == pytest.approx(1.0)
    assert D.cosine_to_span(np.array([0.0, 0, 1]), J) == pytest.approx(0.0)
    assert D.cosine(np.array([1.0, 0]), np.array([1.0, 1])) == pytest.approx(2**-0.5)


def test_false_positive_rate_and_power_on_standin():
    null = rates(0.0, n=600, seed=11)
    power = rates(0.03, n=300, seed=12)
    print(
        f"stand-in: false positives (alpha 0.01, Holm over 2) {null['any']:.3f}; "
        f"power at strength 0.03: {power['first']:.3f} (sintering ranked first and significant)"
    )
    assert null["any"] <= 0.02
    assert null["offset"] == 0.0  # collinear with the base parameter: never claimed
    assert power["first"] >= 0.8


def test_nonlinear_misfit_without_the_effect_is_not_claimed_by_offset():
    rng = np.random.default_rng(5)
    res = D.diagnose_arrays(*dataset(rng, 0.05))
    assert res["effects"][0]["name"] == "sintering"
    off = [e for e in res["effects"] if e["name"] == "offset"][0]
    assert off["cos_base_span"] > 0.95 and not off["significant"]


def test_surrogate_recovers_quadratic_optimum():
    rng = np.random.default_rng(0)
    lo, hi = np.array([0.0, -1.0]), np.array([2.0, 1.0])
    x = np.linspace(0, 1, 12)
    truth = np.array([1.3, -0.4])

    def model(t):
        return 3 * t[0] * x + t[1] * (x - 0.5) ** 2 * 4 + 0.5 * t[0] ** 2

    y = model(truth) + rng.normal(0, 0.02, x.size)
    pts = SU.space_filling(lo, hi, 9)
    Y = np.array([model(p) for p in pts])
    sur = SU.fit(pts, Y, lo, hi)
    res = SU.invert_wls(sur, y, np.full(x.size, 0.02))
    np.testing.assert_allclose(res["theta"], truth, atol=0.05)
    assert np.all(res["sd"] > 0) and np.all(res["sd"] < 0.1)
    assert res["overdispersion"] < 3
    # the same data with sigmas stated 5x too small: the misfit widens the SDs back (Birge ratio)
    small = SU.invert_wls(sur, y, np.full(x.size, 0.004))
    assert small["overdispersion"] > 5
    np.testing.assert_allclose(
        small["sd"],
        res["sd"] * np.sqrt(small["overdispersion"] / max(res["overdispersion"], 1)) / 5,
        rtol=0.05,
    )


def test_photo_sd_combines_views_piles_and_camera():
    """synth's stated SD of one photographed angle: view-to-view + pile-to-pile + camera route."""
    from calib.datasets.synth import photo_sd

    rng = np.random.default_rng(0)
    sw, sb, sc = 3.0, 2.0, 1.0
    prov, meta = [], []
    for ci in range(40):
        mu = 30 + ci * 0.5
        for r in range(3):
            pile = mu + rng.normal(0, sb)
            views = pile + rng.normal(0, sw, 4)
            flanks = np.concatenate([views, views])  # left = right here: the view mean is the view
            prov.append(
                {
                    "status": "ok",
                    "observables": {"sector_deg": flanks.tolist()},
                    "image_angle_deg": float(views[0] + rng.normal(0, sc)),
                }
            )
            meta.append((ci, r))
    prov.append({"status": "clogged", "observables": {}})
    meta.append((0, 3))
    assert photo_sd(prov, meta) == pytest.approx(math.sqrt(sw**2 + sb**2 + sc**2), rel=0.08)
    assert math.isnan(photo_sd(prov[:1], meta[:1]))  # one pile: no pile-to-pile estimate


def test_candidate_without_usable_rows_is_left_out():
    from calib.validate.diagnose import diagnose_arrays

    rng = np.random.default_rng(1)
    n = 12
    y = rng.normal(0, 1, n)
    J = rng.normal(0, 1, (n, 1))
    cands = {
        "ok": {"s": rng.normal(0, 1, n), "nested": True, "bounded": True, "shift": None},
        "failed": {"s": np.full(n, np.nan), "nested": True, "bounded": True, "shift": None},
    }
    res = diagnose_arrays(y, np.zeros(n), np.ones(n), J, cands, np.arange(n))
    assert [e["name"] for e in res["effects"]] == ["ok"]
    assert res["left_out"] == ["failed"]


def test_second_candidate_explaining_the_same_misfit_is_not_needed_given_the_best():
    """Two candidates with similar signatures are both significant alone; given the best, the other is not."""
    from calib.validate.diagnose import diagnose_arrays

    rng = np.random.default_rng(4)
    n = 40
    J = rng.normal(0, 1, (n, 1))
    s_true = rng.normal(0, 1, n) ** 2
    s_alike = s_true + rng.normal(0, 0.3, n)
    s_other = rng.normal(0, 1, n) ** 2
    y = 0.5 * J[:, 0] + 3.0 * s_true + rng.normal(0, 1, n)
    cands = {
        "truth": {"s": s_true, "nested": True, "bounded": True, "shift": None},
        "alike": {"s": s_alike, "nested": True, "bounded": True, "shift": None},
        "other": {"s": s_other, "nested": True, "bounded": True, "shift": None},
    }
    res = diagnose_arrays(y, np.zeros(n), np.ones(n), J, cands, np.arange(n), overdispersion=False)
    e = {x["name"]: x for x in res["effects"]}
    assert res["effects"][0]["name"] == "truth"
    assert e["alike"]["significant"]  # alone it explains most of the misfit
    assert e["alike"]["given_best"] == "truth" and not e["alike"]["significant_given_best"]
    assert e["alike"]["p_given_best"] > 0.01
    assert "p_given_best" not in e["truth"]


def test_loo_with_a_single_group_has_no_prediction():
    from calib.validate.diagnose import loo_rmse

    y, f = np.array([1.0, 2.0, 3.0]), np.zeros(3)
    X = np.ones((3, 1))
    assert math.isnan(loo_rmse(y, f, X, np.ones(3), [0, 0, 0]))
    assert loo_rmse(y, f, X, np.ones(3), [0, 1, 2]) == pytest.approx(
        math.sqrt(np.mean([1.5**2, 0.0, 1.5**2]))
    )
