"""Result objects of the route: stage.json round trips, older stage.json files load, summaries render."""

from __future__ import annotations

import json

import pytest
from helpers import DATA

from calib.errors import UserError
from calib.route import AscentResult, OptimumResult, ScreeningResult, result_from_json

# a pb stage.json as the route wrote it before the result objects (no ss / t / warnings keys)
OLD_PB = {
    "stage": "pb",
    "design": "pb",
    "n_design_runs": 12,
    "replicates": 1,
    "factors": ["X0", "X1", "X2"],
    "ranges": {"X0": [9e4, 1.5e5], "X1": [0.1, 0.4], "X2": [0.2, 0.6]},
    "response": "angle_deg",
    "error_source": "dummy columns",
    "error_df": 4,
    "ms_error": 0.2,
    "alpha": 0.05,
    "significant": ["X0"],
    "effects": {"X0": 6.1, "X1": -0.4, "X2": 2.0},
    "contribution_pct": {"X0": 88.0, "X1": 0.4, "X2": 9.5},
    "rank": {"X0": 1, "X1": 3, "X2": 2},
    "p": {"X0": 0.0001, "X1": 0.3, "X2": None},
    "mean_angle_deg": 24.0,
    "min_angle_deg": 18.0,
    "max_angle_deg": 31.0,
    "target_deg": 27.0,
    "notes": [],
    "resolution_note": "PB12 is resolution III",
    "plots": ["pareto.png"],
    "piles": 12,
    "dem_runs": 12,
    "cached_runs": 0,
    "liggghts_s": 100.0,
    "wall_s": 60.0,
    "some_future_key": {"kept": True},
}


def test_old_stage_json_loads_and_round_trips():
    r = result_from_json(json.loads(json.dumps(OLD_PB)))
    assert isinstance(r, ScreeningResult)
    assert r.significant == ["X0"] and r.error_df == 4 and r.ss == {} and r.warnings == []
    assert r.extra == {"some_future_key": {"kept": True}}
    again = r.to_json()
    assert {k: again[k] for k in OLD_PB} == OLD_PB  # nothing lost, nothing changed
    assert ScreeningResult.from_json(again) == r
    assert r["effects"]["X0"] == 6.1 and r["stage"] == "pb" and r.get("missing", 7) == 7  # dict-style access


def test_summary_text_and_html():
    r = ScreeningResult.from_json(OLD_PB)
    text = r.summary().as_text()
    assert text.splitlines()[0] == "screening (pb, 12 runs x 1): 12 piles (12 new DEM runs, 0 cached), 60 s"
    assert "significant at α=0.05: X0" in text and "X0" in text.splitlines()[2]  # ranked first
    assert str(r.summary()) == text
    html = r.summary().as_html()
    assert html.startswith("<div class='summary'>") and "<table>" in html and "<th>contrib%</th>" in html


def test_nan_is_written_as_null_and_wrong_or_incomplete_files_are_refused(tmp_path):
    r = AscentResult(
        factors=["X0", "X2"],
        effects={"X0": 1.0, "X2": 0.5},
        current_angle_deg=float("nan"),
        direction={"X0": 1, "X2": 1},
        steps=4,
        best_step=2,
        best_angle_deg=26.0,
        ccd={"ranges": {"X0": [1.0, 2.0], "X2": [0.3, 0.4]}},
    )
    p = r.save(tmp_path / "stage.json")
    assert json.loads(p.read_text())["current_angle_deg"] is None
    assert "CCD ranges: X0 1–2, X2 0.3–0.4" in r.summary().as_text()
    with pytest.raises(UserError, match="is a 'pb' result"):
        AscentResult.from_json(OLD_PB)
    with pytest.raises(UserError, match="missing design"):
        ScreeningResult.from_json({k: v for k, v in OLD_PB.items() if k != "design"})


OLD = DATA / "stage_json_v0"  # stage.json files the route wrote before result objects


@pytest.mark.parametrize("stage", ["scan", "pb", "ascent", "ccd", "optimize"])
def test_stage_json_written_before_the_result_objects_still_loads(stage):
    old = json.loads((OLD / f"{stage}.json").read_text())
    r = result_from_json(old)
    assert r.STAGE == stage and r.extra == {}  # every old key is a field
    new = r.to_json()
    assert {k: new[k] for k in old} == old  # to the digit, nothing lost
    text = r.summary().as_text()
    assert text and "nan" not in text.lower().replace("nanmean", "")
    assert r.summary().as_html().startswith("<div class='summary'>")


RECORDED = DATA / "report_study" / "st" / "results"  # a real tiny-preset route (tests/data/report_study)


@pytest.mark.parametrize("name", ["pb/stage.json", "ccd/stage.json", "calibrate.json"])
def test_recorded_files_of_this_version_round_trip_exactly(name):
    d = json.loads((RECORDED / name).read_text())
    r = result_from_json(d)
    assert r.extra == {} and r.to_json() == d and list(r.to_json()) == list(d)


@pytest.mark.parametrize(
    ("name", "added"),
    [
        ("ascent/stage.json", {"beyond": 0, "steps_past_box": 0}),
        ("optimize/stage.json", {"target_reached": True}),
    ],
)
def test_recorded_files_of_an_older_version_keep_every_key_and_gain_the_defaults(name, added):
    d = json.loads((RECORDED / name).read_text())
    new = result_from_json(d).to_json()
    assert {k: new[k] for k in d} == d and {k: new[k] for k in set(new) - set(d)} == added


def test_typed_views_of_the_nested_dicts():
    asc = result_from_json(json.loads((RECORDED / "ascent/stage.json").read_text()))
    setup = asc.ccd_setup()
    assert setup.factors == asc.factors and set(setup.ranges) == set(asc.factors)
    assert setup.ranges == asc.ccd["ranges"] and setup.fixed == asc.ccd["fixed"]
    ccd = result_from_json(json.loads((RECORDED / "ccd/stage.json").read_text()))
    fit = ccd.fit()
    assert fit.r2 == ccd.model["r2"] and fit.coded_equation == ccd.model["coded_equation"]
    opt = result_from_json(json.loads((RECORDED / "optimize/stage.json").read_text()))
    v = opt.verified()
    assert v.piles == opt.verification["piles"] > 0 and v.mean_deg == opt.verification["mean_deg"]
    assert v.ci95_deg is None  # a key this file lacks (the seek stage's) reads as its default
    assert (
        OptimumResult.from_json({**opt.to_json(), "verification": {"piles": 0}}).verified().mean_deg is None
    )
