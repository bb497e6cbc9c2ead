"""The report's route sections read result objects: older stage.json files render, broken ones are shown
as not available (never a crash), and the page's facts are the objects' attributes."""

from __future__ import annotations

import json
import shutil

from helpers import DATA

from calib.model.presets import init_study
from calib.model.study import load
from calib.report.page import build_context, render_report

OLD = DATA / "stage_json_v0"  # stage.json files the route wrote before the result objects


def _study(tmp_path, files: dict):
    p = init_study(tmp_path / "s", "tiny")
    for stage, text in files.items():
        d = tmp_path / "s" / "results" / stage
        d.mkdir(parents=True, exist_ok=True)
        (d / "stage.json").write_text(text)
    return load(p)


def test_stage_json_of_an_older_version_renders_every_section(tmp_path):
    st = _study(tmp_path, {f.stem: f.read_text() for f in OLD.glob("*.json")})
    ctx = build_context(st, render_3d=False)
    ids = [s["id"] for s in ctx["sections"]]
    assert ids == ["scan", "pb", "ascent", "ccd", "optimize"]
    assert not any("not available" in n for s in ctx["sections"] for n in s["notes"])
    scan = ctx["sections"][0]["facts"]
    assert "<th>scan range X0 (J/m3)</th><td>3e+04 – 2.1e+05</td>" in scan
    assert "<th>failure above the range</th><td>clogged</td>" in scan
    opt = ctx["sections"][-1]["facts"]
    assert "<th>verification piles (ok)</th><td>2 of 2</td>" in opt  # the optimum's verified() view
    assert "(no optimum yet)" not in " ".join(ctx["summary"]["lines"])
    assert ctx["route"] is None  # no calibrate.json


def test_broken_and_unreadable_stage_json_never_crash_the_page(tmp_path):
    old_pb = json.loads((OLD / "pb.json").read_text())
    st = _study(
        tmp_path,
        {
            "seek": json.dumps({"stage": "seek", "piles": 3}),  # no target_deg: not this stage's result
            "pb": json.dumps({k: v for k, v in old_pb.items() if k != "design"}),
            "ascent": "{not json",  # no JSON object: as if the stage had not run
        },
    )
    ctx = build_context(st, render_3d=False)
    by_id = {s["id"]: s for s in ctx["sections"]}
    assert set(by_id) == {"seek", "pb"}
    assert "missing target_deg" in by_id["seek"]["notes"][0] and "not available" in by_id["seek"]["notes"][0]
    assert "missing design" in by_id["pb"]["notes"][0]
    assert "Classic route: 2. Screening (Plackett–Burman) (no optimum yet)." in ctx["summary"]["lines"]
    assert "<html" in render_report(st, render_3d=False)


def test_the_whole_route_line_reads_calibrate_json(tmp_path):
    st = _study(tmp_path, {"pb": (OLD / "pb.json").read_text()})
    shutil.copy(DATA / "report_study" / "st" / "results" / "calibrate.json", st.root / "results")
    route = build_context(st, render_3d=False)["route"]
    assert (route.piles, route.dem_runs, route.stages) == (36, 34, ["pb", "ascent", "ccd", "optimize"])
    assert "Whole route: 36 piles, 34 new DEM runs, 408 s wall time." in render_report(st, render_3d=False)
    (st.root / "results" / "calibrate.json").write_text(json.dumps({"stage": "calibrate", "piles": 3}))
    assert build_context(st, render_3d=False)["route"] is None  # no wall time: not shown, as before


# `.get` in the report and the loop's figures only on plain mappings that are no result nor a record of
# one; results and their nested records are read through their attributes and views.
PLAIN_GETS = {
    ("calib/report/loop.py", "heads"),  # table(): column headings given by the caller
    ("calib/report/loop.py", "r"),  # table(): a display row (a dict the report built or a record's as_row())
    ("calib/report/loop.py", "covariates"),  # measurement CSV's extra columns by line
    ("calib/report/loop.py", "covariates.get(r.line, {})"),
    ("calib/report/loopdata.py", "recorded"),  # stem -> recorded CSV paths, built there
    ("calib/report/page.py", "by_line"),  # measurement CSV rows by line
    ("calib/report/page.py", "by_line.get(r.line) or {}"),
    ("calib/report/page.py", "f"),  # viz.piles.run_facts: a run's facts ({} when unreadable)
    ("calib/report/page.py", "m"),  # viz.piles.photo_overlay's image measurement
    ("calib/report/page.py", "c"),  # a pile card cell the page built ('vtk' only when a run was found)
    ("calib/report/page.py", "paths"),  # measurement-set stem -> CSV path
    ("calib/report/page.py", "study.target"),  # the study's [target] table
    ("calib/report/page.py", "study.calibrated"),  # the study's [calibrated] table
}


def test_the_report_reads_no_result_by_its_keys():
    import ast
    from pathlib import Path

    import calib

    top = Path(calib.__file__).parent.parent
    files = sorted((top / "calib" / "report").glob("*.py")) + [top / "calib" / "viz" / "plots_loop.py"]
    found = set()
    for p in files:
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr == "get":
                found.add((p.relative_to(top).as_posix(), ast.unparse(n.func.value)))
    assert found <= PLAIN_GETS, sorted(found - PLAIN_GETS)
