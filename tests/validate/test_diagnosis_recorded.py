"""The condition-level diagnosis on recorded real piles (tests/data/hidden_polydisperse; no LIGGGHTS run).

The world: polydisperse grains (spread 0.25) the model lacks; 3 platforms x 2 piles (one clogged); every
run the diagnosis needs is recorded, and a missing one fails the test instead of running LIGGGHTS.
"""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

pytestmark = pytest.mark.liggghts  # needs the recorded build (runs no pile); with the other recorded tests


def test_goodness_of_fit_on_a_world_whose_effect_is_below_its_power(poly_world, recorded_only):
    """Re-recorded on the fixed deck (#11): polydisperse 0.25 is weak at these 5 piles (one clogged).

    The diagnosis must not claim it: the base fit is borderline (measured F 7.7 on 10 dof, bootstrap
    p 0.046), no candidate passes Holm, and nothing is called unexplained at alpha 0.01.
    """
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
        [(e["name"], e["p_holm"], e["verdict"]) for e in res["effects"]],
        res["cannot_decide"],
        res["notes"],
    )
    assert 0.01 < res["base"]["gof"]["p_value"] < 0.2
    assert res["best"] is None and not res["unexplained"]
    assert all(e["verdict"] == "not significant" for e in res["effects"])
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
    assert "not evaluated: thornton_ning: probe runs failed" in r.output
    assert "cannot decide: sintering" in r.output
    assert "note: measured replicate piles give" in r.output
