"""The condition-level diagnosis on recorded real piles (tests/data/hidden_polydisperse; no LIGGGHTS run).

The world: polydisperse grains (spread 0.25) the model lacks; 3 platforms x 2 photographed piles; every
run the diagnosis needs is recorded, and a missing one fails the test instead of running LIGGGHTS.
"""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

pytestmark = pytest.mark.liggghts  # needs the recorded build (runs no pile); with the other recorded tests


def test_goodness_of_fit_fails_before_and_passes_after_the_hidden_effect(poly_world, recorded_only):
    from calib.cli import main

    r = CliRunner().invoke(
        main,
        [
            "diagnose",
            "--study",
            str(poly_world / "st"),
            "--measurements",
            str(poly_world / "m_poly.csv"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    res = json.loads(r.output.strip().splitlines()[-1])
    print(
        "gof base",
        res["base"]["gof"]["F"],
        res["base"]["gof"]["p_value"],
        "after",
        res["gof_after"]["p_value"],
        [(e["name"], e["p_holm"], e["verdict"]) for e in res["effects"]],
        res["cannot_decide"],
        res["notes"],
    )
    assert res["best"] == "polydisperse"
    assert res["base"]["gof"]["p_value"] < 0.01  # measured F 17.9 on 7 dof, bootstrap p 0.003
    assert res["gof_after"]["p_value"] >= 0.01  # measured 0.14: the misfit is explained
    top = res["effects"][0]
    assert top["verdict"] == "explains the misfit" and not res["unexplained"]
    # the interval (test inversion with the signature's probe noise, #13) holds its own estimate
    assert top["strength_ci90"][0] < top.get("strength_eiv", top["strength_gls"]) < top["strength_ci90"][1]
    # sintering reads temperature, which does not vary here: said, not tested
    assert any(c.startswith("sintering:") for c in res["cannot_decide"])
    assert res["n_new_runs"] == 0


def test_text_output_names_the_fit_and_what_cannot_be_decided(poly_world, recorded_only):
    from calib.cli import main

    r = CliRunner().invoke(
        main,
        ["diagnose", "--study", str(poly_world / "st"), "--measurements", str(poly_world / "m_poly.csv")],
    )
    assert r.exit_code == 0, r.output
    assert "fit of the base (condition means vs replicate scatter" in r.output
    assert "with polydisperse: p" in r.output
    assert "cannot decide: sintering" in r.output
    assert "note: measured replicate piles give" in r.output
