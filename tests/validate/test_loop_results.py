"""The measurement loop's result objects (calib.validate.results) round-trip through their files.

On the real recorded files of tests/data/report_study (a tiny-preset study's compare, diagnose, plan and
extend) and on results made live from the recorded polydisperse world (no LIGGGHTS run).
"""

from __future__ import annotations

import json

import pytest
from helpers import DATA

from calib.errors import UserError
from calib.validate.results import CompareResult, CompareRow, DiagnosisResult, ExtendResult, PlanResult

ST = DATA / "report_study" / "st"
FILES = [
    (CompareResult, ST / "results" / "compare" / "m_sinter" / "compare.json"),
    (DiagnosisResult, ST / "results" / "diagnose" / "m_sinter" / "diagnosis.json"),
    (PlanResult, ST / "results" / "plan" / "cond" / "plan.json"),
    (ExtendResult, ST / "extended-sintering" / "extend.json"),
]


def _round_trip(res):
    once = res.to_json()
    again = type(res).from_json(json.loads(json.dumps(once))).to_json()
    assert json.dumps(again) == json.dumps(once)
    return once


@pytest.mark.parametrize("cls,path", FILES, ids=[c.STAGE for c, _ in FILES])
def test_recorded_file_round_trips_and_keeps_every_key(cls, path):
    d = json.loads(path.read_text())
    res = cls.from_json(d)
    once = _round_trip(res)
    for k, v in d.items():  # nothing the file had is lost or changed
        assert json.dumps(once[k]) == json.dumps(v), k
    assert res.summary().as_html().startswith("<div class='summary'>")
    assert res.created_utc == d.get("created_utc")


def test_an_older_file_reads_with_its_gaps_named_and_unknown_keys_kept():
    d = json.loads(FILES[3][1].read_text())
    for k in ("summary_before", "fit", "written"):
        d.pop(k)
    d["trust_region_radius"] = 0.3
    res = ExtendResult.from_json(d)
    assert res.fit == {} and not res.recorded("fit") and res.recorded("rounds")
    assert res.value("written", True) is True  # an older extend.json always wrote the study
    assert res.extra["trust_region_radius"] == 0.3 and res["trust_region_radius"] == 0.3
    assert "fit" not in json.dumps(list(res.extra))
    _round_trip(res)


def test_a_file_of_another_kind_is_refused():
    with pytest.raises(UserError, match="compare"):
        DiagnosisResult.from_json({"stage": "compare"})


def test_old_callers_index_by_the_file_keys():
    res = CompareResult.from_json(json.loads(FILES[0][1].read_text()))
    assert res["summary"] is res.by_observable and res["rows"] is res.rows
    assert list(res.to_json()).index("summary") > 0 and "by_observable" not in res.to_json()


@pytest.mark.liggghts  # needs the recorded build (runs no pile)
def test_live_results_on_the_recorded_world_round_trip(poly_world, recorded_only, tmp_path):
    from calib.measure import measurements as M
    from calib.model.study import load
    from calib.validate.compare import compare, write_compare
    from calib.validate.diagnose import plan, run_diagnosis

    st = load(poly_world / "st")
    meas = M.load(poly_world / "m_poly.csv", study=st)
    c = compare(st, meas)
    assert c.arrays is not None and "arrays" not in c.to_json()
    assert c.piles == c.n_runs and c.dem_runs == c.n_new_runs == 0
    _round_trip(c)
    write_compare(c, meas, tmp_path / "c", plots=False)
    assert CompareResult.load(tmp_path / "c" / "compare.json").to_json() == c.to_json()
    d = run_diagnosis(st, meas, bootstrap=0, candidates=["polydisperse"])
    _round_trip(d)
    assert d.summary().as_text().startswith("base model: n=")
    p = plan(st, meas, candidates=["polydisperse"])
    _round_trip(p)


def test_record_views_read_the_recorded_files_field_by_field():
    """The views the report reads (rows, summaries, candidates, base, rounds, fits) carry the file's
    values, and a table of one shows every key the file had, in its order."""
    comp = CompareResult.load(FILES[0][1])
    d = json.loads(FILES[0][1].read_text())
    rows = comp.row_records()
    assert len(rows) == len(d["rows"]) and rows[0].as_row() == d["rows"][0]
    r = rows[0]
    assert (r.line, r.experiment, r.model_status) == (d["rows"][0]["line"], "T-18-r1", "ok")
    assert r.value("angle_deg", "z") == d["rows"][0]["angle_z"]
    assert r.value("height_mm", "sem") == d["rows"][0]["height_predicted_sem_mm"]
    assert r.condition("temperature_c") == -18.0 and r.condition("no_such_column") is None
    s = comp.summaries()["angle_deg"]
    assert (
        s.rmse == d["summary"]["angle_deg"]["rmse"]
        and s.replicates == d["summary"]["angle_deg"]["replicates"]
    )
    diag = DiagnosisResult.load(FILES[1][1])
    best = diag.candidates()[0]
    assert (best.name, best.significant, best.ranking_p()) == ("sintering", True, best.p_holm)
    assert diag.base_model().chi2 == diag.base["chi2"]
    ext = ExtendResult.load(FILES[3][1])
    rd = ext.round_records()[0]
    assert (rd.round, rd.points, rd.piles, rd.action) == (1, 12, 36, "moved X0 down") and len(rd.box_low) == 2
    fit = ext.fit_entries()["sintering.slope_per_C"]
    assert fit.has_interval() and fit.value == ext.fit["sintering.slope_per_C"]["value"]


