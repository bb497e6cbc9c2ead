"""Benchmark: size and power of the mapped fit's verification test (extend --add sintering), old and new.

Each set: a fresh study, 4 temperatures x 3 measured rows and the calibration's piles (8 X0 values x 2
replicates), the mapped fit run up to its first verification (calib.validate.mapped_fit.fit_mapped);
at that fit, `--draws` fresh verification sets (2 piles per condition, replicates of their own) are
tested by the old statistic (chi2 of diagonal z's, the pile SD and the prediction variance taken as
known) and the new one (verification_test: full covariance, seed-share bound, F on Satterthwaite dof).
Two generators, NOT piles:
  standin: calib.datasets.standin_piles worlds (sigmoid, log), the angle alone; a share rho of a pile's
    variance is fixed by its seed (common random numbers across conditions: 0.5 / 0.3);
  cliff: calib.datasets.worlds.cliff's response (angle and height) and its pile noise (Gaussian, the two
    observables of a pile correlated 0.6), no seed share; k = X0 exp(slope (T + 10)).
size: share of p < 0.01 and < 0.05 with the verification piles as the world makes them; power: the
same piles shifted by delta x the world's pile SD (every condition and observable: "uniform"; +, -, +, -
over the conditions: "contrast"). bias: (true mean - prediction) / prediction SD at the fit, mean over
sets and outputs (the surrogate's own error at the optimum: a part of any size on these worlds).
SEs: cluster (sets) SE of the share.

usage: PYTHONPATH=. nice -n 10 python bench/verify_size.py [--sets 30] [--draws 20] [--seed 21000]
       [--worlds sigmoid,log,cliff] [--slope 0.05] [--out bench/verify_size.md]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from diagnose_power import TEMPS, one_set  # noqa: E402

from calib.datasets import standin_piles as SP  # noqa: E402
from calib.datasets import worlds as WO  # noqa: E402
from calib.measure import measurements as M  # noqa: E402
from calib.model.presets import init_study  # noqa: E402
from calib.model.study import load, runs_dir  # noqa: E402
from calib.sim.conditions import spec_for  # noqa: E402
from calib.sim.runner import RunResult  # noqa: E402
from calib.validate import extend as E  # noqa: E402
from calib.validate import mapped as MP  # noqa: E402
from calib.validate import mapped_fit as MF  # noqa: E402
from calib.validate import signatures as S  # noqa: E402

DELTAS = (1.0, 2.0, 3.0)
CLIFF = WO.cliff()
CLIFF_SD = np.array([2.5, 0.25])  # its pile noise SDs (calib.datasets.worlds)
DRAW_BASE = 200  # replicates of the draws (design piles use 100 + k, verification 0, 1 and 400 + 10 r;
#                 a replicate's seed costs a walk over primes that grows with its index: keep them small)


def old_result(joint, t, piles) -> dict:
    """The verification test as it was: chi2 of (mean - prediction) / sqrt(sigma^2 / n + pv) on k dof."""
    st = joint.setup
    mean, n = S.nanmean(piles, 2), np.sum(np.isfinite(piles), axis=2)
    _, beta, _, _ = joint.solve(t)
    Am = joint.mean_design(t)
    q = Am @ beta
    pv = np.einsum("oi,ij,oj->o", Am, MF.coef_cov(joint, t), Am)
    mo = mean[st.grp, st.obs]
    var = joint.sigma[st.obs] ** 2 / np.maximum(n[st.grp, st.obs], 1) + pv
    ok = np.isfinite(mo) & np.isfinite(q)
    z = (mo[ok] - q[ok]) / np.sqrt(var[ok])
    c2 = float(z @ z)
    p = float(stats.chi2.sf(c2, ok.sum())) if ok.any() else float("nan")
    return {"chi2": c2, "df": int(ok.sum()), "p": p, "max_abs_z": float(np.max(np.abs(z))) if len(z) else p}


def old_test(joint, t, piles) -> float:
    return old_result(joint, t, piles)["p"]


def cliff_mean(k: float) -> np.ndarray:
    """worlds.cliff's (angle, height) at the base model's cohesion k (slope 0 at T_ref: X0 = k)."""
    return CLIFF.mean(np.array([k, 0.0]), np.array([[-10.0]]))[0]


def _k_of(spec) -> float:
    k = spec.values["X0"]
    p = spec.effects.get("sintering")
    if p:
        k *= math.exp(p["slope_per_C"] * (spec.conditions["temperature_c"] - p["T_ref_C"]))
    return k


def cliff_evaluator(folder: Path, salt: int, factor: float):
    """Piles of the cliff response with its correlated noise (a hash of the spec draws it); the run
    cache's files, like calib.datasets.standin_piles."""

    def run(specs):
        out = []
        for spec in specs:
            text = json.dumps(spec.key_payload(), sort_keys=True, default=float)
            key = hashlib.sha256(text.encode()).hexdigest()[:20]
            d = folder / key
            if (d / "result.json").is_file():
                out.append(RunResult.from_dict(json.loads((d / "result.json").read_text()), cached=True))
                continue
            rng = np.random.default_rng(list(hashlib.sha256(f"{salt}{text}".encode()).digest()[:8]))
            a, h = CLIFF.pile_noise(rng, cliff_mean(_k_of(spec))[None, :])[0]
            d.mkdir(parents=True, exist_ok=True)
            (d / "spec.json").write_text(json.dumps(spec.to_dict(), default=float))
            obs = {"sector_mean_deg": a, "mean_deg": a, "height_mm": h * factor}
            r = RunResult(key=key, status="ok", reason="", run_dir=str(d), seed=spec.seed, np=spec.np,
                          build="bench", values=dict(spec.values), observables=obs)  # fmt: skip
            (d / "result.json").write_text(json.dumps(r.to_dict(), default=float))
            out.append(r)
        return out

    return run


