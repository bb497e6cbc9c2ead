"""`snowcal verify`: the contact law snowcal writes, run in real LIGGGHTS, against analytic results.

The LIGGGHTS tests run the whole suite once (about 20 s on one core: 2-atom decks) and check every
case against its tolerance, and that the measurements can tell the alternatives apart (EDEM's lever,
another k <-> gamma rule, the set restitution with limitForce on). The theory functions are checked
against independent textbook forms without LIGGGHTS.
"""

from __future__ import annotations

import json
import math

import pytest
from click.testing import CliRunner
from helpers import set_key

from calib.model import physics, presets
from calib.model.study import parse
from calib.sim import verify as V
from calib.sim.deck import render
from calib.sim.spec import deck_context, make_spec


@pytest.fixture(scope="module")
def mat():
    return V.material_from_study(parse(presets.study_text("tiny", name="tiny")))


# --- theory, no LIGGGHTS -------------------------------------------------------------------------


def test_hertz_contact_time_matches_textbook_constant():
    """Johnson's t = 2.868 (m*^2 / (R* E*^2 v))^(1/5) (rounded constant: 0.1 %)."""
    m, R, E, v = 5.4e-6, 8.25e-4, 1.43e7, 0.5
    assert physics.hertz_contact_time(m, R, E, v) == pytest.approx(
        2.868 * (m**2 / (R * E**2 * v)) ** 0.2, rel=1e-3
    )


@pytest.mark.parametrize("e", [0.25, 0.5, 0.9])
def test_tsuji_damping_gives_the_set_restitution_without_limit_force(e):
    """With LIGGGHTS' beta(e) and damping ~ delta^(1/4) the restitution is exactly e, at any speed."""
    for v in (0.1, 2.0):
        e_real, _ = physics.liggghts_hertz_impact(e, 5.4e-6, 8.25e-4, 1.43e7, v, limit_force=False)
        assert e_real == pytest.approx(e, rel=1e-5)


def test_limit_force_raises_restitution_independently_of_scale():
    a, _ = physics.liggghts_hertz_impact(0.25, 5.4e-6, 8.25e-4, 1.43e7, 0.5, limit_force=True)
    b, _ = physics.liggghts_hertz_impact(0.25, 1e-3, 1e-2, 1e8, 3.0, limit_force=True)
    assert a == pytest.approx(b, rel=1e-4)
    assert a == pytest.approx(0.3608, abs=5e-4)


def test_exact_sjkr_peak_close_to_the_rule():
    """docs/physics.md: the rule (A = 2 pi R* delta) agrees with the lens area within 1 %."""
    for wall in (False, True):
        R, k, E = 1.65e-3, 1e5, 1.43e7
        R_s = R if wall else R / 2
        rule = physics.jkr_pulloff_force(2 * physics.surface_energy_from_sjkr_k(k, R_s, E), R_s)
        assert V.sjkr_exact_peak(k, R, E, wall) == pytest.approx(rule, rel=0.01)


def test_verify_decks_use_the_funnel_contact_law(mat, tmp_path):
    """The pair_style line of a verification deck is the funnel deck's, character for character."""
    st = parse(presets.study_text("tiny", name="tiny"))
    funnel = render("funnel.in.j2", deck_context(make_spec(st), "k" * 20))
    ctx = V.case_context(
        mat,
        "t",
        [{"pos": [0.0, 0.0, 0.0], "vel": [0.0, 0.0, 0.0]}],
        restitution=[0.5] * 4,
        friction=[0.0] * 4,
        rolling=[0.0] * 4,
        cohesion=[0.0] * 4,
        dt=mat.dt,
        wall=True,
        box=[-1.0, 1.0] * 3,
        steps=1,
    )
    deck = render("verify_impact.in.j2", {"template": "verify_impact.in.j2", **ctx})
    pick = lambda text, key: [ln for ln in text.splitlines() if ln.startswith(key)]
    assert pick(deck, "pair_style") == pick(funnel, "pair_style")
    wall_args = pick(funnel, "fix             walls")[0].split("wall/gran ")[1].split(" mesh ")[0]
    assert f"wall/gran {wall_args} primitive type 2 zplane 0.0 limitForce on" in deck


def test_cli_exit_code_and_json_follow_the_verdict(monkeypatch):
    """Exit 1 when a case is outside its tolerance; the verdict logic only (LIGGGHTS runs below)."""
    from calib.cli import main

    def fake_suite(mat, folder, only=None, progress=None):
        return [
            V.judge("x", "q", "-", 1.1, 1.0, 0.02, "rel"),
            V.judge("y", "q", "-", 1.0, 1.0, 0.02, "rel"),
        ]

    monkeypatch.setattr(V, "run_suite", fake_suite)
    monkeypatch.setattr("calib.sim.runner.liggghts_binary", lambda: "liggghts")
    res = CliRunner().invoke(main, ["verify", "--json"])
    assert res.exit_code == 1
    rows = [json.loads(ln) for ln in res.stdout.splitlines()]
    assert [r["status"] for r in rows] == ["fail", "ok"]
    res = CliRunner().invoke(main, ["verify", "--case", "nonsense"])
    assert res.exit_code == 2 and "--case nonsense" in res.output


def test_refuses_a_study_whose_effect_changes_the_law():
    from calib.errors import UserError
    from calib.model.effects import params_with

    st = parse(presets.study_text("tiny", name="tiny"))
    st.effects["thornton_ning"] = params_with("thornton_ning")
    with pytest.raises(UserError, match="thornton_ning"):
        V.material_from_study(st)


