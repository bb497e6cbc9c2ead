"""extend's mapped fit (calib.validate.mapped): sintering fitted through its parameter map on every cached
pile, on two independent ways of making piles with a known slope: the stand-in pile world of
calib.datasets.standin_piles and an analytic response of this file (its own sintering factor, noise and
run cache). Neither runs LIGGGHTS."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from calib.datasets import standin_piles as SP
from calib.errors import UserError
from calib.measure import measurements as M
from calib.model.presets import init_study
from calib.model.study import load, runs_dir
from calib.sim.conditions import spec_for
from calib.sim.runner import RunResult
from calib.validate import extend as E
from calib.validate import signatures as S

TEMPS = (-14.0, -20.0, -8.0, -3.0)
SLOPE = 0.05


def _study_and_rows(root, mean_of_k, sd, seed):
    """The tiny study and 4 temperatures x 3 measured rows of mean_of_k(k(T)) + N(0, sd)."""
    init_study(root, "tiny")
    st = load(root)
    rng = np.random.default_rng(seed)
    lines = ["experiment,temperature_c,angle_deg,sd_deg"]
    for T in TEMPS:
        mu = mean_of_k(st, 1.3e5 * math.exp(SLOPE * (T + 10.0)))
        lines += [f"T{T:g}-r{r},{T},{mu + sd * rng.standard_normal():.4f},{sd}" for r in range(3)]
    (root / "m.csv").write_text("\n".join(lines) + "\n")
    return st, M.load(root / "m.csv", st, measure_images=False)


def _calibration_piles(st, meas, run, x_cal):
    """The piles `calibrate --measurements` leaves in the cache: 8 X0 values around the base fit."""
    pred = S.Predictor(st, meas, runner=run)
    for i, u in enumerate(np.linspace(-0.3, 0.3, 8)):
        pred.request({"X0": x_cal * math.exp(u)}, {}, (20 + 2 * i, 21 + 2 * i))
    pred.run()
    return st.with_values(calibrated={**st.calibrated, "X0": x_cal})


def _check(res, before_rmse_min=None):
    f = res["fit"]["sintering.slope_per_C"]
    lo, hi = f["interval"]
    assert res["method"] == "mapped"
    assert res["converged"], res["reasons"]
    assert lo <= SLOPE <= hi, f
    assert abs(f["value"] - SLOPE) < 0.01, f
    assert hi / lo < 2.0, f  # low pile and measurement noise: a narrow interval
    assert res["n_new_runs"] <= 100
    assert res["rmse_after"] < res["rmse_before"]
    assert res["piles_used"] >= 16  # the calibration's piles are in the fit
    assert abs(res["fit"]["X0"]["value"] / 1.3e5 - 1) < 0.1, res["fit"]["X0"]


def test_mapped_fit_recovers_the_slope_on_the_standin_world(tmp_path):
    w = SP.PileWorld("sigmoid-quiet", SP.WORLDS["sigmoid"].angle, sd_deg=0.6, rho=0.5)
    st, meas = _study_and_rows(
        tmp_path, lambda st, k: SP.mean_angle(w, spec_for(st, {}, {"X0": k}, {})), 0.6, 1
    )
    run = SP.evaluator(w, runs_dir(st), salt=1)
    st = _calibration_piles(st, meas, run, 1.3e5 * math.exp(SLOPE * (np.mean(TEMPS) + 10.0)))
    res = E.extend(st, meas, "sintering", runner=run)
    _check(res)
    # compare's piles after the fit are the verification piles: no new piles after verification
    assert res["rounds"][-1]["action"] == "converged"


def _analytic(k: float) -> float:
    u = math.log(k / 1.0e5)
    return 30.0 + 8.0 * u - 3.0 * u * u


def _own_evaluator(folder, sd, salt):
    """Piles of the analytic response: k = X0 x exp(slope (T - T_ref)) computed here from the spec's
    sintering parameters, Gaussian noise from a hash of the spec; written like the run cache."""

    def run(specs):
        out = []
        for spec in specs:
            text = json.dumps(spec.key_payload(), sort_keys=True, default=float)
            key = hashlib.sha256(text.encode()).hexdigest()[:20]
            d = folder / key
            if (d / "result.json").is_file():
                out.append(RunResult.from_dict(json.loads((d / "result.json").read_text()), cached=True))
                continue
            k = spec.values["X0"]
            p = spec.effects.get("sintering")
            if p:
                k *= math.exp(p["slope_per_C"] * (spec.conditions["temperature_c"] - p["T_ref_C"]))
            rng = np.random.default_rng(list(hashlib.sha256(f"{salt}{text}".encode()).digest()[:8]))
            a = _analytic(k) + sd * rng.standard_normal()
            d.mkdir(parents=True, exist_ok=True)
            (d / "spec.json").write_text(json.dumps(spec.to_dict(), default=float))
            r = RunResult(key=key, status="ok", reason="", run_dir=str(d), seed=spec.seed, np=spec.np,
                          build="test", values=dict(spec.values),
                          observables={"sector_mean_deg": a, "mean_deg": a})  # fmt: skip
            (d / "result.json").write_text(json.dumps(r.to_dict(), default=float))
            out.append(r)
        return out

    return run


def test_mapped_fit_recovers_the_slope_on_an_analytic_response(tmp_path):
    st, meas = _study_and_rows(tmp_path, lambda st, k: _analytic(k), 0.5, 2)
    run = _own_evaluator(runs_dir(st), 0.5, 2)
    st = _calibration_piles(st, meas, run, 1.25e5)
    res = E.extend(st, meas, "sintering", runner=run)
    _check(res)
    assert res["noise_floor"] > 0 and res["rmse_after"] < 2 * res["noise_floor"]


def test_unknown_method_is_a_user_error_before_any_pile(tmp_path):
    st, meas = _study_and_rows(tmp_path, lambda st, k: _analytic(k), 0.5, 3)
    with pytest.raises(UserError, match="method"):
        E.extend(st, meas, "sintering", runner=lambda specs: pytest.fail("a pile ran"), method="newton")


def test_no_temperature_and_an_observable_no_pile_gives_say_so_without_a_traceback(tmp_path):
    """Drop heights varied, no temperature: the slope is not identified (not converged, said); the
    stand-in piles have no height, so height_mm is left out of the fit; an empty cache is designed."""
    init_study(tmp_path, "tiny")
    st = load(tmp_path)
    rng = np.random.default_rng(4)
    rows = ["experiment,drop_height_mm,angle_deg,height_mm"]
    for d in (20, 30, 40):
        rows += [
            f"D{d}-{r},{d},{30 + rng.standard_normal():.3f},{3.5 + 0.1 * rng.standard_normal():.3f}"
            for r in range(2)
        ]
    (tmp_path / "m.csv").write_text("\n".join(rows) + "\n")
    meas = M.load(tmp_path / "m.csv", st, measure_images=False)
    res = E.extend(st, meas, "sintering", runner=SP.evaluator(SP.WORLDS["sigmoid"], runs_dir(st)))
    assert res["method"] == "mapped" and not res["converged"] and res["written"] is None
    assert any("not identified" in r and "temperature_c" in r for r in res["reasons"]), res["reasons"]
    assert res["n_new_runs"] <= 100


def test_run_diagnosis_with_an_unknown_free_name_is_a_user_error_before_any_pile(tmp_path):
    from calib.validate.diagnose import run_diagnosis

    st, meas = _study_and_rows(tmp_path, lambda st, k: _analytic(k), 0.5, 3)
    with pytest.raises(UserError, match="X9"):
        run_diagnosis(st, meas, free=["X9"], runner=lambda specs: pytest.fail("a pile ran"))
