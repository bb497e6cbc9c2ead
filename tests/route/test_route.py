"""The calibration route's STATISTICS FLOW with a fake runner (no LIGGGHTS).

The fake runner returns angles from a known synthetic function of the parameters plus seeded noise, and
fails piles (clogged / run-off) where the function says so. These tests check that the stages chain, read
each other's files, refuse failed runs by name, find a setting that hits the target of the known function,
and report. They do NOT test the simulation or the physics: tests/e2e/test_calibrate_e2e.py does that with the
real engine.
"""

from __future__ import annotations

import hashlib
import json
import re

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from calib import route
from calib.errors import UserError
from calib.model.presets import init_study
from calib.model.study import load
from calib.sim.runner import RunResult

TARGET = 27.0
NOISE = 0.3


def truth(v: dict) -> float:
    """Synthetic angle (deg): strong X0, X2, X5, weaker X1, curvature in X2; X3, X4, X6 inert."""
    k = v["X0"] / 1e5
    return (
        20
        + 12 * (k - 1)
        + 15 * (v["X2"] - 0.4)
        - 20 * (v["X2"] - 0.4) ** 2
        + 10 * (v["X5"] - 0.3)
        - 3 * (v["X1"] - 0.25)
        + 4 * (k - 1) * (v["X2"] - 0.4)
    )


class FakeRunner:
    """run(specs, label) -> RunResults from `truth` + N(0, NOISE) seeded by the spec; records the labels."""

    def __init__(self, clog_above=2.0e5, runoff_below=0.0, noise=NOISE):
        self.clog_above, self.runoff_below, self.noise = clog_above, runoff_below, noise
        self.calls: list[tuple[str, int]] = []
        self.n = 0

    def result(self, spec) -> RunResult:
        v = dict(spec.values)
        key = hashlib.sha256(json.dumps([v, spec.seed], sort_keys=True).encode()).hexdigest()[:20]
        base = dict(
            key=key,
            run_dir=f"/fake/{key}",
            seed=spec.seed,
            np=1,
            build="fake",
            values=v,
            wall_s=0.0,
            liggghts_s=0.0,
        )
        if v["X0"] > self.clog_above:
            return RunResult(
                status="clogged", reason="funnel jammed: 480 of 480 grains stayed in the funnel", **base
            )
        if v["X0"] < self.runoff_below:
            return RunResult(status="run-off", reason="only 3 of 480 grains stayed on the platform", **base)
        rng = np.random.default_rng(int(key[:12], 16))
        y = truth(v) + rng.normal(0, self.noise)
        d = rng.normal(0, 1.0)
        return RunResult(
            status="ok", reason="", observables={"mean_deg": y, "left_deg": y + d, "right_deg": y - d}, **base
        )

    def __call__(self, specs, label):
        self.calls.append((label, len(specs)))
        self.n += len(specs)
        return [self.result(s) for s in specs]


@pytest.fixture()
def study_path(tmp_path):
    p = init_study(tmp_path / "s", "tiny")
    text = p.read_text()
    text = re.sub(r"angle_deg = 40.75", f"angle_deg = {TARGET}", text)
    p.write_text(text)
    return p


def test_full_route_hits_the_known_target(study_path):
    st = load(study_path)
    run = FakeRunner()
    pb = route.run_pb(st, run)
    assert pb["n_design_runs"] == 12 and pb["error_source"] == "dummy columns" and pb["error_df"] == 4
    assert {"X0", "X2", "X5"} <= set(pb["significant"])
    assert not {"X3", "X4", "X6"} & set(pb["significant"])
    assert pb["effects"]["X0"] > 0 and pb["effects"]["X2"] > 0
    asc = route.run_ascent(st, run)
    assert asc["direction"]["X0"] == +1  # target above the PB mean → increase X0
    ccd = route.run_ccd(st, run, centre=6, max_rounds=2)
    k = len(ccd["factors"])
    assert ccd["n_design_runs"] == 2**k + 2 * k + 6
    assert ccd["model"]["r2"] > 0.9
    assert 1 <= len(ccd["groups"]) <= 3
    opt = route.optimize(st, run, study_file=study_path, verify=4)
    cal = {k.removesuffix("_J_m3"): v for k, v in opt["calibrated"].items()}
    # the calibrated set reaches the target of the known function (to noise/model error)
    assert truth(cal) == pytest.approx(TARGET, abs=1.0)
    assert opt["verification"]["n_ok"] == 4
    assert abs(opt["verification"]["error_deg"]) < 1.5
    assert opt["prediction_interval_deg"][0] < TARGET < opt["prediction_interval_deg"][1]
    # the mean of 4 piles is judged by a band narrower than one pile's prediction interval
    band, pi = opt["verification"]["band_deg"], opt["prediction_interval_deg"]
    assert pi[0] < band[0] < band[1] < pi[1]
    assert opt["verification"]["within_band"] == (band[0] <= opt["verification"]["mean_deg"] <= band[1])
    # non-significant factors sit at the middle of their range
    for f in {"X3", "X4", "X6"} - set(ccd["factors"]):
        lo, hi = pb["ranges"][f]
        assert cal[f] == pytest.approx((lo + hi) / 2)
    # level set: every factor has a nonzero extent (non-unique solution)
    ext = opt["level_set_extents"]
    assert all(e["level_max"] > e["level_min"] for e in ext.values())
    # written back, comments kept, reloadable
    text = study_path.read_text()
    assert "[calibrated]" in text and "# snowcal study file" in text
    st2 = load(study_path)
    assert st2.calibrated["X0"] == pytest.approx(cal["X0"])
    for stage in route.STAGES[1:]:
        assert (route.results_dir(st, stage) / "stage.json").is_file()
    for f in [
        "pb/effects.csv",
        "pb/pareto.png",
        "ascent/ccd_ranges.json",
        "ascent/ascent.png",
        "ccd/anova.csv",
        "ccd/contours.png",
        "ccd/group1_qq.png",
        "ccd/groups.csv",
        "optimize/level_set.png",
        "optimize/verification.csv",
    ]:
        assert (route.results_dir(st) / f).is_file(), f