def test_realised_study_gives_the_cases_the_deck_inputs():
    """A "realised" study: the cases give LIGGGHTS what its funnel deck would (the inverse of the law)."""
    text = presets.study_text("tiny", name="tiny") + '\n[contact]\nrestitution = "realised"\n'
    for sec in ("parameters.X1", "parameters.X4"):
        text = set_key(text, "low", "0.22", section=sec)
    m = V.material_from_study(parse(text))
    want = tuple(physics.liggghts_restitution_input(m.values[k]) for k in ("X1", "X4"))
    assert m.deck_e == pytest.approx(want, rel=1e-12)
    assert "impact_grain_realised" in V.case_names() and "impact_wall_realised" in V.case_names()


# --- the suite in real LIGGGHTS ------------------------------------------------------------------


@pytest.fixture(scope="module")
def suite(mat, tmp_path_factory):
    return V.run_suite(mat, tmp_path_factory.mktemp("verify"))


def _row(results, case, quantity):
    return next(r for r in results if r.case == case and r.quantity == quantity)


@pytest.mark.liggghts
@pytest.mark.verify
def test_every_case_within_tolerance(suite):
    assert suite and all(r.status != "error" for r in suite), [r.note for r in suite if r.status == "error"]
    bad = [(r.case, r.quantity, r.measured, r.reference) for r in suite if r.status == "fail"]
    assert not bad
    assert V.passed(suite)
    assert {r.case for r in suite} == set(V.case_names())


@pytest.mark.liggghts
@pytest.mark.verify
def test_rolling_lever_is_r_star_not_edem(suite):
    """Grain-grain: LIGGGHTS' lever is R/2; EDEM's R would be 100 % off. Against a wall both are R."""
    gg = _row(suite, "roll_grain", "rolling lever / R")
    assert gg.measured == pytest.approx(0.5, rel=0.02)
    assert abs(gg.measured - 1.0) > 0.4
    assert _row(suite, "roll_wall", "rolling lever / R").measured == pytest.approx(1.0, rel=0.02)


@pytest.mark.liggghts
@pytest.mark.verify
def test_restitution_with_limit_force_is_not_the_set_one(suite, mat):
    """A finding: with limitForce on (the funnel deck) the realised e is 0.36 for a set 0.25; off, it is
    0.25."""
    on = _row(suite, "impact_grain", "restitution").measured
    off = _row(suite, "impact_grain_nolimit", "restitution").measured
    assert off == pytest.approx(mat.values["X1"], rel=0.02)
    assert on > 1.3 * mat.values["X1"]


@pytest.mark.liggghts
@pytest.mark.verify
def test_realised_mapping_gives_the_set_restitution(suite, mat):
    """[contact] restitution = "realised" (#11): LIGGGHTS given the inverse of the limitForce law shows the
    study's X1 / X4 within 2 %, and the plain input would be > 30 % off."""
    for case, x in (("impact_grain_realised", "X1"), ("impact_wall_realised", "X4")):
        r = _row(suite, case, "restitution")
        assert r.status == "ok"
        assert r.reference == mat.values[x]
        assert r.measured == pytest.approx(mat.values[x], rel=0.02)
    assert _row(suite, "impact_grain", "restitution").measured > 1.3 * mat.values["X1"]


@pytest.mark.liggghts
@pytest.mark.verify
def test_pulloff_tells_the_rules_apart(suite, mat):
    """The measured pull-off matches rule 'pulloff' and misses rule 'a0' (its gamma is 2.4x off in k)."""
    r = _row(suite, "pulloff_grain", "pull-off force")
    _, R_s, E_s = mat.pair("snow-snow")
    k = mat.values["X0"]
    f_a0 = physics.jkr_pulloff_force(2 * physics.surface_energy_from_sjkr_k(k, R_s, E_s, rule="a0"), R_s)
    assert r.measured == pytest.approx(r.reference, rel=0.02)
    assert abs(r.measured / f_a0 - 1.0) > 0.5


@pytest.mark.liggghts
@pytest.mark.verify
def test_slide_onset_and_stick(suite, mat):
    onset = _row(suite, "slide", "onset angle")
    assert onset.measured == pytest.approx(math.degrees(math.atan(mat.values["X5"])), abs=0.5)
    assert _row(suite, "slide", "creep at atan(mu) - 0.25 deg").measured < 0.1


@pytest.mark.liggghts
@pytest.mark.verify
def test_cli_runs_one_case(tmp_path):
    from calib.cli import main

    png = tmp_path / "v.png"
    res = CliRunner().invoke(main, ["verify", "--case", "roll_grain", "--plot", str(png), "--json"])
    assert res.exit_code == 0, res.output
    row = json.loads(res.stdout.splitlines()[0])
    assert row["case"] == "roll_grain" and row["status"] == "ok"
    assert png.stat().st_size > 10_000


@pytest.mark.liggghts
def test_a_failed_deck_is_an_error_result_with_liggghts_first_error(monkeypatch, tmp_path, mat):
    """A deck LIGGGHTS refuses, started by the piles' launcher: the case is an 'error' result whose note
    is LIGGGHTS' own first ERROR line (read as a pile's), never dropped."""
    monkeypatch.setattr(V, "render", lambda template, ctx: "no_such_command 1 2\n")
    (res,) = V.run_suite(mat, tmp_path, ["energy"])
    assert res.case == "energy" and res.status == "error"
    assert res.note.startswith("energy: ERROR: Unknown command: no_such_command 1 2"), res.note
    assert not V.passed([res])
