"""`snowcal calibrate --measurements`: the rounds, the convergence verdict, and no [calibrated] written
for a fit that did not converge (unless --write-anyway).

The DEM evaluator is replaced by an analytic world (calib.datasets.worlds) through
calib.validate.extend.dem_problem: these tests check the command's verdict and what it writes, not the
simulation (the DEM path is exercised by tests/e2e/test_hidden_effect_e2e.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from calib.cli import main
from calib.datasets import worlds as W
from calib.validate import extend as E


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
