"""Condition-level diagnosis statistics (calib.stats.gls, diagnose_conditions) on data with a known answer.

Fast versions of bench/bench_diagnose_calibration.py: small Monte Carlo sizes with bounds that a wrong
reference (chi2 for F, rows as independent, no goodness of fit) would still fail.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.datasets import standin as SI
from calib.stats import gls as G
from calib.validate import diagnose as D


def _univariate(rng, C=5, n=3, K=2, sd=1.0, sd_dem=1.0, k=1, add=0.0, s=None):
    """One observable, C conditions: rows share the model's prediction (mean of K piles)."""
    x = np.linspace(-1, 1, C)
    J = np.column_stack([np.ones(C), x][:k]) if k <= 2 else None
    truth = 0.3 * J[:, 0] + (add * s if s is not None else 0)
    reps = rng.normal(0, sd_dem, (C, 1, K))
    y = np.repeat(truth, n)[:, None] + rng.normal(0, sd, (C * n, 1))
    g = np.repeat(np.arange(C), n)
    rows = lambda a: np.repeat(a, n, axis=0)
    cd, _ = G.from_rows(y, rows(reps.mean(2)), g, rows(J[:, None, :]), dem_reps=rows(reps))
    return cd


def test_rows_sharing_a_prediction_need_the_condition_level_test():
    """Per-row tests treat the n rows of a condition as independent; the GLS F test has its nominal size."""
    rng = np.random.default_rng(0)
    s = np.array([-1.0, 0.5, 2.0, -0.5, 1.0])
    n = 4
    p_gls, p_rows = [], []
    for _ in range(1000):
        cd = _univariate(rng, s=s, n=n, sd_dem=1.5)
        w = G.Whitened(cd)
        p_gls.append(G.nested_test(w, w.X, w.col(s[:, None]))["p_value"])
        # the old way: every row a separate residual with sigma^2 = sd^2 + sd_dem^2 / K, shared noise ignored
        r = np.repeat(cd.d[:, 0], n) / np.sqrt(cd.V[0, 0, 0] * n)
        p_rows.append(D.lr_test(r, np.ones((5 * n, 1)), np.repeat(s, n), bounded=False)["p_value"])
    p_gls, p_rows = np.array(p_gls), np.array(p_rows)
    # F(1, dof + nu): exact here; 1000 sets: SE of a 5 % rate 0.7 %
    assert 0.03 < np.mean(p_gls < 0.05) < 0.07, np.mean(p_gls < 0.05)
    assert np.mean(p_rows < 0.05) > 0.072, np.mean(p_rows < 0.05)  # rows as independent: measured 0.087


def test_f_not_chi2_when_the_scale_is_estimated():
    from scipy import stats

    rng = np.random.default_rng(1)
    s = np.array([-1.0, 0.5, 2.0, -0.5])
    F, chi = [], []
    for _ in range(1000):
        cd = _univariate(rng, C=4, s=s, K=2, n=2)
        w = G.Whitened(cd)
        t = G.nested_test(w, w.X, w.col(s[:, None]))
        F.append(t["p_value"])
        chi.append(float(stats.chi2.sf(t["F"], 1)))
    assert 0.002 < np.mean(np.array(F) < 0.01) < 0.02, np.mean(np.array(F) < 0.01)  # SE 0.3 %
    assert np.mean(np.array(chi) < 0.01) > 0.02, np.mean(np.array(chi) < 0.01)  # chi2_1: too liberal


def test_bootstrap_agrees_with_the_exact_f_reference():
    rng = np.random.default_rng(2)
    s = np.array([-1.0, 0.5, 2.0, -0.5, 1.0])
    cd = _univariate(rng, s=s, add=1.0)
    w = G.Whitened(cd)
    t = G.nested_test(w, w.X, w.col(s[:, None]))
    pb = G.bootstrap_p(cd, cd.J, s[:, None, None], t["F"], B=4000, seed=3)
    assert pb == pytest.approx(t["p_value"], abs=0.02 + 0.3 * t["p_value"])


