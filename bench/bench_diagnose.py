"""Benchmark: DEM runs and wall time of `diagnose` + `extend` against the naive way.

Naive way: recalibrate the full model (free base parameters + the candidate's strength) for every
candidate, then pick the best by chi2. Its DEM runs are counted exactly (the same Predictor builds
the specs it would run); its wall time is measured with --naive run, else estimated from the mean
wall time per new run of this benchmark. Also reports the stand-in false-positive rate and power.

usage: python bench/bench_diagnose.py --world DIR --work FRESH [--naive count|run] [--out bench/diagnose.md]
  DIR holds st/ (tiny study, calibrated X0), m_hidden.csv and m_null.csv (+ their images), as made by
  tests/e2e/test_hidden_effect_e2e.py with SNOWCAL_E2E_DIR=DIR. The study and measurements are copied to
  FRESH without the run cache, so diagnose and extend are timed from scratch (compare's base runs
  included in diagnose's count).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

CHANGES = [
    "## Changes",
    "",
    "- 2026-12-17 (session 5): first re-run since 2026-12-13, on the fixed deck (#11), the condition-level",
    "  statistics of #13, the trust-region extend of #16 and its seeds per surrogate point. World: the CI",
    "  hidden-effect world (3 temperatures x 4 piles = 12 rows; was 4 x 4 = 16 rows), copied fresh.",
    "  - diagnose: sintering first, Holm p 1.0e-39 -> 0.003 (the bootstrap's floor now), dBIC -171 -> -263;",
    "    22 runs (was 24). Negative control: nothing significant (smallest p 0.97).",
    "  - extend (default: X0 free with the strength, a 2-D surrogate): 182 runs, 1100 s (was 50 runs and a",
    "    1-D surrogate): converged in 2 rounds, slope 0.057 +- 0.005 (truth 0.05), X0 1.30e5 +- 3.7e3;",
    "    angle RMSE 11.8 -> 4.84 deg (target 11.6), height 0.837 -> 0.134 mm (target 0.276).",
    "  - leave-one-condition-out after: 84.65 deg. With 3 conditions and 2 free parameters, each refit",
    "    sees 2 conditions and predicts the third by extrapolating its surrogate: not a usable figure at",
    "    3 conditions (docs/diagnosis.md). The before figure (10.25) refits X0 alone.",
    "  - X0 = 129999.98 is its starting value: `invert_gls` minimises in raw units and L-BFGS-B does not",
    "    move X0 (scale 1e5) beside the slope (scale 0.05). The same fit in unit-box coordinates gives",
    "    X0 1.273e5, slope 0.0598, chi2 3.61 instead of 4.37 (round 1: 1.795 instead of 2.095). Open.",
    "  - stand-in rates (test_diagnose_stats.rates, #13's condition-level test): false positives",
    "    0.0025 -> 0.0000; power at 0.005 / 0.01 / 0.02: 0.208 / 0.856 / 1.000 -> 0.036 / 0.478 / 0.992.",
    "    The condition-level test pays for its honest size with power at small strengths.",
    "- 2026-12-18 (session 6): `invert_gls` minimises in unit-box coordinates, and intervals stop at a",
    "  parameter's physical limit; the same CI world, copied fresh. diagnose and the stand-in rates: the",
    "  same (wall 239 -> 199 s, machine load).",
    "  - extend: 172 runs (was 182), 1100 s; 2 rounds (refined around the optimum, verification p 0.66;",
    "    converged, p 0.028). X0 is now fitted: 1.269e5 +- 2.7e3 (was 129999.98, its start and by chance",
    "    the truth 1.3e5); slope 0.0616 +- 0.0049 (was 0.057 +- 0.005; truth 0.05, now 2.4 SD off). Angle",
    "    RMSE 11.8 -> 5.09 deg (target 12.2), height 0.837 -> 0.140 mm (target 0.183): both under target.",
    "  - leave-one-condition-out: 10.25 -> 84.65 became 11.55 -> 11.57 deg. The 84.65 was the raw-unit",
    "    minimiser leaving X0 at its start in each refit, not extrapolation alone, as the last entry said.",
    "    At 3 conditions extend does not improve the held-out error: in-sample 11.8 -> 5.09, held out",
    "    11.55 -> 11.57.",
]


def standin_rates(n_null=2000, n_power=500):
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "validate"))
    from test_diagnose_stats import rates

    out = {"null": rates(0.0, n=n_null, seed=101)}
    for s in (0.005, 0.01, 0.02, 0.03):
        out[f"power_{s}"] = rates(s, n=n_power, seed=202)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--world", required=True)
    ap.add_argument("--work", required=True)
    ap.add_argument("--naive", choices=["count", "run"], default="count")
    ap.add_argument("--out", default=str(Path(__file__).with_name("diagnose.md")))
    ap.add_argument("--jobs", type=int, default=None)
    a = ap.parse_args()
    import shutil

    from calib.errors import UserError
    from calib.measure import measurements as M
    from calib.model.study import load
    from calib.stats.surrogate import n_terms, space_filling
    from calib.validate import signatures as S
    from calib.validate.diagnose import candidate_effects, run_diagnosis
    from calib.validate.extend import extend

    src, world = Path(a.world), Path(a.work)
    if world.exists():
        shutil.rmtree(world)
    (world / "st").mkdir(parents=True)
    shutil.copy(src / "st" / "study.toml", world / "st" / "study.toml")
    for p in src.iterdir():
        if p.suffix == ".csv" or p.name.endswith("_images"):
            (shutil.copytree if p.is_dir() else shutil.copy)(p, world / p.name)
    st = load(world / "st")
    meas = M.load(world / "m_hidden.csv", study=st)
    t0 = time.perf_counter()
    diag = run_diagnosis(st, meas, jobs=a.jobs)
    t_diag = time.perf_counter() - t0
    top = diag["effects"][0]
    t0 = time.perf_counter()
    ext = extend(st, meas, top["name"], jobs=a.jobs)
    t_ext = time.perf_counter() - t0
    null = run_diagnosis(st, M.load(world / "m_null.csv", study=st), jobs=a.jobs)
    # naive: a 2-D (X0 + strength) surrogate recalibration per candidate, K=1 per design point
    naive_specs = refused = 0
    pred = S.Predictor(st, meas)
    for c in candidate_effects(st):
        names_n = 2
        pts = space_filling(np.zeros(names_n), np.ones(names_n), n_terms(names_n) + 1)
        from calib.model.effects import get_effect, params_with

        mod = get_effect(c)
        lo, hi = mod.PARAMS[mod.STRENGTH][1:3]
        p = st.parameters["X0"]
        for u in pts:
            vals = dict(st.values(), X0=p.low + u[0] * (p.high - p.low))
            try:
                pred.request(vals, {c: params_with(c, lo + u[1] * (hi - lo))}, (0,))
            except UserError:  # e.g. thornton_ning below its yield-stress limit for this study
                refused += 1
    naive_specs = pred.n_runs
    per_run = (t_diag + t_ext) / max(1, diag["n_new_runs"] + ext["n_runs"])
    if a.naive == "run":
        t0 = time.perf_counter()
        pred.run()
        t_naive, how = time.perf_counter() - t0, "measured"
    else:
        t_naive, how = naive_specs * per_run, "estimated from this run's mean wall time per run"
    rates = standin_rates()
    lines = [
        "# diagnose / extend benchmark",
        "",
        f"World: `{world}` (tiny preset, hidden effect recorded in m_hidden.csv; {len(meas.rows)} rows, "
        f"observables {', '.join(meas.observables)}). Machine: 2 shared cores.",
        "",
        "| step | DEM runs (specs) | new runs | wall s |",
        "|---|---|---|---|",
        f"| diagnose (signatures, all candidates) | {diag['n_runs']} | {diag['n_new_runs']} | {t_diag:.0f} |",
        f"| extend --add {top['name']} ({len(ext['fit'])}-D surrogate + before/after compare) "
        f"| {ext['n_runs']} | - | {t_ext:.0f} |",
        f"| naive: full 2-D recalibration per candidate | {naive_specs} | - | {t_naive:.0f} ({how}"
        + (f"; {refused} design points refused by an effect's validity rule, not counted" if refused else "")
        + ") |",
        "",
        "## diagnosis of the hidden-effect set",
        "",
        "| effect | p (Holm) | dBIC | RMSE after (linearised) | cos to base span |",
        "|---|---|---|---|---|",
    ]
    for e in diag["effects"]:
        lines.append(
            f"| {e['name']} | {e['p_holm']:.3g} | {e['delta_bic']:.1f} | {e['rmse_after']:.2f} "
            f"| {e['cos_base_span']:.2f} |"
        )
    lines += [
        "",
        "Negative control (no hidden effect): "
        + ", ".join(f"{e['name']} p={e['p_holm']:.3g}" for e in null["effects"]),
        "",
        f"extend: {ext['observable']} RMSE {ext['rmse_before']:.2f} -> {ext['rmse_after']:.2f}; "
        f"leave-one-condition-out {ext['loo_rmse_before']:.2f} -> {ext['loo_rmse_after']:.2f}; "
        f"target 1.5 sqrt(sd^2 + dem^2/K) = {ext['target_rmse']:.2f}",
        "",
        "Per observable after extend: "
        + ", ".join(
            f"{k} {ext['summary_before'][k]['rmse']:.3g} -> {v['rmse']:.3g} (target {v['target_rmse']:.3g})"
            for k, v in ext["summary_after"].items()
        ),
        "",
        "## stand-in response model (analytic, not DEM): error rates of the test procedure",
        "",
        "8 rows (4 temperatures x 2), sigma 1 deg, probe noise 0.5, candidates sintering-like and "
        "offset-like (collinear with the base parameter), alpha 0.01, Holm over 2.",
        "",
        f"- false-positive rate (any candidate significant, no effect): {rates['null']['any']:.4f} "
        "(2000 datasets)",
    ]
    for s in (0.005, 0.01, 0.02, 0.03):
        lines.append(f"- power at strength {s}: {rates[f'power_{s}']['first']:.3f} (500 datasets)")
    lines += ["", *CHANGES]
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
