"""Benchmark: the power of `diagnose` to name a hidden sintering effect from a dozen photographed piles.

Worlds of the shape a researcher measures (4 temperatures x 3 measured piles, the tiny study, the angle
alone): the stand-in pile evaluators of calib.datasets.standin_piles (NOT piles: analytic mean angles of
the contact table, pile scatter SD 2.5 / 3 deg with a seed-fixed share). Each repeat is fresh: a new
study folder, measured rows drawn from the truth k(T) = 1.3e5 exp(slope (T + 10)) J/m3, the calibration's
piles (8 X0 values around the base fit, 2 replicates, at every measured condition, as `calibrate
--measurements` leaves them in the run cache), then run_diagnosis with its defaults (bootstrap 1000).
  power: share of repeats in which sintering is ranked first at Holm p < 0.01 (target >= 80 %);
  negative control (no effect; drop heights 20-50 mm varied with the temperatures): share in which any
  candidate is significant at 0.01 (target <= 1.5 %), and in which the misfit is called unexplained.

usage: PYTHONPATH=. nice -n 10 python bench/diagnose_power.py [--repeats 40] [--null-repeats 100]
       [--probes] [--out bench/diagnose_power.md]
"""

from __future__ import annotations

import argparse
import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from calib.datasets import standin_piles as SP
from calib.measure import measurements as M
from calib.model.presets import init_study
from calib.model.study import load, runs_dir
from calib.sim.conditions import spec_for
from calib.validate import diagnose as D
from calib.validate import signatures as S

TEMPS = (-14.0, -20.0, -8.0, -3.0)
DROPS = (20.0, 30.0, 40.0, 50.0)
NULL_KIND = {"temps": "negative control, temperatures (one shared spec)"}
CLUSTERED = [0]  # --clustered: extra calibration piles within +-5 % of the fit (set by main)
CAL_SPAN = [0.3]  # the calibration's 8 X0 values span x_cal * exp(+-CAL_SPAN) (extend_power --cal-span)
APPARATUS = {"sigmoid": {}, "log": {"platform_diameter_mm": 9.0, "drop_height_mm": 50.0}}


def one_set(root: Path, world: str, slope: float, seed: int, null: bool | str = False):
    """A study, its measurements and the stand-in evaluator with the calibration's piles in its cache.
    null: False (the temperatures, the hidden effect), "drops" or True (no effect, drop heights varied:
    four base specs), "temps" (no effect, the temperatures only: one base spec shared by all four)."""
    shutil.rmtree(root, ignore_errors=True)
    init_study(root, "tiny")
    st = load(root)
    w = SP.WORLDS[world]
    rng = np.random.default_rng(seed)
    cols = ["experiment", "temperature_c", "platform_diameter_mm", "drop_height_mm", "angle_deg", "sd_deg"]
    lines = [",".join(cols)]
    for i, T in enumerate(TEMPS):
        cond = dict(APPARATUS[world])
        if null and null != "temps":
            cond["drop_height_mm"] = DROPS[i]
        k = 1.3e5 * math.exp(slope * (T + 10.0))
        mu = SP.mean_angle(w, spec_for(st, cond, {"X0": k}, {}))
        for r in range(3):
            y = mu + w.sd_deg * rng.standard_normal()
            p, d = cond.get("platform_diameter_mm", ""), cond.get("drop_height_mm", "")
            lines.append(f"T{T:g}-r{r},{T},{p},{d},{y:.4f},{w.sd_deg}")
    (root / "m.csv").write_text("\n".join(lines) + "\n")
    meas = M.load(root / "m.csv", st, measure_images=False)
    run = SP.evaluator(w, runs_dir(st), salt=seed)
    x_cal = 1.3e5 * math.exp(slope * (np.mean(TEMPS) + 10.0) + 0.03 * rng.standard_normal())
    pred = S.Predictor(st, meas, runner=run)
    for u in np.linspace(-CAL_SPAN[0], CAL_SPAN[0], 8):
        pred.request({"X0": x_cal * math.exp(u)}, {}, (10, 11))
    for u in rng.uniform(-0.05, 0.05, CLUSTERED[0]):  # a trust region's refined rounds, near its optimum
        pred.request({"X0": x_cal * math.exp(u)}, {}, (10,))
    pred.run()
    return st.with_values(calibrated={**st.calibrated, "X0": x_cal}), meas, run


