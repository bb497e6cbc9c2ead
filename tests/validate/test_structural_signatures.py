"""Structural signatures (calib.validate.structural), adaptive probes and "what would decide".

The response derivative is checked on two independent constructions with a known derivative: an
analytic quadratic written here, and the `cliff` world of calib.datasets.worlds. The whole diagnosis runs
on the stand-in pile evaluator of calib.datasets.standin_piles (no LIGGGHTS).
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from calib.datasets import standin_piles as SP
from calib.datasets import worlds as WD
from calib.measure import measurements as M
from calib.model.presets import init_study
from calib.model.study import load, runs_dir
from calib.sim.conditions import spec_for
from calib.stats import gls as G
from calib.validate import diagnose as D
from calib.validate import signatures as S
from calib.validate import structural as ST


def _coverage(est, se, dof, truth, level=0.9):
    t = stats.t.ppf(0.5 + level / 2, dof)
    return float(np.mean(np.abs(np.asarray(est) - truth) <= t * np.asarray(se)))


def test_local_gradient_on_an_analytic_response():
    """y = 30 + 40 u + 12 u^2 + 5 v + N(0, 2), u, v coded: the slope at u0 is known; 90 % intervals
    cover it at their level (300 sets; MC SE 0.017), and the estimate is unbiased within 3 MC SE."""
    rng = np.random.default_rng(1)
    lo, hi = 6.0e4, 2.6e5
    span = hi - lo
    x0 = 1.3e5
    truth = (40.0 + 2 * 12.0 * 0.0) / span  # at u = 0
    est, se, dof = [], [], []
    for _ in range(300):
        X0 = x0 + span * rng.uniform(-0.3, 0.3, 24)
        X2 = 0.5 + rng.uniform(-0.1, 0.1, 24)
        u, v = (X0 - x0) / span, (X2 - 0.5) / 1.0
        y = 30 + 40 * u + 12 * u**2 + 5 * v + rng.normal(0, 2.0, 24)
        g = ST.local_gradient(np.column_stack([X0, X2]), y[:, None], [x0, 0.5], [span, 1.0], 0)
        est.append(g["grad"][0])
        se.append(np.sqrt(g["cov"][0, 0]))
        dof.append(g["dof"])
    est, se = np.array(est), np.array(se)
    assert abs(est.mean() - truth) < 3 * est.std() / np.sqrt(len(est))
    cov = _coverage(est, se, np.array(dof), truth)
    assert 0.85 <= cov <= 0.95, cov


def test_chain_rule_signature_on_the_cliff_world():
    """The cliff world's angle depends on k = x0 exp(slope (T + 10)): its sintering signature at slope 0
    is d angle/d x0 x x0 (T + 10). From piles at varied x0 (one base spec: the temperatures share it) the
    chain-rule signature matches the exact derivative within its SE at every temperature, its shape over
    the temperatures is exactly (T + 10), and its 90 % intervals cover (200 sets)."""
    w = WD.cliff()
    rng = np.random.default_rng(2)
    x0 = 1.3e5
    T = w.conditions[:, 0]
    eps = 1e-6
    exact = (
        w.mean(np.array([x0, eps]), w.conditions)[:, 0] - w.mean(np.array([x0, -eps]), w.conditions)[:, 0]
    ) / (2 * eps)
    hits, n = 0, 200
    for _ in range(n):
        X = x0 * np.exp(rng.uniform(-0.25, 0.25, 30))
        # one base spec: every condition's base pile is the same pile (slope 0), so use the first's angle
        Y = np.array([w.pile_noise(rng, w.mean(np.array([x, 0.0]), w.conditions))[0, 0] for x in X])
        g = ST.local_gradient(X[:, None], Y[:, None], [x0], [2.0e5], 0)
        s, se = ST.chain_signature({0: g}, [0] * len(T), x0 * (T + 10.0))
        ratio = s[:, 0] / (T + 10.0)
        assert np.allclose(ratio, ratio[0])  # the shape is exact: one shared derivative
        t = stats.t.ppf(0.95, g["dof"])
        hits += bool(abs(s[0, 0] - exact[0]) <= t * se[0, 0])
    assert 0.84 <= hits / n <= 0.96, hits / n


# ---- the whole diagnosis on stand-in piles --------------------------------------------------------


def _world(
    root: Path, world, temps=(-14.0, -20.0, -8.0, -3.0), slope=0.04, n=3, seed=0, cal=True, drops=None
):
    """A tiny study, measured rows of a hidden sintering world and (cal) the calibration's piles."""
    shutil.rmtree(root, ignore_errors=True)
    init_study(root, "tiny")
    st = load(root)
    rng = np.random.default_rng(seed)
    lines = ["experiment,temperature_c,drop_height_mm,angle_deg,sd_deg"]
    for i, T in enumerate(temps):
        cond = {"drop_height_mm": drops[i]} if drops else {}
        mu = SP.mean_angle(world, spec_for(st, cond, {"X0": 1.3e5 * np.exp(slope * (T + 10))}, {}))
        for r in range(n):
            lines.append(
                f"T{T}-r{r},{T},{drops[i] if drops else ''},{mu + world.sd_deg * rng.standard_normal():.4f},"
                f"{world.sd_deg}"
            )
    (root / "m.csv").write_text("\n".join(lines) + "\n")
    meas = M.load(root / "m.csv", st, measure_images=False)
    run = SP.evaluator(world, runs_dir(st), salt=seed)
    x_cal = 1.3e5 * np.exp(slope * (np.mean(temps) + 10))
    if cal:
        pred = S.Predictor(st, meas, runner=run)
        for u in np.linspace(-0.3, 0.3, 8):
            pred.request({"X0": x_cal * np.exp(u)}, {}, (10, 11))
        pred.run()
    return st.with_values(calibrated={**st.calibrated, "X0": x_cal}), meas, run


