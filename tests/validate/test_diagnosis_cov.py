"""Well-posed covariances, redundant observables and unfloored p values of the condition-level diagnosis
(calib.stats.gls, diagnose_conditions): sets of the shapes a photographed study gives."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from calib.stats import gls as G
from calib.stats.multiple import holm, tail_p
from calib.validate import diagnose as D


def _set(rng, C=4, m=2, n=3, K=2, shared=True, sd=2.0, sd_dem=7.0, trend=0.0, redundant=False, T=None):
    """Rows of a photographed set: C conditions (temperatures), n measured piles each, m observables;
    model piles K per condition, the same piles everywhere when `shared` (the base model reads no column
    that varies). redundant: a first column that is the mean of the next two (a photo's angle_deg)."""
    T = np.linspace(-20, -3, C) if T is None else np.asarray(T, float)
    mm = m - 1 if redundant else m
    base = 30.0 + np.arange(mm)
    reps = rng.normal(base[None, :, None], sd_dem, (1 if shared else C, mm, K))
    reps = np.repeat(reps, C, axis=0) if shared else reps
    mu = base[None, :] + trend * (T - T.mean())[:, None]
    y = np.repeat(mu, n, axis=0) + rng.normal(0, sd, (C * n, mm))
    if redundant:
        mean = lambda a, ax: a.take([0], ax) * 0.5 + a.take([1], ax) * 0.5
        y = np.concatenate([mean(y, 1), y], axis=1)
        model_mean = reps.mean(axis=1, keepdims=True) + rng.normal(0, 0.5, (C, 1, K))  # a sector mean
        reps = np.concatenate([np.repeat(model_mean[:1], C, 0) if shared else model_mean, reps], axis=1)
    g = np.repeat(np.arange(C), n)
    rows = lambda a: np.repeat(a, n, axis=0)
    J = np.ones((C, m, 1))
    sd_rows = np.full((C * n, m), sd) if n == 1 else None
    cd, _ = G.from_rows(y, rows(reps.mean(2)), g, rows(J), dem_reps=rows(reps), sd_rows=sd_rows)
    obs = [f"o{j}" for j in range(m)]
    pats = G.pattern_columns({"temperature_c": T.tolist()}, C, m, obs)
    s = np.repeat((T - T.mean())[:, None], m, axis=1) * 0.1
    cands = {"sintering": {"s": s, "nested": True, "bounded": True, "shift": None}}
    return cd, cands, pats


def test_shared_model_piles_with_two_flanks_do_not_crash_and_count_their_dof():
    """The reported crash: 4 temperatures the base model ignores, two flank angles, K = 2 piles shared by
    every condition (a DEM covariance of rank 1); before, nu_D was counted 4 times (4 dof) and the
    rank-1 estimate was used as a full covariance."""
    for seed in range(20):
        cd, cands, pats = _set(np.random.default_rng(seed))
        assert cd.parts["nu_D"] == 1  # one pair of distinct piles: 1 dof, not 4
        assert not cd.parts["full_D"]
        assert any("share 1 distinct sets of model piles" in x for x in cd.notes)
        res = D.diagnose_conditions(cd, cands, patterns=pats, bootstrap=200, seed=seed)
        assert 0 <= res["base"]["gof"]["p_value"] <= 1


def test_rank_deficient_full_covariance_is_shrunk_and_said():
    """Two observables perfectly correlated but not a non-negative combination (one falls as the other
    rises): not dropped, and the full covariance they give is shrunk to a positive definite one."""
    rng = np.random.default_rng(3)
    x = rng.normal(size=12)
    y = np.column_stack([x, 5.0 - 2.0 * x])
    g = np.repeat(np.arange(4), 3)
    cd, _ = G.from_rows(y, np.zeros_like(y), g, np.ones((12, 2, 1)), sd_dem=[1.0, 1.0])
    assert cd.parts["dropped"] == [] and cd.parts["full_w"]
    assert np.linalg.eigvalsh(cd.parts["Sw"])[0] > 0
    assert any("shrunk toward its diagonal" in x for x in cd.notes)
    assert np.all(np.isfinite(G.Whitened(cd).z))


@pytest.mark.parametrize("seed", range(6))
def test_random_small_sets_never_raise_and_state_their_dof(seed):
    """Property: 1-4 observables, 1-3 measured piles, 2-3 model piles, conditions that do or do not change
    the base spec, with or without a redundant mean column: no exception; dofs as stated."""
    rng = np.random.default_rng(100 + seed)
    for _ in range(8):
        m = int(rng.integers(1, 5))
        n = int(rng.integers(1, 4))
        K = int(rng.integers(2, 4))
        C = int(rng.integers(3, 7))
        shared = bool(rng.integers(2))
        redundant = bool(m >= 3 and rng.integers(2))
        cd, cands, pats = _set(rng, C=C, m=m, n=n, K=K, shared=shared, redundant=redundant)
        distinct = 1 if shared else C
        # pooled dof, less what heavy tails cost (gls.kurtosis_dof; said in the notes)
        heavy = any("heavy-tailed" in x for x in cd.notes)
        for key, nominal in (("nu_D", distinct * (K - 1)), ("nu_w", C * (n - 1) if n > 1 else None)):
            if nominal is None:
                assert cd.parts[key] == G.STATED_SD_DOF
            else:
                assert cd.parts[key] <= nominal and (heavy or cd.parts[key] == nominal)
        kept = m - len(cd.parts["dropped"])
        assert cd.parts["full_D"] == (distinct * (K - 1) >= kept + 2)
        if redundant and n > 1:
            assert cd.parts["dropped"] == [0]
        res = D.diagnose_conditions(cd, cands, patterns=pats, bootstrap=100, seed=seed)
        for p in [res["base"]["gof"]["p_value"]] + [e["p_value"] for e in res["effects"]]:
            assert np.isnan(p) or 0 <= p <= 1
        assert isinstance(res["patterns_unexplained"], list)


def test_the_mean_of_both_flanks_adds_no_evidence():
    """angle_deg = mean(left, right) on every row: the set with all three gives the statistics of the pair."""
    for n in (2, 3):  # 2: variances only (the case that counted the evidence 1.5 times); 3: full covariance
        a = _set(np.random.default_rng(7), m=3, n=n, redundant=True, trend=0.3)
        b = _set(np.random.default_rng(7), m=3, n=n, redundant=True, trend=0.3)
        cd3 = a[0]
        assert cd3.parts["dropped"] == [0] and any("left out of the tests" in x for x in cd3.notes)
        # the pair alone: the same rows without the mean column
        cd2 = b[0]
        keep = [1, 2]
        r3 = D.diagnose_conditions(cd3, a[1], patterns=a[2], bootstrap=0)
        pair = G.CondData(
            cd2.d[:, keep], cd2.V[:, keep][:, :, keep], cd2.J[:, keep], cd2.nu, cd2.n, cd2.labels
        )
        pp = cd2.parts
        ix = np.ix_(keep, keep)
        pair.parts = {  # the shared model piles' cross-condition covariance, on the pair
            **pp,
            **{x: pp[x][ix] for x in ("Sw", "SD")},
            **{x: pp[x][:, keep] for x in ("n", "K", "scale")},
            "dropped": [],
        }
        pats2 = {k: v[:, keep] for k, v in b[2].items() if k[1] != "o0"}
        c2 = {k: {**c, "s": c["s"][:, keep]} for k, c in b[1].items()}
        r2 = D.diagnose_conditions(pair, c2, patterns=pats2, bootstrap=0)
        assert r3["base"]["gof"]["F"] == pytest.approx(r2["base"]["gof"]["F"], rel=1e-9)
        assert r3["base"]["gof"]["dof"] == r2["base"]["gof"]["dof"]
        assert len(r3["patterns"]) == len(r2["patterns"]) == 2  # the mean column's pattern is not tested
        assert [p["p_value"] for p in r3["patterns"]] == pytest.approx([p["p_value"] for p in r2["patterns"]])


def test_redundancy_is_found_only_where_it_is_exact():
    rng = np.random.default_rng(1)
    lr = rng.normal(30, 2, (12, 2))
    mean = np.round(lr.mean(1), 2)  # a CSV rounded to 0.01 deg
    assert list(G.redundant_observables(np.column_stack([mean, lr]))) == [0]
    assert list(G.redundant_observables(np.column_stack([lr, mean]))) == [2]
    other = mean + rng.normal(0, 0.3, 12)  # a third, independent reading
    assert G.redundant_observables(np.column_stack([other, lr])) == {}
    part = np.column_stack([mean, lr])
    part[0, 1:] = np.nan  # measured once without its parts: kept
    assert G.redundant_observables(part) == {}


def test_tail_p_is_not_floored_and_matches_the_draws_where_they_reach():
    rng = np.random.default_rng(0)
    draws = stats.f.rvs(2, 20, size=1000, random_state=rng)
    sf = lambda x: stats.f.sf(x, 2, 20)
    p, how = tail_p(draws, 1.0, sf)
    assert how == "bootstrap" and p == pytest.approx(sf(1.0), abs=0.03)
    p, how = tail_p(draws, 15.0, sf)
    assert how == "tail" and p < 1 / 1001 and p == pytest.approx(sf(15.0), rel=0.5)


def test_a_strong_pattern_among_twelve_tests_reaches_holm_below_0_01():
    """Bootstrap p values floored at 1/1001 make Holm over 12 tests >= 0.012: never significant at 0.01."""
    rng = np.random.default_rng(5)
    C, n, m = 8, 3, 2
    cols = {f"c{q}": rng.permutation(np.linspace(0, 1, C)).tolist() for q in range(6)}
    x = np.asarray(cols["c0"])
    mu = np.zeros((C, m))
    mu[:, 0] = 6.0 * (x - x.mean())
    y = np.repeat(mu, n, 0) + rng.normal(0, 1, (C * n, m))
    reps = rng.normal(0, 1, (C, m, 3))
    g = np.repeat(np.arange(C), n)
    rr = lambda a: np.repeat(a, n, 0)
    cd, _ = G.from_rows(y, rr(reps.mean(2)), g, rr(np.ones((C, m, 1))), dem_reps=rr(reps))
    pats = G.pattern_columns(cols, C, m, ["a", "b"])
    assert len(pats) == 12
    res = D.diagnose_conditions(cd, {}, patterns=pats, bootstrap=1000)
    best = min(res["patterns"], key=lambda p: p["p_holm"])
    assert (best["column"], best["observable"]) == ("c0", "a")
    assert best["p_value"] < 1 / 1001 and best["p_holm"] < 0.01
    assert best["adjustment"] == "westfall-young" and best["p_value"] <= best["p_adjusted"] <= best["p_holm"]
    assert holm([best["p_value"]] * 12)[0] == pytest.approx(12 * best["p_value"])


def test_a_significant_pattern_is_reported_when_the_overall_fit_passes():
    """Many conditions dilute a one-column pattern in the overall test; the pattern test still sees it."""
    rng = np.random.default_rng(11)
    C, n = 40, 3
    h = rng.uniform(30, 80, C)
    u = (h - h.mean()) / h.std()
    y = np.repeat(0.6 * u[:, None], n, 0) + rng.normal(0, 1.5, (C * n, 1))
    reps = rng.normal(0, 1.0, (C, 1, 3))
    g = np.repeat(np.arange(C), n)
    rr = lambda a: np.repeat(a, n, 0)
    cd, _ = G.from_rows(y, rr(reps.mean(2)), g, rr(np.ones((C, 1, 1))), dem_reps=rr(reps))
    pats = G.pattern_columns({"humidity_pct": h.tolist()}, C, 1, ["angle_deg"])
    res = D.diagnose_conditions(cd, {}, patterns=pats, bootstrap=1000)
    assert res["base"]["gof"]["p_value"] > 0.01 and res["unexplained"] == []
    assert [p["column"] for p in res["patterns_unexplained"]] == ["humidity_pct"]
    assert res["patterns_unexplained"][0]["p_adjusted"] < 0.01


def test_a_failing_fit_on_stated_sds_says_it_may_be_the_sds():
    """One pile per condition: the scatter is the stated SDs, which nothing checks. A failing fit is then a
    misfit or SDs stated too small, and the result says both; with replicate piles it says misfit only."""
    for n, stated in ((1, True), (3, False)):
        cd, _, pats = _set(np.random.default_rng(3), C=6, n=n, sd=1.0, sd_dem=1.0, K=4, trend=0.6)
        res = D.diagnose_conditions(cd, {}, patterns=pats, bootstrap=200)
        assert cd.cov_source.startswith("stated SDs") == stated
        assert res["base"]["gof"]["p_value"] < 0.01 and len(res["unexplained"]) == 1
        assert ("the stated SDs are too small" in res["unexplained"][0]["what"]) == stated
