"""End to end with real LIGGGHTS on the tiny preset: a hidden effect is found, added and fixed.

Truth: the study plus `sintering` (slope 0.05 /degC, T_ref -10 degC) at three temperatures, four piles
each. Model under test: the study without it (calibrated X0 = 1.3e5 J/m3). Negative control: truth
without any effect (other seeds). About 130 piles of ~10 s on 2 cores; runs are shared via the cache.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import DATA

from calib.cli import main

pytestmark = pytest.mark.liggghts

HIDDEN = "sintering=0.05"
TEMPS = (-18, -10, -2)  # three conditions: a linear effect in temperature needs no more (CI time)
TRUTH_REPLICATES = "4"  # piles per temperature: with 2, the stated pile-to-pile SD had 4 degrees of freedom


def _run(args):
    res = CliRunner().invoke(main, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return res.output


def _json(args):
    out = _run(args + ["--json"]).strip().splitlines()[-1]
    return json.loads(out)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    if shutil.which("liggghts") is None:
        pytest.skip("LIGGGHTS not installed")
    from calib.model.presets import init_study

    root = Path(os.environ.get("SNOWCAL_E2E_DIR") or tmp_path_factory.mktemp("e2e"))
    st = root / "st"
    if not (st / "study.toml").exists():
        init_study(st, "tiny")
        with open(st / "study.toml", "a") as fh:
            fh.write("\n[calibrated]\nX0_J_m3 = 130000.0\n")
    cond = root / "cond.csv"
    cond.write_text("experiment,temperature_c\n" + "".join(f"T{t},{t}\n" for t in TEMPS))
    _run(
        [
            "synth",
            "--study",
            str(st),
            "--effect",
            HIDDEN,
            "--conditions",
            str(cond),
            "--out",
            str(root / "m_hidden.csv"),
            "--noise-deg",
            "0.5",
            "--replicates",
            TRUTH_REPLICATES,
            "--seed",
            "1",
        ]
    )
    _run(
        [
            "synth",
            "--study",
            str(st),
            "--conditions",
            str(cond),
            "--out",
            str(root / "m_null.csv"),
            "--noise-deg",
            "0.5",
            "--replicates",
            TRUTH_REPLICATES,
            "--seed",
            "2",
        ]
    )
    return {"root": root, "study": st, "hidden": root / "m_hidden.csv", "null": root / "m_null.csv"}


def test_compare_shows_structured_misfit(world):
    res = _json(["compare", "--study", str(world["study"]), "--measurements", str(world["hidden"])])
    rows = res["rows"]
    rows = [r for r in rows if r["height_z"] is not None]  # a truth pile that clogged has no height
    assert len(rows) >= 0.75 * len(TEMPS) * int(TRUTH_REPLICATES)  # measured 14 of 16 with 4 temperatures
    z = np.array([r["height_z"] for r in rows])
    t = np.array([r["temperature_c"] for r in rows])
    r = np.corrcoef(t, z)[0, 1]
    print(f"compare: height z vs temperature r = {r:.2f}; summary {res['summary']}")
    assert r > 0.7, "residuals of the model without sintering should rise with temperature"


def test_diagnose_ranks_hidden_effect_first(world):
    res = _json(["diagnose", "--study", str(world["study"]), "--measurements", str(world["hidden"])])
    top = res["effects"][0]
    print("diagnose:", [(e["name"], e["p_holm"], e["delta_bic"], e["rmse_after"]) for e in res["effects"]])
    (world["root"] / "diagnose_hidden.json").write_text(json.dumps(res["effects"], default=str))
    assert top["name"] == "sintering"
    assert top["p_holm"] < 0.01
    assert top["significant"]


def test_diagnose_negative_control(world):
    res = _json(["diagnose", "--study", str(world["study"]), "--measurements", str(world["null"])])
    print("negative control:", [(e["name"], e["p_holm"], e["delta_bic"]) for e in res["effects"]])
    assert not any(e["significant"] for e in res["effects"])


def test_extend_brings_rmse_to_noise_floor(world):
    res = _json(
        [
            "extend",
            "--study",
            str(world["study"]),
            "--add",
            "sintering",
            "--measurements",
            str(world["hidden"]),
            "--free",
            "none",
            "--verify",
            "1",
        ]
    )
    s = res["summary_after"]
    print(
        "extend:",
        {
            k: res[k]
            for k in ("rmse_before", "rmse_after", "loo_rmse_before", "loo_rmse_after", "target_rmse")
        },
        res["fit"],
    )
    ok = {}
    for obs, d in s.items():
        ok[obs] = d["rmse"] <= d["target_rmse"]
        print(
            f"  {obs}: RMSE {res['summary_before'][obs]['rmse']:.3f} -> {d['rmse']:.3f}, "
            f"target 1.5*sqrt(sd^2 + dem^2/K) = {d['target_rmse']:.3f}"
        )
    chi_b = sum(d["chi2"] for d in res["summary_before"].values())
    chi_a = sum(d["chi2"] for d in s.values())
    print(
        f"  chi2 over all observables {chi_b:.1f} -> {chi_a:.1f}; fitted slope "
        f"{res['fit']['sintering.slope_per_C']['value']:.4f} (truth 0.05)"
    )
    # X0 is at its truth, so extend fits the strength alone (--free none; the X0 + slope trade-off of the
    # default is covered by the trust-region tests). Measured (4 temperatures, #11 deck, #16 fit, 96
    # piles): angle 8.80 -> 4.80 deg (target 9.73), height 0.603 -> 0.205 mm (target 0.266), chi2 295 ->
    # 23, slope 0.057 +- 0.008 (truth 0.05). With X0 free as well (208 piles) the height stopped at 1.32 x
    # its target: the fit traded X0 against the slope.
    assert res["converged"], res["reasons"]
    assert chi_a < 0.2 * chi_b
    assert all(ok.values()), ok
    fit = res["fit"]["sintering.slope_per_C"]
    assert abs(fit["value"] - 0.05) <= 3 * fit["sd"], fit
    from calib.model.study import load

    assert "sintering" in load(res["study"]).effects


# ---- the second hidden effect, recorded: re-simulate and get the same numbers ------------------------

HIDDEN_DIR = DATA / "hidden"


@pytest.mark.parametrize("name", ["polydisperse", "sintering", "polydisperse_p5.5"])
def test_recorded_hidden_runs_reproduce(tmp_path, name):
    if shutil.which("liggghts") is None:
        pytest.skip("LIGGGHTS not installed")
    from calib.sim.deck import render
    from calib.sim.runner import TEMPLATE, liggghts_build, run_pile
    from calib.sim.spec import RunSpec, deck_context

    folder = HIDDEN_DIR / name
    spec = RunSpec.from_dict(json.loads((folder / "spec.json").read_text()))
    rec = json.loads((folder / "result.json").read_text())
    strip = lambda t: [ln for ln in t.splitlines() if not ln.startswith("# Study:")]
    assert strip(render(TEMPLATE, deck_context(spec, "x"))) == strip((folder / "in.deck").read_text()), (
        "the deck no longer renders as recorded (template or effect changed): re-record tests/data/hidden"
    )
    if liggghts_build() != rec["build"]:
        pytest.skip(f"recorded with {rec['build']}, this is {liggghts_build()}")
    r = run_pile(spec, tmp_path / "runs")
    assert r.status == rec["status"] and r.seed == rec["seed"] and r.np == rec["np"]
    assert r.steps == rec["steps"]
    for k, v in rec["observables"].items():
        assert r.observables[k] == pytest.approx(v, rel=1e-9, abs=1e-9), k


def test_calibrate_against_measurements_writes_back(world, tmp_path):
    """`snowcal calibrate --measurements` fits X0 to the whole null set and writes [calibrated]."""
    from calib.cli import main
    from calib.model.study import load

    st = tmp_path / "st"
    shutil.copytree(world["study"], st, ignore=shutil.ignore_patterns("runs", "results", "extended-*"))
    (st / "runs").symlink_to(world["study"] / "runs")  # share the piles already run
    res = CliRunner().invoke(
        main,
        [
            "calibrate",
            "--study",
            str(st),
            "--measurements",
            str(world["null"]),
            "--free",
            "X0",
            "--replicates",
            "1",
        ],
        catch_exceptions=False,
    )
    assert res.exit_code == 0, res.output
    assert "X0 = " in res.output and "wrote [calibrated]" in res.output
    after = load(st / "study.toml")
    assert set(after.calibrated) == {"X0"}
    # the null set was made at X0 = 1.3e5; the fit searches 1.3e5 +- 20 % of the X0 range
    assert (
        abs(after.calibrated["X0"] - 1.3e5)
        <= 0.2 * (after.parameters["X0"].high - after.parameters["X0"].low) + 1
    )


# ---- the second hidden effect, recorded: polydisperse grains at three platform sizes ---------------
# Truth: the study + `polydisperse` spread 0.25, platforms 5.5 / 7 / 9 mm, two piles each; observed:
# photographed angle, height, mass kept, discharge time. Every DEM run the commands need is recorded
# in tests/data/hidden_polydisperse (result.json + spec.json; python tests/data/record_poly_world.py), so
# these tests run the statistics on real piles without LIGGGHTS; a missing run fails loudly.
# Re-recorded on the fixed deck (#11, 2026-12-17): the effect is now weak at these conditions (one 9 mm
# truth pile clogged, so 5 photographed piles). The old world's strong discharge signature (mean |z| 8.6)
# came from runs whose outlet opened at 0.131 s while the runner assumed 0.2 s. These tests pin what
# every command must say on a world whose effect is below its power: no false detection, the misfit it
# does see (mass at 9 mm), the null reported as such, and plan saying these conditions cannot tell it.


def _poly(world, *args):
    return _json([args[0], "--study", str(world / "st"), *args[1:]])


def test_recorded_polydisperse_compare_shows_mass_not_discharge(poly_world, recorded_only):
    res = _poly(poly_world, "compare", "--measurements", str(poly_world / "m_poly.csv"))
    s = res["summary"]
    print("compare:", {k: (round(v["rmse"], 5), round(v["mean_abs_z"], 2)) for k, v in s.items()})
    assert s["mass_g"]["mean_abs_z"] > 2  # measured 2.67: the 9 mm pile keeps less mass (z -9.6)
    assert s["discharge_s"]["mean_abs_z"] < 1.5  # measured 0.62 (8.6 with the release-time artefact)
    assert res["n_new_runs"] == 0


def test_recorded_polydisperse_diagnose_claims_nothing(poly_world, recorded_only):
    res = _poly(poly_world, "diagnose", "--measurements", str(poly_world / "m_poly.csv"))
    print(
        "diagnose:", [(e["name"], e["p_holm"], e["delta_bic"], e.get("p_given_best")) for e in res["effects"]]
    )
    assert res["best"] is None
    assert not any(e["significant"] for e in res["effects"])
    assert {e["name"]: e["p_holm"] for e in res["effects"]}["polydisperse"] > 0.1  # measured 0.53
    # failed probe runs are reported with their reason, not dropped
    reasons = {s["name"]: s["reason"] for s in res["skipped"]}
    assert "timeout" in reasons["clumps"] and "crashed" in reasons["thornton_ning"]
    assert res["n_new_runs"] == 0


def test_recorded_polydisperse_extend_reports_the_null(poly_world, recorded_only):
    res = _poly(
        poly_world, "extend", "--add", "polydisperse", "--measurements", str(poly_world / "m_poly.csv")
    )
    fit = res["fit"]["polydisperse.spread"]
    for obs, d in res["summary_after"].items():
        print(
            f"  {obs}: RMSE {res['summary_before'][obs]['rmse']:.4g} -> {d['rmse']:.4g}, "
            f"target {d['target_rmse']:.4g}"
        )
    print("extend: spread", fit, res["limit_notes"])
    # measured (seeds per surrogate point, invert_gls in unit-box coordinates): spread 0.075 +- 0.069,
    # 90 % interval 0 .. 0.20 (cut at the limit; uncut -0.051) holds the null (the truth 0.25 lies
    # outside it); X0 refit 1.30e5 -> 1.26e5; verification p 0.15. In raw units: spread 0.087 +- 0.068,
    # X0 1.25e5, p 0.20. With the seeds shared across points: spread 0 at its null bound (SD 0.11),
    # X0 1.48e5, verification p 0.55.
    # Either way the null must be said, at the bound or inside the interval.
    assert res["converged"], res["reasons"]
    assert fit["interval"][0] <= 0.0 <= fit["interval"][1] or (fit["at_bound"] and fit["value"] == 0.0)
    said = ("no evidence of polydisperse", "cannot tell polydisperse from none")
    assert any(p in n for n in res["limit_notes"] for p in said), res["limit_notes"]
    assert res["verification"]["p"] > 0.05


def test_recorded_polydisperse_plan_says_these_conditions_cannot_tell(poly_world, recorded_only):
    res = _poly(poly_world, "plan", "--conditions", str(poly_world / "cond.csv"))
    c = {x["name"]: x for x in res["candidates"]}["polydisperse"]
    print("plan:", c["cos_base_span_by_observable"], c["best_observable"], c["best_change_sd"])
    assert abs(c["best_change_sd"]) < 3  # measured 1.97 SD beyond a refit (angle)
    # nearly collinear with X0 in the angle: a refit of X0 absorbs it
    assert c["cos_base_span_by_observable"]["angle_deg"] < 0.1