def cell(world: str, slope: float, repeats: int, seed0: int, null, structural: bool, work: Path):
    hits = anyc = unexpl = decide = 0
    piles, cover, width = [], [], []
    t0 = time.perf_counter()
    for i in range(repeats):
        st, meas, run = one_set(work / f"{world}{i}", world, 0.0 if null else slope, seed0 + i, null)
        res = D.run_diagnosis(st, meas, runner=run, structural=structural)
        top = res["effects"][0]
        hits += bool(top["name"] == "sintering" and top["significant"] and top["p_holm"] < 0.01)
        anyc += any(e["significant"] for e in res["effects"])
        unexpl += bool(res["unexplained"])
        decide += bool(res["would_decide"])
        piles.append(res["n_runs"])  # the diagnosis's own piles (the calibration's are not counted)
        e = {x["name"]: x for x in res["effects"]}["sintering"]
        lo, hi = e["strength_ci90"]
        if np.isfinite(lo) and np.isfinite(hi):
            cover.append(lo <= (0.0 if null else slope) <= hi)
            width.append(hi - lo)
        shutil.rmtree(work / f"{world}{i}", ignore_errors=True)
    n = repeats
    se = lambda p: math.sqrt(max(p * (1 - p), 1.0 / n) / n)  # noqa: E731
    return {
        "world": world,
        "slope": 0.0 if null else slope,
        "kind": (NULL_KIND.get(null, "negative control") if null else "power"),
        "signatures": "structural" if structural else "probe pairs",
        "n": n,
        "first_at_0.01": hits / n,
        "first_se": se(hits / n),
        "any_at_0.01": anyc / n,
        "any_se": se(anyc / n),
        "unexplained": unexpl / n,
        "would_decide": decide / n,
        "diagnose_piles": float(np.mean(piles)),
        "ci90_cover": float(np.mean(cover)) if cover else float("nan"),
        "ci90_width": float(np.median(width)) if width else float("nan"),
        "wall_s": time.perf_counter() - t0,
    }


def table(rows) -> list[str]:
    out = [
        "| world | kind | slope /degC | signatures | repeats | sintering first, Holm p<0.01 | any candidate "
        "at 0.01 | unexplained | would-decide said | diagnose piles | 90 % CI covers | CI width |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['world']} | {r['kind']} | {r['slope']:g} | {r['signatures']} | {r['n']} | "
            f"{r['first_at_0.01']:.3f} ± {r['first_se']:.3f} | {r['any_at_0.01']:.3f} ± {r['any_se']:.3f} | "
            f"{r['unexplained']:.3f} | {r['would_decide']:.3f} | {r['diagnose_piles']:.1f} | "
            f"{r['ci90_cover']:.2f} | {r['ci90_width']:.3g} |"
        )
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--null-repeats", type=int, default=100)
    ap.add_argument("--probes", action="store_true", help="also the probe-pair signatures (the old method)")
    ap.add_argument("--null-only", action="store_true", help="only the negative controls")
    ap.add_argument("--null-seed", type=int, default=5000)
    ap.add_argument("--out", default=str(Path(__file__).with_name("diagnose_power.md")))
    ap.add_argument(
        "--clustered",
        type=int,
        default=0,
        help="also this many calibration piles within +-5 %% of the fit (a trust region's refined rounds)",
    )
    a = ap.parse_args()
    CLUSTERED[0] = a.clustered
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for world in ("sigmoid", "log"):
            for slope in () if a.null_only else (0.03, 0.05):
                rows.append(cell(world, slope, a.repeats, 1000 + int(slope * 1e3), False, True, work))
                if a.probes:
                    rows.append(cell(world, slope, a.repeats, 1000 + int(slope * 1e3), False, False, work))
            rows.append(cell(world, 0.0, a.null_repeats, a.null_seed, True, True, work))
            rows.append(cell(world, 0.0, a.null_repeats, a.null_seed + 500, "temps", True, work))
    text = [
        "# diagnose: power to name a hidden sintering effect (stand-in piles)",
        "",
        __doc__.strip().split("\n\n")[0],
        "",
        *table(rows),
        "",
        f"Command: `PYTHONPATH=. nice -n 10 python bench/diagnose_power.py --repeats {a.repeats} "
        f"--null-repeats {a.null_repeats}{' --probes' if a.probes else ''}"
        f"{f' --clustered {a.clustered}' if a.clustered else ''}`; wall "
        f"{sum(r['wall_s'] for r in rows):.0f} s. SEs are binomial (Monte Carlo). Diagnose piles: the "
        "distinct piles diagnose asks for (base, parameter probes, candidates' probe pairs; the "
        "calibration's piles in the cache not counted); conditions that share a spec share piles.",
    ]
    Path(a.out).write_text("\n".join(text) + "\n")
    print("\n".join(text))


if __name__ == "__main__":
    main()