def test_gauss_newton_removes_a_quadratic_base_misfit():
    rng = np.random.default_rng(3)
    C, m = 6, 2
    J = rng.normal(0, 1, (C, m, 1))
    J2 = rng.normal(0, 3, (C, m, 1))
    b = 0.7
    d = J[:, :, 0] * b + 0.5 * J2[:, :, 0] * b * b
    V = np.repeat(np.eye(m)[None] * 0.01, C, axis=0)
    cd = G.CondData(d, V, J, float("inf"), np.full(C, 4), [str(i) for i in range(C)], J2)
    bb, dn, _ = G.gauss_newton(cd)
    assert bb[0] == pytest.approx(b, rel=1e-6) and np.max(np.abs(dn)) < 1e-8
    cd.J2 = None
    _, dlin, _ = G.gauss_newton(cd)
    assert np.max(np.abs(dlin)) > 0.1  # the linear refit leaves the curvature as misfit


def _many(kind, effect, strength, n, seed, **kw):
    rng = np.random.default_rng(seed)
    w = SI.world(kind)
    nz = SI.Noise(w)
    out = []
    for _ in range(n):
        cd, c, p, _t = SI.simulate(rng, kind, effect, strength, w=w, noise=nz)
        out.append(
            D.diagnose_conditions(
                cd, c, patterns=p, bootstrap=kw.get("B", 400), seed=int(rng.integers(1 << 30))
            )
        )
    return out


def test_null_world_claims_nothing_and_gof_has_its_size():
    res = _many("cliff", None, 0.0, 80, 5, B=200)
    gof = np.array([r["base"]["gof"]["p_value"] for r in res])
    anysig = np.mean([any(e["significant"] for e in r["effects"]) for r in res])
    unexpl = np.mean([bool(r["unexplained"]) for r in res])
    assert 0.02 < np.mean(gof < 0.1) < 0.2, np.mean(gof < 0.1)  # nominal 0.10, SE 0.034
    assert anysig <= 0.05 and unexpl <= 0.05
    off = [e for r in res for e in r["effects"] if e["name"] == "offset"]
    assert not any(e["significant"] for e in off)


def test_power_and_interval_on_a_catalogued_effect():
    res = _many("resampled", "sintering", 0.2, 30, 6)
    first = np.mean([r["effects"][0]["name"] == "sintering" and r["effects"][0]["significant"] for r in res])
    assert first >= 0.8
    explains = np.mean([r["effects"][0]["verdict"] == "explains the misfit" for r in res])
    assert explains >= 0.7
    cov = np.mean(
        [
            e["strength_ci"][0] <= 0.2 <= e["strength_ci"][1]
            for r in res
            for e in r["effects"]
            if e["name"] == "sintering"
        ]
    )
    assert cov >= 0.75  # nominal 0.90, 30 sets: SE 0.055 (2.7 SE); measured 0.83; the bench uses 240 sets


def test_strength_interval_without_signature_noise_is_the_gls_interval():
    rng = np.random.default_rng(11)
    cd, c, _p, _t = SI.simulate(rng, "cliff", "sintering", 0.2)
    _b, dn, Jn = G.gauss_newton(cd)
    w = G.Whitened(cd, dn, Jn)
    t = G.nested_test(w, w.X, w.col(c["sintering"]["s"]))
    zero = np.zeros(cd.V.shape)
    r = G.strength_interval(cd, dn, Jn, c["sintering"]["s"], zero, start=(t["estimate"][0], t["se"][0]))
    assert r["estimate"] == pytest.approx(t["estimate"][0], rel=1e-5)
    assert r["ci"] == pytest.approx(list(t["ci"][0]), rel=1e-6)


def test_strength_interval_covers_with_noisy_signatures():
    """90 % intervals of a strong effect on both stand-in worlds (signatures from 2 noisy probe pairs).

    50 sets per world, pooled 100: at a true coverage of 0.90 the SE is 0.03, so >= 0.82 fails with
    probability ~0.4 %. The interval that takes the signature as exact (`strength_ci_gls`, before #13)
    covers 0.62-0.75 at this strength (bench: 0.6-0.8), pooled SE ~0.045: it fails the same bound.
    """
    new, old = [], []
    for kind, seed in (("cliff", 40), ("resampled", 41)):
        rng = np.random.default_rng(seed)
        w = SI.world(kind)
        nz = SI.Noise(w)
        for _ in range(50):
            cd, c, _p, _t = SI.simulate(rng, kind, "sintering", 0.3, w=w, noise=nz)
            r = D.diagnose_conditions(
                cd, {"sintering": c["sintering"]}, bootstrap=200, seed=int(rng.integers(1 << 30))
            )
            e = r["effects"][0]
            new.append(e["strength_ci"][0] <= 0.3 <= e["strength_ci"][1])
            old.append(e["strength_ci_gls"][0] <= 0.3 <= e["strength_ci_gls"][1])
    assert 0.82 <= np.mean(new) <= 0.98, np.mean(new)
    assert np.mean(old) < 0.82, np.mean(old)  # the check would fail on the old interval