def cliff_set(root: Path, slope: float, seed: int):
    shutil.rmtree(root, ignore_errors=True)
    init_study(root, "tiny")
    st = load(root)
    rng = np.random.default_rng(seed)
    lines = ["experiment,temperature_c,angle_deg,height_mm"]
    for T in TEMPS:
        m = cliff_mean(1.3e5 * math.exp(slope * (T + 10.0)))
        for r in range(3):
            a, h = CLIFF.pile_noise(rng, m[None, :])[0]
            lines.append(f"T{T:g}-r{r},{T},{a:.4f},{h:.4f}")
    (root / "m.csv").write_text("\n".join(lines) + "\n")
    meas = M.load(root / "m.csv", st, measure_images=False)
    run = cliff_evaluator(runs_dir(st), seed, st.scaling["factor"])
    x_cal = 1.3e5 * math.exp(slope * (np.mean(TEMPS) + 10.0) + 0.03 * rng.standard_normal())
    pred = S.Predictor(st, meas, runner=run)
    for u in np.linspace(-0.3, 0.3, 8):
        pred.request({"X0": x_cal * math.exp(u)}, {}, (10, 11))
    pred.run()
    return st.with_values(calibrated={**st.calibrated, "X0": x_cal}), meas, run


class _Stop(Exception):
    pass


def first_verification(st, meas, run):
    """(predictor, joint, t, first) at the mapped fit's first verification."""
    got = {}

    def grab(pred, joint, t, first, reps):
        got.update(pred=pred, joint=joint, t=np.array(t), first=first)
        raise _Stop

    orig, MF.verify = MF.verify, grab
    try:
        E.extend(st, meas, "sintering", runner=run, method="mapped", plots=False)
    except _Stop:
        pass
    finally:
        MF.verify = orig
    return got


def truth_at(world, st, meas, got) -> np.ndarray:
    """The world's true condition x observable means of the extended model at the fit."""
    vals, eff = got["joint"].setup.values_at(got["t"])
    out = []
    for i in got["first"]:
        spec = spec_for(st, MP.given_conditions(meas.rows[i].conditions), vals, eff)
        out.append([SP.mean_angle(SP.WORLDS[world], spec)] if world != "cliff" else cliff_mean(_k_of(spec)))
    return np.array(out)