def test_sintering_signature_is_structural_costs_no_probe_piles_and_is_monotone(tmp_path):
    """Four temperatures that share one base spec: sintering's signature comes from the cached piles,
    costs 0 probe piles, is proportional to (T - T_ref) and so monotone in T; the optional probe check
    is reported beside it."""
    st, meas, run = _world(tmp_path / "st", SP.WORLDS["sigmoid"])
    res = D.run_diagnosis(st, meas, runner=run, bootstrap=0, check_structural=True)
    e = {x["name"]: x for x in res["effects"]}["sintering"]
    assert e["signature_source"] == "structural" and e["piles"]["probe"] == 0 and e["piles"]["design"] == 0
    assert res["piles_by_candidate"]["sintering"]["probe"] == 0
    T = np.array([r.conditions["temperature_c"] for r in meas.rows])
    sig = np.array(e["signature"]["angle_deg"])
    ratio = sig / (T + 10.0)
    assert np.allclose(ratio, ratio[0]) and ratio[0] > 0
    order = np.argsort(T)
    assert np.all(np.diff(sig[order]) >= 0)
    chk = e["structural"]["probe_check"]
    assert chk["probe_piles"] > 0 and np.isfinite(chk["cosine"])
    assert any(n.startswith("probe piles per candidate: sintering 0 (structural") for n in res["notes"])
    assert e["structural"]["response"]["X0"][0]["piles"] >= 16


def test_without_cached_piles_a_small_design_is_run(tmp_path):
    st, meas, run = _world(tmp_path / "st", SP.WORLDS["sigmoid"], cal=False)
    res = D.run_diagnosis(st, meas, runner=run, bootstrap=0)
    e = {x["name"]: x for x in res["effects"]}["sintering"]
    assert e["piles"]["probe"] == 0 and e["piles"]["design"] > 0
    assert np.all(np.isfinite(e["signature"]["angle_deg"]))