def test_write_back_replaces_the_table_once(study_path):
    route.write_calibrated(study_path, {"X0": 1.1e5, "X1": 0.2})
    route.write_calibrated(study_path, {"X0": 1.2e5, "X1": 0.3})
    text = study_path.read_text()
    assert text.count("[calibrated]") == 1
    assert "X0_J_m3 = 120000.0" in text and "110000.0" not in text
    assert load(study_path).calibrated == {"X0": 1.2e5, "X1": 0.3}
    # a table after [calibrated] survives
    t = route.calibrated_toml("[a]\nx = 1\n[calibrated]\nX1 = 0.1\n\n# keep\n[b]\ny = 2\n", {"X1": 0.5})
    assert "[b]\ny = 2" in t and "# keep" in t and "X1 = 0.5" in t and "X1 = 0.1" not in t


def test_pb_refuses_failed_runs_and_names_them(study_path):
    st = load(study_path)
    run = FakeRunner(clog_above=1.3e5)  # X0 high = 1.4e5 clogs: half the PB runs
    with pytest.raises(UserError) as e:
        route.run_pb(st, run)
    msg = str(e.value)
    assert "6 of 12 piles have no angle" in msg and "clogged" in msg and "funnel jammed" in msg
    assert "run 1 " in msg and "scan-cohesion" in msg and "nothing is imputed" in msg
    assert "\n" not in msg
    assert (route.results_dir(st, "pb") / "runs.csv").is_file()
    assert not (route.results_dir(st, "pb") / "stage.json").exists()
    with pytest.raises(UserError, match="run `snowcal run-pb` first"):
        route.run_ascent(st, run)


def test_missing_previous_stage(study_path):
    st = load(study_path)
    with pytest.raises(UserError, match="run `snowcal ascent` first"):
        route.run_ccd(st, FakeRunner())
    with pytest.raises(UserError, match="run `snowcal run-ccd` first"):
        route.optimize(st, FakeRunner())


def test_stages_read_previous_stage_files(study_path):
    st = load(study_path)
    run = FakeRunner()
    route.run_pb(st, run)
    p = route.results_dir(st, "pb") / "stage.json"
    s = json.loads(p.read_text())
    s["significant"] = ["X3", "X4"]  # what ascent sees comes from the file, not from memory
    p.write_text(json.dumps(s))
    asc = route.run_ascent(st, run)
    assert asc["factors"] == ["X3", "X4"]
    p = route.results_dir(st, "ascent") / "stage.json"
    a = json.loads(p.read_text())
    cr = a["ccd"]  # the CCD setup run-ccd reads is the ascent's result
    cr["factors"] = ["X0", "X2"]
    cr["ranges"] = {"X0": [1.0e5, 1.2e5], "X2": [0.3, 0.5]}
    cr["fixed"] = {k: v for k, v in route.mid(route.study_ranges(st)).items() if k not in ("X0", "X2")}
    p.write_text(json.dumps(a))
    ccd = route.run_ccd(st, run, centre=5, max_rounds=0)
    assert ccd["factors"] == ["X0", "X2"] and ccd["ranges"]["X0"] == [1.0e5, 1.2e5]
    assert len(ccd["groups"]) == 1