def one(world, slope, seed, draws, work: Path) -> dict:
    root = work / f"{world}{seed}"
    st, meas, run = cliff_set(root, slope, seed) if world == "cliff" else one_set(root, world, slope, seed)
    got = first_verification(st, meas, run)
    if not got:
        shutil.rmtree(root, ignore_errors=True)
        return {}
    pred, joint, t, first = got["pred"], got["joint"], got["t"], got["first"]
    sd = CLIFF_SD if world == "cliff" else np.array([SP.WORLDS[world].sd_deg])
    vals, eff = joint.setup.values_at(t)
    sign = np.array([1.0, -1.0] * len(first))[: len(first)]
    res = {"old": [], "new": [], **{f"{k}{d:g}": [] for k in ("uni", "con") for d in DELTAS}}
    for m in range(draws):
        req = pred.request(vals, eff, (DRAW_BASE + 2 * m, DRAW_BASE + 1 + 2 * m))
        pred.run()
        piles = pred.values(req)[first]
        res["old"].append(old_test(joint, t, piles))
        res["new"].append(MF.verification_test(joint, t, piles)["p"])
        for d in DELTAS:
            shift = d * sd[None, :, None]
            res[f"uni{d:g}"].append(MF.verification_test(joint, t, piles + shift)["p"])
            res[f"con{d:g}"].append(MF.verification_test(joint, t, piles + shift * sign[:, None, None])["p"])
    st_ = joint.setup
    _, beta, A, _ = joint.solve(t)
    Am = joint.mean_design(t)
    pv = np.einsum("oi,ij,oj->o", Am, np.linalg.pinv(A.T @ A), Am)
    tru = truth_at(world, st, meas, got)[st_.grp, st_.obs]
    res["bias"] = float(np.mean(np.abs(tru - Am @ beta) / np.sqrt(pv)))
    res["dof"] = joint.sigma_dof
    shutil.rmtree(root, ignore_errors=True)
    return res


def share(sets, key, alpha) -> tuple[float, float, int]:
    """(share of p < alpha, its cluster SE over sets, count)."""
    per = np.array([np.mean(np.array(s[key]) < alpha) for s in sets])
    cnt = int(sum(np.sum(np.array(s[key]) < alpha) for s in sets))
    se = per.std(ddof=1) / math.sqrt(len(per)) if len(per) > 1 else math.nan
    return float(per.mean()), float(se), cnt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", type=int, default=30)
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--seed", type=int, default=21000)
    ap.add_argument("--worlds", default="sigmoid,log,cliff")
    ap.add_argument("--slope", type=float, default=0.05)
    ap.add_argument("--out", default=str(Path(__file__).with_name("verify_size.md")))
    a = ap.parse_args()
    if a.draws > 50:
        ap.error("--draws at most 50 (replicates 200-299)")
    lines = [
        "| world | sets x draws | test | p < 0.01 (count, SE) | p < 0.05 (count, SE) |",
        "|---|---|---|---|---|",
    ]
    pw = ["| world | shift | " + " | ".join(f"{d:g} SD" for d in DELTAS) + " |", "|---|---|---|---|---|"]
    info = []
    with tempfile.TemporaryDirectory() as tmp:
        for wi, world in enumerate(a.worlds.split(",")):
            t0 = time.perf_counter()
            sets = [one(world, a.slope, a.seed + 1000 * wi + i, a.draws, Path(tmp)) for i in range(a.sets)]
            sets = [s for s in sets if s]
            N = sum(len(s["old"]) for s in sets)
            for key, name in (("old", "old (chi2, variances known)"), ("new", "new (verification_test)")):
                (p1, s1, c1), (p5, s5, c5) = share(sets, key, 0.01), share(sets, key, 0.05)
                lines.append(
                    f"| {world} | {len(sets)} x {a.draws} | {name} | {p1:.4f} ({c1}/{N}, ± {s1:.4f}) | "
                    f"{p5:.4f} ({c5}/{N}, ± {s5:.4f}) |"
                )
            for k, name in (("uni", "uniform"), ("con", "contrast")):
                cells = [share(sets, f"{k}{d:g}", MF.ALPHA) for d in DELTAS]
                txt = " | ".join(f"{p:.3f} ± {s:.3f}" for p, s, _ in cells)
                pw.append(f"| {world} | {name} | {txt} |")
            info.append(
                f"{world}: |bias| / prediction SD at the fit {np.mean([s['bias'] for s in sets]):.2f} "
                f"(mean over sets), pile-SD dof median {np.median([s['dof'] for s in sets]):.0f}, "
                f"wall {time.perf_counter() - t0:.0f} s"
            )
    text = [
        "# The mapped fit's verification test: size and power (stand-in piles)",
        "",
        __doc__.strip().split("\n\n")[1],
        "",
        "## Size",
        "",
        *lines,
        "",
        f"## Power of the new test at ALPHA = {MF.ALPHA} (share of p < ALPHA, cluster SE)",
        "",
        *pw,
        "",
        *[f"- {x}" for x in info],
        "",
        f"Command: `PYTHONPATH=. nice -n 10 python bench/verify_size.py --sets {a.sets} --draws {a.draws} "
        f"--seed {a.seed} --worlds {a.worlds} --slope {a.slope}`.",
    ]
    Path(a.out).write_text("\n".join(text) + "\n")
    print("\n".join(text))


if __name__ == "__main__":
    main()