def test_adaptive_probes_stop_by_the_se_rule_or_the_budget_and_say_which(tmp_path):
    """Polydisperse with a large effect and little scatter meets the SE rule at the first pairs; with no
    effect it spends the budget. The paired piles' correlation (seed-fixed share 0.5) is reported."""
    drops = [20.0, 30.0, 40.0, 50.0]
    strong = dataclasses.replace(SP.WORLDS["sigmoid"], spread_deg=60.0, sd_deg=1.0)
    st, meas, run = _world(tmp_path / "a", strong, drops=drops, cal=False)
    res = D.run_diagnosis(st, meas, runner=run, bootstrap=0, probe_budget=6, candidates=["polydisperse"])
    e = res["effects"][0]
    assert e["probe_stop"] == "se" and e["piles"]["probe_replicates"] == 2 and e["probe_relative_se"] <= 0.25
    none = dataclasses.replace(SP.WORLDS["sigmoid"], spread_deg=0.0)
    st, meas, run = _world(tmp_path / "b", none, drops=drops, cal=False)
    res = D.run_diagnosis(st, meas, runner=run, bootstrap=0, probe_budget=6, candidates=["polydisperse"])
    e = res["effects"][0]
    assert e["probe_stop"] == "budget" and e["piles"]["probe_replicates"] == 6
    assert e["piles"]["probe"] == 6 * len(drops)
    assert 0.2 < e["pair_correlation"] < 0.8


ISSUE_SHAPE = np.array([-77.5, 18.6, 50.0, 30.8]) / 50.0  # a noisy probe signature at T -20, -14, -8, -3


def _trend_data(rng, a, n, shape=None, sd=2.0):
    """Condition means of n measured piles at 4 temperatures: d = a x shape + noise (shape: linear in T
    by default); the candidate's signature is the noisy ISSUE_SHAPE, so it only partly fits a trend."""
    T = np.array([-20.0, -14.0, -8.0, -3.0])
    mean = a * ((T + 10.0) / 10.0 if shape is None else shape)
    y = np.repeat(mean, n)[:, None] + rng.normal(0, sd, (4 * n, 1))
    groups = np.repeat(np.arange(4), n)
    cd, _ = G.from_rows(y, np.zeros_like(y), groups, np.ones((4 * n, 1, 1)), sd_dem=[0.0])
    cd.labels = [f"T={t:g}" for t in T]
    pats = G.pattern_columns({"temperature_c": T.tolist()}, 4, 1, ["angle_deg"])
    cand = {
        "sintering": {"s": ISSUE_SHAPE[:, None], "nested": True, "bounded": True, "reads": ("temperature_c",)}
    }
    return cd, cand, pats


def test_would_decide_names_the_reader_and_the_piles_for_80_percent_power():
    """A significant angle-vs-temperature pattern whose reader is not significant: the result says so in
    one sentence with the measured piles per condition; with that many more piles at the estimated
    strength the candidate is confirmed in at least about 80 % of fresh sets (200; MC SE 0.03; measured
    0.96: the plan used the misfitting data's dispersion, fresh sets from the candidate have none)."""
    rng = np.random.default_rng(5)
    found = None
    for _ in range(200):
        cd, cand, pats = _trend_data(rng, 4.0, 3)
        res = D.diagnose_conditions(cd, cand, patterns=pats, bootstrap=0)
        if res["would_decide"]:
            found = res
            break
    assert found is not None
    x = found["would_decide"][0]
    assert x["effect"] == "sintering" and x["measured_piles_per_condition"] >= 1
    assert "no catalogued effect explains it" not in " ".join(u["what"] for u in found["unexplained"])
    assert any(x["sentence"] == c for c in found["cannot_decide"]) and "80%" in x["sentence"]
    n_more = 3 + x["measured_piles_per_condition"]
    hits = 0
    for _ in range(200):
        cd, cand, pats = _trend_data(rng, x["estimate"], n_more, shape=ISSUE_SHAPE)
        hits += D.diagnose_conditions(cd, cand, patterns=pats, bootstrap=0)["effects"][0]["significant"]
    # never optimistic; above 80 % here because the data it was planned on also misfit (dispersion > 1)
    assert 0.72 <= hits / 200 <= 0.99, hits / 200