def test_gof_after_without_signature_noise_is_the_plain_gof():
    rng = np.random.default_rng(12)
    cd, c, _p, _t = SI.simulate(rng, "cliff", "sintering", 0.2)
    _b, dn, Jn = G.gauss_newton(cd)
    w = G.Whitened(cd, dn, Jn)
    s = c["sintering"]["s"]
    sig = G.signature_parts(c["sintering"]["s_reps"], cd.parts["scale"])
    plain = G.gof(w, np.column_stack([w.X, w.col(s)]))
    zero = {**sig, "S": np.zeros_like(sig["S"])}
    assert G.eiv_gof(cd, dn, Jn, s, zero, 0.2)["F"] == pytest.approx(plain["F"], rel=1e-9)
    assert G.eiv_gof(cd, dn, Jn, s, sig, 0.0)["F"] == pytest.approx(plain["F"], rel=1e-9)
    assert G.eiv_gof(cd, dn, Jn, s, sig, 0.2)["F"] < plain["F"]  # W = V + a^2 S_s is larger than V


def test_gof_after_the_true_candidate_has_its_size_with_noisy_signatures():
    """A strong catalogued effect (0.3) on both stand-in worlds: once it is found, the goodness of fit after
    it must not call the rest 'unexplained' much more often than its level.

    30 sets per world, sintering the best in all 60 (seeds fixed). Measured: rejection rate 0.033 at
    0.01 and 0.12 at 0.10 (the old GOF, signature as an exact column: 0.23 and 0.57). Bounds at n = 60:
    at the 0.10 level SE 0.039 at nominal, so <= 0.20 is 2.6 SE of slack; the old GOF's 0.57 (SE 0.064)
    is 3.4 SE above the 0.35 it must exceed, so the last assert makes the check fail on the old GOF. At
    0.01: <= 0.10 (6 of 60; at a true 0.03, P(>= 7) < 1 %).
    """
    new, old = [], []
    for kind, seed in (("cliff", 50), ("resampled", 51)):
        rng = np.random.default_rng(seed)
        w = SI.world(kind)
        nz = SI.Noise(w)
        for _ in range(30):
            cd, c, _p, _t = SI.simulate(rng, kind, "sintering", 0.3, w=w, noise=nz)
            r = D.diagnose_conditions(
                cd, {"sintering": c["sintering"]}, bootstrap=200, seed=int(rng.integers(1 << 30))
            )
            if r["best"] == "sintering":
                new.append(r["gof_after"]["p_value"])
                old.append(r["gof_after_exact_signature"]["p_value"])
    new, old = np.array(new), np.array(old)
    assert len(new) >= 50, len(new)
    assert np.mean(new < 0.01) <= 0.10, np.mean(new < 0.01)
    assert np.mean(new < 0.10) <= 0.20, np.mean(new < 0.10)
    assert np.mean(old < 0.10) >= 0.35, np.mean(old < 0.10)  # the old GOF fails the bound above


@pytest.mark.parametrize("kind", ["cliff", "resampled"])
def test_u_shaped_misfit_outside_the_catalogue_is_reported(kind):
    res = _many(kind, "u_shape", 10.0, 25, 7)
    rep = [r for r in res if r["unexplained"]]
    assert len(rep) >= 0.8 * len(res)
    assert all(u["p_value"] < 0.01 for r in rep for u in r["unexplained"])
    # a catalogued candidate that absorbs the U leaving no detectable misfit: 2/25 (resampled) when
    # bootstrap p values were floored at 1/(B+1) = 1/401, 4/25 with the unfloored tail p (two more sets
    # where the two-sided membrane fit reaches Holm p < 0.01 and leaves a fit that passes)
    assert np.mean([any(e["verdict"] == "explains the misfit" for e in r["effects"]) for r in res]) <= 0.16
    # the conditions at the ends of the U (coldest, warmest) are named most often
    names = [c for r in rep for u in r["unexplained"] for c in u["conditions"]]
    cold = "T-18/P7" if kind == "cliff" else "T-20/P6"
    assert names.count(cold) >= 0.5 * len(rep)