def test_record_views_of_an_older_file_take_the_defaults_it_implies():
    """Keys an older file lacks: None (or False / empty), `has()` says so; a fit without extend.json's
    `fit` comes from extend-fit.json's values and SDs, without an interval; non-records are left out."""
    d = json.loads(FILES[1][1].read_text())
    d["effects"] = [{"name": "sintering", "p_value": 0.02}, "not a record"]
    d.pop("base")
    diag = DiagnosisResult.from_json(d)
    (c,) = diag.candidates()
    assert c.p_holm is None and not c.has("p_holm") and c.ranking_p() == 0.02 and c.significant is False
    assert diag.base_model().chi2 is None and diag.base_model().rmse_now_by_observable == {}
    e = json.loads(FILES[3][1].read_text())
    e["rounds"] = [{"round": 1, "action": "stop"}]
    fit_file = {"fit": {"X0": 1.2e5}, "sd": {"X0": 4e3}, "converged": True}
    e.pop("fit")
    e.pop("summary_after")
    ext = ExtendResult.from_json(e)
    ext.fit_file = fit_file
    (rd,) = ext.round_records()
    assert rd.box_low == [] and rd.piles is None and rd.verification_p is None
    (f,) = ext.fit_entries().values()
    assert (f.value, f.sd, f.interval, f.has_interval()) == (1.2e5, 4e3, None, False)
    assert ext.fit_file_record().converged is True and ext.summaries("after") == {}
    row = CompareRow.of({"line": 7})
    assert row.label(3) == 7 and CompareRow.of({}).label(3) == 3 and row.value("angle_deg", "z") is None


def test_given_best_of_a_candidate_the_base_can_take_over_is_not_called_unneeded():
    """A candidate whose column lies in the base span gets no verdict from its p given the best: the text
    says it cannot be told from the base (a live run printed "p_holm 0.0003 (not needed)")."""
    d = json.loads(FILES[1][1].read_text())
    best = d["effects"][0]["name"]
    extra = [
        {"name": "membrane_adhesion", "given_best": best, "p_given_best": 0.0003, "distinguishable": False,
         "significant_given_best": False},
        {"name": "clumps", "given_best": best, "p_given_best": 0.6, "distinguishable": True,
         "significant_given_best": False},
        {"name": "polydisperse", "given_best": best, "p_given_best": 0.001, "distinguishable": True,
         "significant_given_best": True},
    ]  # fmt: skip
    for e in extra:
        d["effects"].append({**d["effects"][0], **e})
    text = str(DiagnosisResult.from_json(d).summary())
    assert f"given {best}: membrane_adhesion p_holm 0.0003 (cannot tell it from the base)" in text
    assert f"given {best}: clumps p_holm 0.6000 (not needed)" in text
    assert f"given {best}: polydisperse p_holm 0.0010 (still needed)" in text


def test_extend_plot_has_a_panel_per_observable(tmp_path):
    """rmse_fall.png shows every measured observable's fall, each in its own unit (it showed the first
    only: with the traditional angle beside the flank angle, the fall was in the panel not drawn)."""
    import cv2

    from calib.viz.plots_diag import extend_plot

    ext = ExtendResult.load(FILES[3][1])
    assert list(ext.summary_before) == ["angle_deg", "height_mm"]
    two = cv2.imread(str(extend_plot(ext, tmp_path / "two.png")))
    ext.summary_before = {"angle_deg": ext.summary_before["angle_deg"]}
    one = cv2.imread(str(extend_plot(ext, tmp_path / "one.png")))
    assert two.shape[0] == one.shape[0] and two.shape[1] > 1.8 * one.shape[1]


def test_extend_text_gives_every_observables_rmse_against_its_noise_floor():
    """The headline observable's RMSE line, then each other observable's, with its noise floor (compare's
    sqrt(sd^2 + dem_sd^2 / K)); a file written before the floor was recorded shows the headline only."""
    d = json.loads(FILES[3][1].read_text())
    old = ExtendResult.from_json(d).summary().as_text()
    assert "angle_deg RMSE" in old and "height_mm RMSE" not in old
    for when in ("summary_before", "summary_after"):
        for v in d[when].values():
            v["noise_floor"] = v["target_rmse"] / 1.5
    text = ExtendResult.from_json(d).summary().as_text()
    after = d["summary_after"]["height_mm"]
    line = [ln for ln in text.splitlines() if ln.startswith("height_mm RMSE")]
    assert line and f"({after['rmse'] / after['noise_floor']:.2f}x its noise floor" in line[0], text
