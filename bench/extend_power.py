"""Benchmark: `extend --add sintering` on a dozen photographed piles, the mapped fit against the trust region.

Worlds of bench/diagnose_power.py (4 temperatures x 3 measured piles, the tiny study, the angle alone; the
stand-in pile evaluators of calib.datasets.standin_piles, NOT piles; the calibration's 8 X0 values x 2
piles in the run cache), truth k(T) = 1.3e5 exp(slope (T + 10)) J/m3. Each repeat is a fresh set; extend
runs with its defaults (method auto = mapped for sintering; --old-repeats also the trust region).
  RMSE after / noise floor: the angle RMSE at the fit over compare's noise floor (target <= 1.15); the
  same ratio at the truth (compare at the true parameters, 2 piles) is the reference a perfect fit gets;
  piles: new piles extend ran (compare before and after included; target <= 100);
  covers: the slope's 90 % interval holds the truth (target >= 85 %); width: its hi / lo (target <= 3);
  oracle width: hi / lo of the 90 % profile interval of a fit that knows the base response exactly
  (the measured means' noise alone): no estimator's interval can be much narrower.

usage: PYTHONPATH=. nice -n 10 python bench/extend_power.py [--repeats 8] [--old-repeats 0] [--seed 7000]
       [--old-verify] [--out bench/extend_power.md]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: threaded BLAS on tiny fits, 5x slower
os.environ.setdefault("OMP_NUM_THREADS", "1")  # on a loaded machine (measured)

import argparse  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy import optimize, stats  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

import diagnose_power  # noqa: E402
from diagnose_power import TEMPS, one_set  # noqa: E402
from verify_size import old_result  # noqa: E402

from calib.datasets import standin_piles as SP  # noqa: E402
from calib.model.effects import params_with  # noqa: E402
from calib.sim.conditions import spec_for  # noqa: E402
from calib.validate import compare as C  # noqa: E402
from calib.validate import extend as E  # noqa: E402
from calib.validate import mapped as MP  # noqa: E402
from calib.validate import mapped_fit as MF  # noqa: E402

KEY = "sintering.slope_per_C"


def oracle_ratio(st, meas, world: str) -> float:
    """hi / lo of the 90 % profile interval of (X0, slope) fitted to the measured means with the world's
    exact mean response and the stated SDs taken as known."""
    w = SP.WORLDS[world]
    cond = {}
    rows = {}
    for r in meas.rows:
        rows.setdefault(r.conditions["temperature_c"], []).append(r.obs["angle_deg"])
        cond = {k: v for k, v in r.conditions.items() if k in ("platform_diameter_mm", "drop_height_mm")}
        cond = {k: v for k, v in cond.items() if isinstance(v, float) and math.isfinite(v)}
    T = np.array(sorted(rows))
    ybar = np.array([np.mean(rows[t]) for t in T])
    se = w.sd_deg / np.sqrt([len(rows[t]) for t in T])

    def chi2(lx, s):
        k = np.exp(lx + s * (T + 10.0))
        q = np.array([SP.mean_angle(w, spec_for(st, cond, {"X0": float(v)}, {})) for v in k])
        return float(np.sum(((ybar - q) / se) ** 2))

    def prof(s):
        return optimize.minimize_scalar(lambda lx: chi2(lx, s), bounds=(9.0, 14.0), method="bounded").fun

    best = optimize.minimize_scalar(prof, bounds=(-0.2, 0.4), method="bounded")
    thr = best.fun + stats.chi2.ppf(0.90, 1)
    lo = optimize.brentq(lambda s: prof(s) - thr, -0.5, best.x) if prof(-0.5) > thr else -0.5
    hi = optimize.brentq(lambda s: prof(s) - thr, best.x, 0.8) if prof(0.8) > thr else 0.8
    return hi / lo if lo > 0 else math.inf


def repeat(work: Path, world: str, slope: float, seed: int, method: str) -> dict:
    root = work / f"{world}{seed}{method}"
    st, meas, run = one_set(root, world, slope, seed)
    res = E.extend(st, meas, "sintering", runner=run, method=method)
    truth = C.compare(
        st, meas, values={"X0": 1.3e5}, effects={"sintering": params_with("sintering", slope)}, runner=run
    )
    f = res["fit"][KEY]
    lo, hi = f["interval"]
    out = {
        "ratio": res["rmse_after"] / res["noise_floor"],
        "truth_ratio": truth["summary"]["angle_deg"]["rmse"] / res["noise_floor"],
        "piles": res["n_new_runs"],
        "covers": lo <= slope <= hi,
        "width": hi / lo if lo > 0 else math.inf,
        "converged": res["converged"],
        "oracle": oracle_ratio(st, meas, world),
        "slope": f["value"],
    }
    shutil.rmtree(root, ignore_errors=True)
    return out


def cell(work, world, slope, n, seed0, method) -> dict:
    t0 = time.perf_counter()
    rs = [repeat(work, world, slope, seed0 + i, method) for i in range(n)]
    b = lambda k: float(np.mean([r[k] for r in rs]))  # noqa: E731
    se = lambda p: math.sqrt(max(p * (1 - p), 1.0 / n) / n)  # noqa: E731
    ratio = np.array([r["ratio"] for r in rs])
    return {
        "world": world, "slope": slope, "method": method, "n": n,
        "ratio": float(ratio.mean()),
        "ratio_se": float(ratio.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
        "ratio_ok": float(np.mean(ratio <= 1.15)), "truth_ratio": b("truth_ratio"),
        "piles": b("piles"), "piles_max": max(r["piles"] for r in rs),
        "covers": b("covers"), "covers_se": se(b("covers")),
        "width": float(np.median([r["width"] for r in rs])),
        "width_ok": float(np.mean([r["width"] <= 3 for r in rs])),
        "oracle": float(np.median([r["oracle"] for r in rs])), "converged": b("converged"),
        "slope_mean": b("slope"), "wall_s": time.perf_counter() - t0,
    }  # fmt: skip


def table(rows) -> list[str]:
    out = [
        "| world | slope /degC | method | repeats | RMSE after / floor (mean ± SE) | share <= 1.15 | at the "
        "truth | new piles mean (max) | 90 % CI covers | width hi/lo median | share width <= 3 | oracle "
        "width | converged | mean slope | wall s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['world']} | {r['slope']:g} | {r['method']} | {r['n']} | {r['ratio']:.3f} ± "
            f"{r['ratio_se']:.3f} | {r['ratio_ok']:.2f} | {r['truth_ratio']:.3f} | {r['piles']:.1f} "
            f"({r['piles_max']}) | {r['covers']:.2f} ± {r['covers_se']:.2f} | {r['width']:.2f} | "
            f"{r['width_ok']:.2f} | {r['oracle']:.2f} | {r['converged']:.2f} | {r['slope_mean']:.4f} | "
            f"{r['wall_s']:.0f} |"
        )
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=8, help="repeats per cell of the mapped fit")
    ap.add_argument("--old-repeats", type=int, default=0, help="repeats per cell of the trust region")
    ap.add_argument("--seed", type=int, default=7000)
    ap.add_argument("--worlds", default="sigmoid,log")
    ap.add_argument("--slopes", default="0.03,0.05")
    ap.add_argument(
        "--sd-ratio", type=float, default=None, help="the mapped fit's SD_RATIO (default its own)"
    )
    ap.add_argument("--profile-margin", type=float, default=None, help="the mapped fit's PROFILE_MARGIN")
    ap.add_argument(
        "--old-verify", action="store_true", help="the verification test as it was (bench/verify_size.py)"
    )
    ap.add_argument(
        "--cal-span", type=float, default=0.3, help="the calibration piles' X0 span, +- log units (0.3)"
    )
    ap.add_argument("--cubic-p", type=float, default=None, help="the mapped fit's CUBIC_P (0: never cubic)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("extend_power.md")))
    a = ap.parse_args()
    if a.cubic_p is not None:
        MP.CUBIC_P = a.cubic_p
    diagnose_power.CAL_SPAN[0] = a.cal_span
    if a.sd_ratio:
        MP.SD_RATIO = a.sd_ratio
    if a.profile_margin is not None:
        MP.PROFILE_MARGIN = a.profile_margin
    if a.old_verify:
        MF.verification_test = old_result
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for world in a.worlds.split(","):
            for slope in map(float, a.slopes.split(",")):
                s0 = a.seed + int(slope * 1e3) * 100
                if a.repeats:
                    rows.append(cell(Path(tmp), world, slope, a.repeats, s0, "auto"))
                if a.old_repeats:
                    rows.append(cell(Path(tmp), world, slope, a.old_repeats, s0, "trust"))
    text = [
        "# extend --add sintering: RMSE, piles and the slope's interval (stand-in piles)",
        "",
        __doc__.strip().split("\n\n")[1],
        "",
        *table(rows),
        "",
        f"Command: `PYTHONPATH=. nice -n 10 python bench/extend_power.py --repeats {a.repeats} --old-repeats "
        f"{a.old_repeats} --seed {a.seed} --worlds {a.worlds} --slopes {a.slopes}"
        f"{f' --sd-ratio {a.sd_ratio}' if a.sd_ratio else ''}"
        f"{f' --profile-margin {a.profile_margin}' if a.profile_margin is not None else ''}"
        f"{' --old-verify' if a.old_verify else ''}"
        f"{f' --cal-span {a.cal_span:g}' if a.cal_span != 0.3 else ''}"
        f"{f' --cubic-p {a.cubic_p:g}' if a.cubic_p is not None else ''}`; "
        f"SD_RATIO {MP.SD_RATIO}, PROFILE_MARGIN {MP.PROFILE_MARGIN}, CUBIC_P {MP.CUBIC_P}; "
        f"wall {sum(r['wall_s'] for r in rows):.0f} s. "
        "SEs: binomial for shares, SD / sqrt(n) for the RMSE ratio (Monte Carlo). The same seeds give the "
        "same sets for both methods. Temperatures " + ", ".join(f"{t:g}" for t in TEMPS) + " degC.",
    ]
    Path(a.out).write_text("\n".join(text) + "\n")
    print("\n".join(text))


if __name__ == "__main__":
    main()