def test_too_few_conditions_says_it_cannot_decide():
    rng = np.random.default_rng(8)
    y = rng.normal(0, 1, (4, 1))
    g = np.array([0, 0, 1, 1])
    J = np.ones((4, 1, 1))
    cd, _ = G.from_rows(y, np.zeros((4, 1)), g, J, dem_reps=rng.normal(0, 1, (4, 1, 2)))
    res = D.diagnose_conditions(
        cd, {"x": {"s": np.array([[1.0], [2.0]]), "nested": True, "bounded": True}}, bootstrap=100
    )
    e = res["effects"][0]
    assert not e["significant"] and not np.isfinite(e["p_value"])
    assert any("too few conditions" in c for c in res["cannot_decide"])


def test_collinear_candidate_is_named_undecidable():
    """A candidate whose signature a base refit reproduces is never significant, and the output says why."""
    rng = np.random.default_rng(9)
    for _ in range(3):
        cd, c, p, _t = SI.simulate(rng, "cliff", "sintering", 0.3)
        c["refit_copy"] = {
            "s": 2.0 * cd.J[:, :, 0] + rng.normal(0, 0.01, cd.d.shape),
            "nested": True,
            "bounded": False,
        }
        r = D.diagnose_conditions(cd, c, patterns=p, bootstrap=400)
        e = [x for x in r["effects"] if x["name"] == "refit_copy"][0]
        assert e["cos_base_span"] > 0.95 and not e["significant"]
        assert any(t.startswith("refit_copy:") and "cannot tell" in t for t in r["cannot_decide"])


def test_membrane_adhesion_is_two_sided():
    from calib.model.effects import get_effect

    assert get_effect("membrane_adhesion").BOUNDED is False


def test_verification_band_for_a_mean_of_k_piles():
    from calib.stats.optimize import verification_band
    from calib.stats.rsm import QuadraticRSM

    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (20, 2))
    y = 30 + 3 * X[:, 0] - 2 * X[:, 1] + X[:, 0] ** 2 + rng.normal(0, 1.5, 20)
    m = QuadraticRSM(["A", "B"]).fit(X, y)
    x = np.zeros((1, 2))
    one = verification_band(m, x, piles=1)
    pi = m.predict_interval(x)
    assert one["lower"].iloc[0] == pytest.approx(pi["lower"].iloc[0])
    four = verification_band(m, x, piles=4)
    se_fit = pi["se_fit"].iloc[0]
    assert four["se_band"].iloc[0] == pytest.approx(np.sqrt(m.mse_ / 4 + se_fit**2))
    tse = verification_band(m, x, piles=4, target_se=0.8)
    assert tse["se_band"].iloc[0] == pytest.approx(np.sqrt(m.mse_ / 4 + se_fit**2 + 0.64))


def test_categorical_pattern_at_condition_level():
    """A label column (e.g. substrate) is tested by its level indicators, at condition level."""
    rng = np.random.default_rng(10)
    hits_null, hits_alt = 0, 0
    labels = ["pvc", "pvc", "steel", "steel", "wood", "wood"]
    for _ in range(40):
        for shift, key in ((0.0, "null"), (6.0, "alt")):
            cd, c, _p, _t = SI.simulate(rng, "cliff")
            cd.d[2:4, 0] += shift  # the steel conditions' angles
            pats = G.pattern_columns({"substrate": labels}, 6, 2, SI.OBS)
            assert ("substrate", "angle_deg", "categorical") in pats
            r = D.diagnose_conditions(cd, c, patterns=pats, bootstrap=200)
            p = [x for x in r["patterns"] if x["observable"] == "angle_deg"][0]["p_value"]
            if key == "null":
                hits_null += p < 0.05
            else:
                hits_alt += p < 0.05
    assert hits_null <= 6 and hits_alt >= 24, (hits_null, hits_alt)


def test_w_with_a_swamping_rank_deficient_signature_noise_still_factors():
    """W = V + a^2 S_s with S_s of rank 1 (a structural signature's noise with two observables) and a the
    far end of the interval search: in rounding V vanishes and Cholesky failed (a live diagnosis
    traceback). restore_pd restores it; a W that factors is returned as it is."""
    V = np.array([[49.0, 0.61], [0.61, 3.46]])
    u = np.array([45.5, -119.1])
    S = np.outer(u, u) / 100.0
    assert G.restore_pd(V + S) is not None and np.array_equal(G.restore_pd(V + S), V + S)
    W = V + 1e18 * S
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(W)
    L = np.linalg.cholesky(G.restore_pd(W))
    assert np.allclose(L @ L.T, W, rtol=1e-9, atol=1e-6 * np.abs(W).max())