def test_ccd_failed_runs_named_or_dropped(study_path):
    st = load(study_path)
    run = FakeRunner()
    route.run_pb(st, run)
    route.run_ascent(st, run)
    ranges = json.loads((route.results_dir(st, "ascent") / "ccd_ranges.json").read_text())["ranges"]
    lo, hi = ranges["X0"]
    run.clog_above = hi + 0.4 * (hi - lo)  # only the +α axial X0 point (coded 2) clogs
    with pytest.raises(UserError) as e:
        route.run_ccd(st, run, centre=6)
    assert "1 of" in str(e.value) and "row " in str(e.value) and "clogged" in str(e.value)
    s = route.run_ccd(st, run, centre=6, drop_failed=True, max_rounds=0)
    assert len(s["dropped_failed_runs"]) == 1 and s["dropped_failed_runs"][0]["status"] == "clogged"


def test_centre_runs_get_distinct_seeds_and_outlier_reruns_new_seeds(study_path):
    st = load(study_path)
    run = FakeRunner()
    route.run_pb(st, run)
    route.run_ascent(st, run)
    route.run_ccd(st, run, centre=6, max_rounds=2, outlier_rule="paper")
    import pandas as pd

    runs = pd.read_csv(route.results_dir(st, "ccd") / "runs.csv")
    centre = runs[(runs["point_type"] == "centre") & (runs["round"] == 0)]
    assert centre["seed"].nunique() == 6
    assert runs.groupby(["row", "replicate"]).size().max() == 1
    assert runs["key"].is_unique
    reruns = runs[runs["round"] > 0]
    if len(reruns):
        assert (reruns["replicate"] >= 1).all()


def test_target_outside_every_response(study_path):
    st = load(study_path)
    run = FakeRunner()
    route.run_pb(st, run)
    route.run_ascent(st, run)
    route.run_ccd(st, run, centre=4, max_rounds=0)
    route.optimize(st, run, verify=1)  # reachable: writes a level set, which must not survive below
    st_far = st.with_values(target={"angle_deg": 70.0, "sd_deg": 2.5})
    with pytest.raises(UserError, match="outside every angle of repose"):
        route.optimize(st_far, run, verify=0, require_target=True)
    # by default the nearest setting is verified and reported, and nothing is written
    before = study_path.read_text()
    s = route.optimize(st_far, run, study_file=study_path, verify=2)
    assert s["target_reached"] is False and s["method"] == "nearest_achievable"
    assert s["study_file_written"] is None and study_path.read_text() == before
    assert s["level_set_points"] == 0 and s["verification"]["n_ok"] == 2
    assert any("TARGET NOT REACHED" in w and "outside every angle of repose" in w for w in s["warnings"])
    assert s["predicted_deg"] < 70.0
    out = route.results_dir(st_far, "optimize")
    assert (out / "verification.csv").is_file() and not (out / "level_set_extents.csv").exists()
    from calib.report.page import write_report

    html = write_report(st_far).read_text()
    assert "NO: the nearest setting" in html and "Nearest setting to the target" in html
    assert "was NOT reached" in html and "Level set" not in html


def test_scan_suggests_a_range_off_the_cliff(study_path):
    st = load(study_path)
    run = FakeRunner(clog_above=1.6e5, runoff_below=4.5e4)
    s = route.scan_cohesion(st, run, points=9, low=2e4, high=2.2e5)
    assert s["cliffs"] == {"low_side": "run-off", "high_side": "clogged"}
    assert 4.5e4 < s["suggested_low_J_m3"] < s["suggested_high_J_m3"] < 1.6e5
    assert (route.results_dir(st, "scan") / "scan.png").is_file()
    pb = route.run_pb(st, run, x0_from_scan=True)
    assert pb["ranges"]["X0"] == [s["suggested_low_J_m3"], s["suggested_high_J_m3"]]


def test_foldover_and_dsd_designs(study_path):
    st = load(study_path)
    f = route.run_pb(st, FakeRunner(), design="foldover")
    assert f["n_design_runs"] == 24 and f["error_df"] == 4  # the 4 folded dummy columns
    d = route.run_pb(st, FakeRunner(), design="dsd", replicates=1)
    assert d["n_design_runs"] == 17 and {"X0", "X2"} <= set(d["significant"])
    r = route.run_pb(st, FakeRunner(), replicates=2)
    assert r["error_source"] == "dummy columns + replicates" and r["piles"] == 24


