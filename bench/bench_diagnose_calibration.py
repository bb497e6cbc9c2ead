"""Benchmark: size, power and coverage of the diagnosis statistics (calib.validate.diagnose_conditions).

Two independent stand-in worlds with a known answer (calib.datasets.standin): "cliff" (tanh base response,
Gaussian noise with the DEM figures of the recorded worlds) and "resampled" (saturating response, noise
resampled from the recorded LIGGGHTS piles, t-distributed reading noise). Pure numpy, one core.

usage: nice -n 10 python bench/bench_diagnose_calibration.py [--out bench/diagnose_calibration.md]
           [--scale 1] [--boot 1000]
The committed table: --scale 0.6 --boot 500 (941 s on a loaded shared core) for the size sections; the
power and uncatalogued sections re-run after #13's goodness-of-fit change with --scale 0.3 --boot 500
--sections power,uncatalogued, one process per --kinds (763 / 787 s); its "Reading" section is by hand.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from calib.datasets import standin as SI
from calib.validate import diagnose as D

ALPHA = 0.01


BOOT = 1000


def run(kind, effect, strength, n, seed, curvature=True, bootstrap=None):
    bootstrap = BOOT if bootstrap is None else bootstrap
    rng = np.random.default_rng(seed)
    w = SI.world(kind)
    nz = SI.Noise(w)
    out = []
    for _ in range(n):
        cd, c, p, _t = SI.simulate(rng, kind, effect, strength, curvature=curvature, w=w, noise=nz)
        out.append(
            D.diagnose_conditions(
                cd, c, patterns=p, alpha=ALPHA, bootstrap=bootstrap, seed=int(rng.integers(1 << 30))
            )
        )
    return out


def se(p, n):
    return np.sqrt(max(p * (1 - p), 1e-12) / n)


def size_table(kind, n, seed, curvature=True):
    res = run(kind, None, 0.0, n, seed, curvature)
    P, A = {}, {}
    for r in res:
        P.setdefault("goodness of fit (base refit)", []).append(r["base"]["gof"]["p_value"])
        A.setdefault("goodness of fit (base refit)", []).append(r["base"]["gof"].get("p_analytic", np.nan))
        for e in r["effects"]:
            key = f"candidate {e['name']} ({'bounded' if SI.CANDIDATES[e['name']][1] else 'two-sided'})"
            P.setdefault(key, []).append(e["p_value"])
            A.setdefault(key, []).append(e.get("p_analytic", np.nan))
        for q in r["patterns"]:
            key = f"pattern {q['observable']} ~ {q['column']} ({q['kind']})"
            P.setdefault(key, []).append(q["p_value"])
        P.setdefault("any candidate significant (Holm)", []).append(
            0.0 if any(e["significant"] for e in r["effects"]) else 1.0
        )
        P.setdefault("'unexplained misfit' reported", []).append(0.0 if r["unexplained"] else 1.0)
    rows = []
    for k, v in P.items():
        v = np.asarray(v, float)
        a = np.asarray(A.get(k, [np.nan]), float)
        rows.append(
            (
                k,
                np.mean(v < ALPHA),
                se(np.mean(v < ALPHA), len(v)),
                np.mean(a < ALPHA) if np.isfinite(a).any() else np.nan,
                len(v),
            )
        )
    return rows


def power_cov(kind, strengths, n, seed):
    rows = []
    for s in strengths:
        res = run(kind, "sintering", s, n, seed)
        first = np.mean(
            [r["effects"][0]["name"] == "sintering" and r["effects"][0]["significant"] for r in res]
        )
        cov, old, est, eiv, unb = [], [], [], [], []
        for r in res:
            e = [x for x in r["effects"] if x["name"] == "sintering"][0]
            lo, hi = e["strength_ci"]
            cov.append(lo <= s <= hi)
            unb.append(not np.isfinite(hi - lo))
            lo, hi = e["strength_ci_gls"]
            old.append(lo <= s <= hi)
            est.append(e["strength_change"])
            eiv.append(e.get("strength_eiv", np.nan))
        explains = np.mean([r["effects"][0]["verdict"] == "explains the misfit" for r in res])
        # the goodness of fit after the best candidate when it is the true one (#13): its size
        after = [r for r in res if r["best"] == "sintering"]
        g_new = np.mean([r["gof_after"]["p_value"] < ALPHA for r in after]) if after else np.nan
        g_old = (
            np.mean([r["gof_after_exact_signature"]["p_value"] < ALPHA for r in after]) if after else np.nan
        )
        un_new = np.mean([bool(r["unexplained"]) for r in res])
        un_old = np.mean([r["gof_after_exact_signature"]["p_value"] < ALPHA for r in res])
        gof_size = (len(after), g_new, se(0.01, max(len(after), 1)), g_old, un_new, un_old)
        c, o = np.mean(cov), np.mean(old)
        rows.append(
            (
                s,
                first,
                se(first, n),
                c,
                se(c, n),
                o,
                se(o, n),
                np.mean(unb),
                np.mean(est),
                np.median(eiv),
                np.std(eiv),
                explains,
                n,
                gof_size,
            )
        )
    return rows


def uncatalogued(kind, effect, strength, n, seed):
    res = run(kind, effect, strength, n, seed)
    rep = np.mean([bool(r["unexplained"]) for r in res])
    rep_old = np.mean([r["gof_after_exact_signature"]["p_value"] < ALPHA for r in res])
    claim = np.mean([any(e["verdict"] == "explains the misfit" for e in r["effects"]) for r in res])
    sig = np.mean([any(e["significant"] for e in r["effects"]) for r in res])
    names = {}
    for r in res:
        for u in r["unexplained"]:
            for c in u["conditions"]:
                names[c] = names.get(c, 0) + 1
    top = ", ".join(f"{k} {v / n:.2f}" for k, v in sorted(names.items(), key=lambda x: -x[1])[:3])
    return rep, rep_old, claim, sig, top


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).with_name("diagnose_calibration.md")))
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every Monte Carlo size")
    ap.add_argument(
        "--boot", type=int, default=1000, help="bootstrap draws per test (p < 0.01 exact at 500, 1000)"
    )
    ap.add_argument(
        "--sections",
        default="size,linear,power,uncatalogued",
        help="comma-separated subset of size,linear,power,uncatalogued (the others are not run)",
    )
    ap.add_argument("--kinds", default="cliff,resampled", help="stand-in worlds to run")
    a = ap.parse_args()
    sections = set(a.sections.split(","))
    kinds = a.kinds.split(",")
    global BOOT
    BOOT = a.boot
    N = lambda x: max(int(x * a.scale), 20)
    t0 = time.perf_counter()
    L = [
        "# Calibration of the diagnosis statistics (size, power, coverage)",
        "",
        "Generated by `bench/bench_diagnose_calibration.py` (numpy only, one core). Worlds: "
        "`calib.datasets.standin` -- *cliff* (tanh base response, 6 conditions x 4 measured piles, "
        "K = 2 model "
        "piles, Gaussian noise with the recorded DEM figures: angle SD 2.8 deg, height 5 %, "
        "correlation 0.18) and "
        "*resampled* (saturating response, 7 conditions x 3 piles, K = 3, noise resampled from the recorded "
        "LIGGGHTS piles' residual vectors, t5 reading noise). The calibration is off (theta 1.04 vs 1.00; "
        "0.55 vs 0.50), so every set needs a base refit. p values: parametric bootstrap of the "
        f"covariance estimation ({BOOT} draws), after a Gauss-Newton base refit on the per-condition "
        "quadratic. "
        f"alpha = 0.01. Monte Carlo sizes x {a.scale:g}.",
        "",
    ]
    for kind in kinds if "size" in sections else ():
        n = N(1200)
        rows = size_table(kind, n, 11 if kind == "cliff" else 12)
        L += [
            f"## Size under the null: {kind} ({n} sets)",
            "",
            "| test | rejection rate at 0.01 (bootstrap) | SE | analytic F reference |",
            "|---|---|---|---|",
        ]
        L += [
            f"| {k} | {p:.4f} | {s:.4f} | {'' if not np.isfinite(q) else f'{q:.4f}'} |"
            for k, p, s, q, _ in rows
        ]
        L.append("")
    if "linear" in sections:
        n = N(600)
        rows = size_table("cliff", n, 13, curvature=False)
        L += [
            f"## Linearisation: cliff world, secant signatures without the Gauss-Newton refit ({n} sets)",
            "",
            "| test | rejection rate at 0.01 | SE |",
            "|---|---|---|",
        ]
        L += [f"| {k} | {p:.4f} | {s:.4f} |" for k, p, s, q, _ in rows if not k.startswith("pattern")]
        L.append("")
    for kind in kinds if "power" in sections else ():
        n = N(400)
        rows = power_cov(kind, (0.0, 0.05, 0.1, 0.2, 0.3), n, 21)
        L += [
            f"## Power and coverage: sintering-like effect, {kind} ({n} sets per strength)",
            "",
            "Interval: test inversion with the signature's own noise from the probe replicates, "
            "bootstrap critical value (gls.strength_interval); *before*: the GLS interval with the "
            "signature taken as exact, on the same sets. Estimate: GLS (attenuated) and the "
            "errors-in-variables profile estimate (median, SD).",
            "",
            "| strength | ranked first and significant | SE | 90 % interval covers truth | SE "
            "| before (#13) | SE | unbounded | GLS mean estimate | EIV median estimate | SD "
            "| 'explains the misfit' |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        L += [
            f"| {s:g} | {p:.3f} | {e:.3f} | {c:.3f} | {ce:.3f} | {o:.3f} | {oe:.3f} | {u:.3f} "
            f"| {m:.4f} | {me:.4f} | {sd:.4f} | {x:.3f} |"
            for s, p, e, c, ce, o, oe, u, m, me, sd, x, _, _g in rows
        ]
        L += [
            "",
            "Goodness of fit after the best candidate when it is the true one (#13): rejection rate at "
            "0.01 among the sets where sintering is the best significant candidate (its size; SE at "
            "nominal 0.01), with the errors-in-variables covariance V + a^2 S_s at the fitted strength "
            "(bootstrap reference that also redraws S_s) and *before*, the signature taken as exact, on "
            "the same sets; and the share of all sets reported as 'unexplained misfit'.",
            "",
            "| strength | sets with sintering best | GOF after rejects | SE at 0.01 | before (#13) "
            "| 'unexplained' reported | before |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            nb, gn, gse, go, un, uo = r[-1]
            fmt = lambda v: "" if not np.isfinite(v) else f"{v:.3f}"
            gse = gse if nb else np.nan
            L.append(f"| {r[0]:g} | {nb} | {fmt(gn)} | {fmt(gse)} | {fmt(go)} | {un:.3f} | {uo:.3f} |")
        L.append("")
    if "uncatalogued" in sections:
        L += [
            "## Effects the catalogue lacks",
            "",
            "| world | effect (not a candidate) | sets | 'unexplained misfit' (p < 0.01) | before (#13) "
            "| a catalogued effect claimed to explain it | some candidate significant "
            "| conditions named (share of sets) |",
            "|---|---|---|---|---|---|---|---|",
        ]
    for kind in kinds if "uncatalogued" in sections else ():
        for eff, s in (("u_shape", 8.0), ("humid_friction", 6.0)):
            n = N(150)
            rep, rep_old, claim, sig, top = uncatalogued(kind, eff, s, n, 31)
            L.append(
                f"| {kind} | {eff} {s:g} deg | {n} | {rep:.3f} | {rep_old:.3f} | {claim:.3f} | {sig:.3f} "
                f"| {top} |"
            )
    L += ["", f"Wall time {time.perf_counter() - t0:.0f} s."]
    Path(a.out).write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
