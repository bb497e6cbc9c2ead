"""The measurement loop's Predictor runs its piles through the one run path (calib.sim.batch): a pile that
fails is recorded with its status and reason, never dropped and never given a number. The unit tests
replace the pile by a stand-in behind the real batch; the LIGGGHTS test runs a real pile into its timeout.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import set_key

from calib.measure import measurements as M
from calib.model.presets import init_study
from calib.model.study import load
from calib.sim import batch, faults, runner
from calib.sim.spec import make_spec
from calib.validate import signatures as S


def _study(root, rows=("20", "30"), timeout_s=None):
    """The tiny study (its wall-clock limit `timeout_s`) and one measured row per drop height in `rows`."""
    init_study(root, "tiny")
    if timeout_s is not None:
        p = root / "study.toml"
        p.write_text(set_key(p.read_text(), "timeout_s", str(timeout_s)))
    lines = ["experiment,drop_height_mm,angle_deg,sd_deg"] + [f"D{d},{d},33.0,1.0" for d in rows]
    (root / "m.csv").write_text("\n".join(lines) + "\n")
    st = load(root)
    return st, M.load(root / "m.csv", st, measure_images=False)


def _stand_in(monkeypatch, outcome):
    """Piles replaced behind run_batch: `outcome(i)` of the i-th pile started is a status or an error."""
    started = []

    def run_pile(spec, runs_dir, binary, retry_failed):
        started.append(spec)
        got = outcome(len(started) - 1)
        if isinstance(got, Exception):
            raise got
        obs = {"sector_mean_deg": 30.0 + len(started)} if got == "ok" else {}
        return runner.RunResult(
            key=f"k{len(started)}",
            status=got,
            reason="" if got == "ok" else "funnel jammed: 200 of 250 grains stayed in the funnel",
            run_dir="",
            seed=spec.seed,
            np=1,
            build="",
            values=dict(spec.values),
            observables=obs,
        )

    monkeypatch.setattr(batch, "run_pile", run_pile)
    monkeypatch.setattr(batch, "liggghts_binary", lambda: "liggghts")
    return started


def test_a_failed_pile_is_recorded_with_its_reason(monkeypatch, tmp_path):
    """Of four piles one raises while being measured and one clogs: both are kept with status and reason,
    their predictions are NaN, the two others are predicted."""
    st, meas = _study(tmp_path / "st")
    _stand_in(
        monkeypatch,
        lambda i: {1: ValueError("degenerate silhouette"), 2: "clogged"}.get(i, "ok"),
    )
    pred = S.Predictor(st, meas, jobs=1)
    req = pred.request(st.values(), {}, (0, 1))
    res = pred.results(req)
    flat = [r for rr in res for r in rr]
    assert sorted(r.status for r in flat) == ["clogged", "crashed", "ok", "ok"]
    crashed = next(r for r in flat if r.status == "crashed")
    assert crashed.reason == "measuring the pile failed: ValueError: degenerate silhouette"
    clogged = next(r for r in flat if r.status == "clogged")
    assert clogged.reason.startswith("funnel jammed")
    v = pred.values(req)[:, 0, :]
    ok = np.array([[r.status == "ok" for r in rr] for rr in res])
    assert np.isnan(v[~ok]).all() and np.isfinite(v[ok]).all()
    assert pred.statuses(req) == [[r.status for r in rr] for rr in res]


def test_a_machine_failure_is_not_recorded(monkeypatch, tmp_path):
    """A pile killed from outside is no outcome: the batch finishes the others, then raises."""
    st, meas = _study(tmp_path / "st")
    _stand_in(monkeypatch, lambda i: faults.MachineError("pile k2: LIGGGHTS was killed") if i == 1 else "ok")
    pred = S.Predictor(st, meas, jobs=1)
    pred.request(st.values(), {}, (0,))
    with pytest.raises(faults.MachineError, match=r"^1 of 2 piles did not finish: pile k2"):
        pred.run()


def test_the_loop_takes_the_route_run_function(tmp_path):
    """`run=` is the route's run(specs, label); `runner=` a one-argument stand-in; each sees every spec."""
    st, meas = _study(tmp_path / "st")
    seen = []

    def run(specs, label):
        seen.append((len(specs), label))
        return [
            runner.RunResult(
                "k", "ok", "", "", s.seed, 1, "", dict(s.values), observables={"sector_mean_deg": 31}
            )
            for s in specs
        ]

    pred = S.Predictor(st, meas, run=run)
    req = pred.request(st.values(), {}, (0, 1))
    assert np.all(pred.values(req) == 31.0)
    assert seen == [(4, "model piles")]
    assert len(pred.run_specs([make_spec(st)], "design")) == 1 and seen[-1] == (1, "design")
    pred = S.Predictor(st, meas, runner=lambda specs: run(specs, "stand-in"))
    assert np.all(pred.values(pred.request(st.values(), {}, (0,))) == 31.0)


@pytest.mark.liggghts
def test_a_real_pile_that_times_out_is_recorded_in_the_loop(tmp_path):
    """A real LIGGGHTS pile stopped at its wall-clock limit: 'timeout' with the limit as its reason."""
    st, meas = _study(tmp_path / "st", rows=("20",), timeout_s=0.5)
    pred = S.Predictor(st, meas, jobs=1)
    req = pred.request(st.values(), {}, (0,))
    [[r]] = pred.results(req)
    assert r.status == "timeout" and r.reason == "wall-clock timeout after 0.5 s (timeout_s)"
    assert math.isnan(pred.values(req)[0, 0, 0])
