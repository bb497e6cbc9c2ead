"""The seek stage (the recommended route) with a fake runner on two independent known responses.

The fake runner returns a known angle of X0 plus N(0, 3°) pile noise (the small preset's scatter), and clogs
above a threshold. Each world's true root is known, so the tests check that seek reaches the target, that
its verification interval covers the true response at the value it found, that it leaves the first box when
the root lies outside, that a clogged pile bounds the search (and is never given an angle), and that
stage.json round-trips.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np
import pandas as pd
import pytest
from helpers import set_key

from calib import route
from calib.errors import UserError
from calib.model.presets import init_study
from calib.model.study import load
from calib.sim.runner import RunResult

SD = 3.0


def cliff(k: float) -> float:
    """A logistic cohesion cliff: 20° at no cohesion rising to 50°, steepest at 1.6e5 J/m3."""
    return 20 + 30 / (1 + math.exp(-(k - 1.6e5) / 2.0e4))


def power(k: float) -> float:
    """A power law in cohesion: 45° at 2e5 J/m3, exponent 0.6."""
    return 45 * (k / 2.0e5) ** 0.6


def root_of(f, target: float) -> float:
    lo, hi = 1.0, 1.0e6
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if f(mid) < target else (lo, mid)
    return (lo + hi) / 2


class Fake:
    """run(specs, label): angle f(X0) + N(0, SD) seeded by the spec; 'clogged' above `clog_above`."""

    def __init__(self, f, clog_above=math.inf):
        self.f, self.clog_above, self.n, self.labels = f, clog_above, 0, []

    def result(self, spec) -> RunResult:
        v = dict(spec.values)
        key = hashlib.sha256(json.dumps([v, spec.seed], sort_keys=True).encode()).hexdigest()[:20]
        base = dict(key=key, run_dir=f"/fake/{key}", seed=spec.seed, np=1, build="fake", values=v, wall_s=0.0)
        if v["X0"] > self.clog_above:
            return RunResult(status="clogged", reason="funnel jammed", liggghts_s=0.0, **base)
        y = self.f(v["X0"]) + np.random.default_rng(int(key[:12], 16)).normal(0, SD)
        obs = {"mean_deg": y, "sector_mean_deg": y, "left_deg": y, "right_deg": y}
        return RunResult(status="ok", reason="", observables=obs, liggghts_s=0.0, **base)

    def __call__(self, specs, label):
        self.labels.append(label)
        self.n += len(specs)
        return [self.result(s) for s in specs]


def make_study(tmp_path, target: float, seed: int = 15485863):
    p = init_study(tmp_path / f"s{seed}", "tiny")  # X0 box 6e4..1.4e5
    text = set_key(p.read_text(), "angle_deg", str(target), section="target")
    p.write_text(set_key(text, "seed", str(seed)))
    return p, load(p)


SEEDS = [15485863, 32452843, 49979687]


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize(("world", "target"), [(cliff, 40.75), (power, 30.0)])
def test_seek_reaches_the_target_and_its_interval_covers_the_truth(tmp_path, world, target, seed):
    path, st = make_study(tmp_path, target, seed)
    run = Fake(world)
    res = route.seek(st, run, study_file=path)
    v = res.verification
    assert res.target_reached and res.outcome == "reached"
    assert v["half_width_deg"] <= 2.0 and v["ci95_deg"][0] <= target <= v["ci95_deg"][1]
    # the interval covers the true mean response at the value found, which lies near the true root
    assert v["ci95_deg"][0] <= world(res.value) <= v["ci95_deg"][1]
    assert abs(world(res.value) - target) < 2.5
    assert res.piles == run.n <= res.budget
    assert load(path).calibrated["X0"] == pytest.approx(res.value)
    assert all("seek:" in lab for lab in run.labels)  # progress labels name the stage


def test_seek_leaves_the_first_box_when_the_root_lies_outside(tmp_path):
    path, st = make_study(tmp_path, 40.75)
    truth = root_of(cliff, 40.75)
    assert truth > st.parameters["X0"].high  # 1.76e5 against a box ending at 1.4e5
    res = route.seek(st, Fake(cliff), study_file=path)
    assert res.left_first_box and res.value > st.parameters["X0"].high
    assert res.target_reached


def test_a_clogged_pile_bounds_the_search_and_gets_no_angle(tmp_path):
    path, st = make_study(tmp_path, 40.75)  # root 1.76e5, but piles clog above 1.6e5
    res = route.seek(st, Fake(cliff, clog_above=1.6e5), study_file=path)
    assert not res.target_reached and res.outcome == "stopped"
    assert res.bounds["upper"] is not None and res.bounds["upper"] > 1.6e5
    assert res.failed_piles and all(f["status"] == "clogged" for f in res.failed_piles)
    assert "clog" in res.stop_note
    assert "[calibrated]" not in path.read_text()
    runs = (route.results_dir(st, "seek") / "runs.csv").read_text().splitlines()
    clogged = [r for r in runs if ",clogged," in r]
    assert clogged and all(",clogged,funnel jammed,," in r for r in clogged)  # no angle recorded
    assert "TARGET NOT REACHED" in res.summary().as_text()


def test_stage_json_round_trips(tmp_path):
    path, st = make_study(tmp_path, 30.0)
    res = route.seek(st, Fake(power), study_file=path)
    d = json.loads((route.results_dir(st, "seek") / "stage.json").read_text())
    back = route.result_from_json(d)
    assert isinstance(back, route.SeekResult) and back.to_json() == res.to_json()
    assert back.to_json() == d and list(back.to_json()) == list(d) and back.extra == {}  # the file, exactly
    assert back.summary().as_text() == res.summary().as_text()
    text = res.summary().as_text()
    assert "one target angle pins one parameter" in text and "1/√n" in text


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (route.SeekOptions(parameter="X1"), "--parameter X1"),
        (route.SeekOptions(tolerance_deg=0.0), "--tolerance-deg"),
        (route.SeekOptions(budget=6), "--budget 6"),
        (route.SeekOptions(low=2e5, high=1e5), "first box"),
    ],
)
def test_bad_options_are_refused_before_any_pile(tmp_path, options, words):
    path, st = make_study(tmp_path, 30.0)
    run = Fake(power)
    with pytest.raises(UserError, match=words):
        route.seek(st, run, study_file=path, options=options)
    assert run.n == 0


def test_calibrate_refuses_paper_options_without_route_paper(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from calib.cli import main

    path, _ = make_study(tmp_path, 30.0)
    monkeypatch.setattr(route, "make_runner", lambda *a, **k: pytest.fail("no pile may run"))
    r = CliRunner().invoke(main, ["calibrate", "--study", str(path), "--quick", "--centre", "3"])
    assert r.exit_code == 2 and "--quick, --centre shape the paper's route; add --route paper" in r.output


class CameraBiased(Fake):
    """One camera view (mean_deg) reads 5° above the 8-view mean (sector_mean_deg): shows which seek uses."""

    def result(self, spec) -> RunResult:
        r = super().result(spec)
        if r.status == "ok":
            r.observables = {**r.observables, "mean_deg": r.observables["sector_mean_deg"] + 5.0}
        return r


@pytest.mark.parametrize(("response", "offset"), [("sector_mean_deg", 0.0), ("mean_deg", 5.0)])
def test_seek_reads_the_response_it_is_given(tmp_path, response, offset):
    p, st = make_study(tmp_path, 30.0)
    res = route.seek(st, CameraBiased(power), p, route.SeekOptions(response=response), write_back=False)
    assert res.response == response
    runs = pd.read_csv(st.root / "results" / "seek" / "runs.csv")
    ok = runs[runs["status"] == "ok"]
    truth = np.array([power(x) for x in ok["x"]]) + offset
    # the recorded angles are the chosen observable: pile noise SD 3 around the known response
    assert abs(float((ok["angle_deg"] - truth).mean())) < 3 * SD / math.sqrt(len(ok))
    with pytest.raises(UserError, match="--response"):
        route.seek(st, Fake(power), p, route.SeekOptions(response="height_mm"), write_back=False)


class FakeX3(Fake):
    """The same world in rolling friction: angle f(X0 scaled by X3 / 0.125), so the root moves with X3."""

    def result(self, spec) -> RunResult:
        v = dict(spec.values)
        spec = dataclasses.replace(spec, values={**v, "X0": v["X0"] * v["X3"] / 0.125})
        return super().result(spec)


def test_the_study_names_the_parameter_seek_pins(tmp_path):
    path, st = make_study(tmp_path, 30.0)
    text = set_key(path.read_text(), "parameter", '"X3"', section="seek")
    path.write_text(text)
    st = load(path)
    assert st.seek["parameter"] == "X3"
    res = route.seek(st, FakeX3(power), study_file=path)  # no --parameter: the study's
    assert res.parameter == "X3" and res.target_reached
    assert load(path).calibrated["X3"] == pytest.approx(res.value)
    # the true root in X3: power(X0 * X3 / 0.125) = 30
    truth = root_of(power, 30.0) / st.values()["X0"] * 0.125
    assert abs(res.value - truth) < 0.5 * (st.parameters["X3"].high - st.parameters["X3"].low)
    res0 = route.seek(st, Fake(power), study_file=path, options=route.SeekOptions(parameter="X0"))
    assert res0.parameter == "X0"  # the option wins over the study


def test_an_unseekable_study_parameter_is_refused_at_load(tmp_path):
    path, _ = make_study(tmp_path, 30.0)
    path.write_text(set_key(path.read_text(), "parameter", '"X1"', section="seek"))
    with pytest.raises(UserError, match=r"\[seek\] parameter.*X0, X2, X3, X5, X6"):
        load(path)