@pytest.mark.parametrize("kind", ["sigmoid", "log"])
def test_the_stand_in_piles_scatter_as_stated(kind, tmp_path):
    """The stand-in evaluator's piles: SD as stated, the seed-fixed share as stated (paired piles)."""
    st = load(init_study(tmp_path / "st", "tiny").parent)
    w = SP.WORLDS[kind]
    sa, sb = spec_for(st, {}, {"X0": 1.3e5}, {}), spec_for(st, {}, {"X0": 1.31e5}, {})
    a = [SP.pile_angle(w, dataclasses.replace(sa, seed=r)) for r in range(300)]
    b = [SP.pile_angle(w, dataclasses.replace(sb, seed=r)) for r in range(300)]
    assert abs(np.std(a) / w.sd_deg - 1) < 0.15
    assert abs(np.corrcoef(a, b)[0, 1] - w.rho) < 0.15


def test_the_slope_uses_the_spread_piles_not_only_the_clustered_ones():
    """A calibration's piles cluster near its optimum (refined rounds) with a few spread wider: the
    slope comes from the window with the smallest SE (all the piles here), its 90 % intervals cover
    (200 sets; MC SE 0.02), and its SE is well below that of the clustered piles alone."""
    rng = np.random.default_rng(5)
    span, x0 = 2.0e5, 1.0e5
    truth = 20.0 / span
    est, se, dof, narrow = [], [], [], []
    for _ in range(200):
        u = np.concatenate([rng.uniform(-0.05, 0.05, 40), rng.uniform(-0.33, 0.33, 60)])
        y = 30 + 20 * u - 8 * u**2 + rng.normal(0, 3.0, len(u))
        g = ST.local_gradient((x0 + span * u)[:, None], y[:, None], [x0], [span], 0)
        est.append(g["grad"][0])
        se.append(np.sqrt(g["cov"][0, 0]))
        dof.append(g["dof"])
        assert g["n"] == 100
        c = np.abs(u) <= 0.05
        gc = ST.local_gradient((x0 + span * u[c])[:, None], y[c][:, None], [x0], [span], 0)
        narrow.append(np.sqrt(gc["cov"][0, 0]))
    assert 0.85 <= _coverage(est, se, np.array(dof), truth) <= 0.95
    assert np.median(se) < 0.4 * np.median(narrow)


def test_a_slope_is_resolved_only_when_its_se_is_small_against_it():
    """resolved(): finite and SE <= RESOLVED_REL_SE of the size for some observable; a noisy slope of
    the wrong sign (the live case: -1.6e-5 +- 7.3e-5) is not, and then diagnose adds design piles."""
    g = {"grad": np.array([-1.6e-5]), "cov": np.array([[7.3e-5**2]])}
    assert not ST.resolved(g)
    assert ST.resolved({"grad": np.array([9.2e-5]), "cov": np.array([[8.2e-6**2]])})
    two = {"grad": np.array([1e-4, 1.0]), "cov": np.diag([1e-8, 0.01])}  # the second observable pins it
    assert ST.resolved(two)
    assert not ST.resolved({"grad": np.array([np.nan]), "cov": np.array([[np.nan]])})
    # on piles: 14 piles in a narrow box at SD 3 deg do not resolve a 20 deg-per-span slope; 100 wide do
    rng = np.random.default_rng(3)
    span, x0 = 2.0e5, 1.0e5
    for n, half, want in ((14, 0.08, False), (100, 0.33, True)):
        u = rng.uniform(-half, half, n)
        y = 30 + 20 * u + rng.normal(0, 3.0, n)
        assert ST.resolved(ST.local_gradient((x0 + span * u)[:, None], y[:, None], [x0], [span], 0)) is want