def test_report_contains_the_tables(study_path):
    st = load(study_path)
    run = FakeRunner()
    total = route.run_route(st, run, study_path, scan=True, centre=4, max_rounds=1, verify=2)
    # every file the route writes now round-trips exactly, key order kept: to_json(from_json(d)) == d
    files = [route.results_dir(st, name) / "stage.json" for name in total.stages]
    files.append(route.results_dir(st) / "calibrate.json")
    for p in files:
        d = json.loads(p.read_text())
        r = route.result_from_json(d)
        assert r.extra == {} and r.to_json() == d and list(r.to_json()) == list(d), p
    assert isinstance(total, route.RouteResult) and total.stages == [
        "scan",
        "pb",
        "ascent",
        "ccd",
        "optimize",
    ]
    assert route.result_from_json(json.loads(files[-1].read_text())) == total  # the totals, read back
    from calib.report.page import write_report

    html = write_report(load(study_path)).read_text()
    for needle in [
        "Effects",
        "ANOVA",
        "Lack of Fit",
        "Outlier groups",
        "Level set",
        "Verification piles",
        "Calibrated parameter set",
        "1. Cohesion scan (X0)",
        "data:image/png;base64,",
        "dummy columns",
        "coded equation",
    ]:
        assert needle in html, needle
    assert "{{" not in html and html.count("<img") >= 6


def test_cli_calibrate_and_report_with_fake_runner(study_path, monkeypatch):
    from calib.cli import main

    fake = FakeRunner()
    monkeypatch.setattr(route, "make_runner", lambda st, **kw: fake)
    r = CliRunner().invoke(main, ["calibrate", "--route", "paper", "--study", str(study_path), "--quick"])
    assert r.exit_code == 0, r.output
    assert "route finished" in r.output and "calibrated:" in r.output and "significant at" in r.output
    labels = [lab for lab, _ in fake.calls]
    assert labels[0].startswith("run-pb") and any(lab.startswith("run-ccd") for lab in labels)
    assert labels[-1].startswith("optimize: verify (2 piles)")
    r = CliRunner().invoke(main, ["report", "--study", str(study_path)])
    assert r.exit_code == 0 and "report.html" in r.output
    # a failing stage is one line on stderr, exit code 2
    fake.clog_above = 1.3e5
    r = CliRunner().invoke(main, ["run-pb", "--study", str(study_path)])
    assert r.exit_code == 2 and "have no angle" in r.output


def test_cli_optimize_unreachable_target(study_path, monkeypatch):
    from calib.cli import main

    fake = FakeRunner()
    monkeypatch.setattr(route, "make_runner", lambda st, **kw: fake)
    r = CliRunner().invoke(
        main, ["calibrate", "--route", "paper", "--study", str(study_path), "--quick", "--beyond", "2"]
    )
    assert r.exit_code == 0, r.output
    study_path.write_text(re.sub(rf"angle_deg = {TARGET}\b", "angle_deg = 70.0", study_path.read_text()))
    r = CliRunner().invoke(main, ["optimize", "--study", str(study_path), "--require-target"])
    assert r.exit_code == 2 and "outside every angle of repose" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = CliRunner().invoke(main, ["optimize", "--study", str(study_path), "--verify", "1"])
    assert r.exit_code == 0, r.output
    assert "TARGET NOT REACHED" in r.output and "nearest setting (not written)" in r.output


@pytest.mark.parametrize("target, best_past_box", [(35.0, True), (5.0, True), (24.0, False)])
def test_ascent_beyond_the_box(study_path, target, best_past_box):
    # truth() is monotone in X0 (the largest PB effect): a target past the screening box's end is reached
    # by steps beyond it; a descent stops before X0 would go below 0; a target inside the path adds no step
    st = load(study_path)
    run = FakeRunner()
    route.run_pb(st, run)
    st_t = st.with_values(target={"angle_deg": target, "sd_deg": 2.5})
    base = route.run_ascent(st_t, run)
    a = route.run_ascent(st_t, run, beyond=4)
    path = a["path"]
    assert [r["step"] for r in path[:6]] == [r["step"] for r in base["path"]]
    if not best_past_box:
        assert len(path) == 6 and a["best_step"] == base["best_step"] < 6
        return
    assert base["best_step"] == 6 and len(path) > 6 and a["best_step"] > 6
    assert abs(a["best_angle_deg"] - target) < abs(base["best_angle_deg"] - target)
    assert all(r["X0"] >= 0 for r in path)
    assert any("past the screening box" in w for w in a["warnings"])
    lo, hi = a["ccd"]["ranges"]["X0"]
    assert lo <= a["ccd"]["centre"]["X0"] <= hi
    if target < 10:
        assert len(path) < 10 and any("physical or deck limits" in w for w in a["warnings"])


def test_past_the_box_stops_at_the_restitution_floor(study_path):
    from calib.route.ascent import past_the_box

    st = load(study_path)
    extra = pd.DataFrame({"step": [7, 8, 9], "X0": [1e5, 1.1e5, 1.2e5], "X1": [0.1, 0.06, 0.04]})
    assert list(past_the_box(st, extra, ["X0", "X1"])["step"]) == [7, 8]  # LIGGGHTS refuses e <= 0.05
    neg = extra.assign(X0=[1e4, -1e4, -2e4])
    assert list(past_the_box(st, neg, ["X0"])["step"]) == [7]
