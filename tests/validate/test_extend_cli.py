"""`snowcal calibrate --measurements`: the rounds, the convergence verdict, and no [calibrated] written
for a fit that did not converge (unless --write-anyway).

The DEM evaluator is replaced by an analytic world (calib.datasets.worlds) through
calib.validate.extend.dem_problem: these tests check the command's verdict and what it writes, not the
simulation (the DEM path is exercised by tests/e2e/test_hidden_effect_e2e.py).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from calib.cli import main
from calib.datasets import worlds as W
from calib.measure import measurements as M
from calib.validate import extend as E
from calib.validate.fit_result import FitResult


class _Pred:
    def __init__(self, pb):
        self.pb = pb

    @property
    def n_runs(self):
        return self.pb.piles()

    n_new_runs = n_runs


@pytest.fixture
def analytic(monkeypatch):
    """dem_problem -> a one-parameter cliff world (X0 alone; truth 1.7e5 J/m3, first box [6e4, 1.4e5])."""
    w = W.cliff(truth=(1.7e5, 0.0))
    w.names = ["X0"]
    mean2 = w.mean
    w.mean = lambda t, c: mean2(np.array([t[0], 0.0]), c)
    w.truth, w.limit_lo, w.limit_hi = np.array([1.7e5]), np.array([0.0]), np.array([np.inf])

    def fake(study, meas, free, effect, effect_params, box_lo, box_hi, **kw):
        pb = W.problem(w, np.random.default_rng(7), [6e4], [1.4e5])
        return pb, _Pred(pb)

    monkeypatch.setattr(E, "dem_problem", fake)
    return w


def _run(study, tmp_path, *extra):
    m = tmp_path / "m.csv"
    m.write_text(
        "experiment,temperature_c,angle_deg,height_mm\n"
        + "".join(f"T{t}-r{r},{t},30,3.5\n" for t in (-18, -12, -6, -2) for r in (1, 2))
    )
    return CliRunner().invoke(
        main, ["calibrate", "--study", str(study.root), "--measurements", str(m), *extra]
    )


def test_not_converged_is_a_clear_line_exit_0_and_nothing_written(tiny_study, tmp_path, analytic):
    before = (tiny_study.root / "study.toml").read_text()
    res = _run(tiny_study, tmp_path, "--trust-rounds", "1")
    assert res.exit_code == 0, res.output
    assert "converged: false: optimum on a bound of the search box" in res.output
    assert "[calibrated] NOT written" in res.output and "--write-anyway" in res.output
    assert "round 1:" in res.output and "new piles; moved X0 up" in res.output
    assert (tiny_study.root / "study.toml").read_text() == before


def test_write_anyway_writes(tiny_study, tmp_path, analytic):
    res = _run(tiny_study, tmp_path, "--trust-rounds", "1", "--write-anyway")
    assert res.exit_code == 0, res.output
    assert "converged: false" in res.output and "wrote [calibrated]" in res.output
    assert "[calibrated]" in (tiny_study.root / "study.toml").read_text()


def test_converged_walks_out_and_writes(tiny_study, tmp_path, analytic):
    res = _run(tiny_study, tmp_path)
    assert res.exit_code == 0, res.output
    assert "converged: true" in res.output, res.output
    assert "wrote [calibrated]" in res.output
    from calib.model.study import load

    x0 = load(tiny_study.root).calibrated["X0"]
    assert 1.4e5 < x0 < 2.0e5


def _meas(study, tmp_path):
    m = tmp_path / "m.csv"
    m.write_text(
        "experiment,temperature_c,angle_deg,height_mm\n"
        + "".join(f"T{t}-r{r},{t},30,3.5\n" for t in (-18, -12, -6, -2) for r in (1, 2))
    )
    return M.load(m, study, measure_images=False)


def test_the_fit_is_a_result_that_round_trips_and_writes_its_folder(tiny_study, tmp_path, analytic):
    meas = _meas(tiny_study, tmp_path)
    res = E.calibrate_to_measurements(tiny_study, meas, tiny_study.root / "study.toml")
    assert isinstance(res, FitResult) and res.converged and res.study_file_written
    path = tiny_study.root / "results" / "calibrate-measurements" / "m" / "fit.json"
    d = json.loads(path.read_text())
    back = FitResult.from_json(d)
    assert back.to_json() == d and back.extra == {} and "surrogate" not in d and "problem" not in d
    assert back.summary().as_text() == res.summary().as_text()
    text = res.summary().as_text()
    assert "converged: true" in text and "X0 = " in text and " ± " in text and "wrote [calibrated]" in text
    assert res["theta"] == res.theta and res["n_runs"] == res.n_runs  # the dict way still reads
    res["method"] = "trust"
    assert res.extra["method"] == "trust" and res["method"] == "trust"
    assert 1.4e5 < res.theta[0] < 2.0e5  # the world's truth is 1.7e5


def test_a_parameter_not_identified_is_said_in_words():
    res = FitResult(
        names=["X0", "X3"],
        theta=[8.7e4, 0.138],
        sd=[float("nan"), float("nan")],
        interval=[[6.1e4, 1.39e5], [0.05, 0.2]],
        identified=[False, False],
        rounds=[],
        converged=False,
        reasons=["not identified: 1 measured mean(s) for 2 free parameters"],
        n_runs=26,
        n_new_runs=26,
    )
    text = res.summary().as_text()
    for n in ("X0", "X3"):
        line = next(x for x in text.splitlines() if x.strip().startswith(f"{n} = "))
        assert "not identified (a level set:" in line and "±" not in line and "nan" not in line
    assert "[calibrated] NOT written" in text
    d = res.to_json()
    assert d["sd"] == [None, None] and FitResult.from_json(d).to_json() == d
    assert np.isfinite(d["interval"][0]).all()
