"""Size and power of the condition-level diagnosis (diagnose_conditions) on three generators.

Generators: the package's two stand-ins (calib.datasets.standin "cliff" and "resampled";
calib.datasets.worlds "cliff" made into a diagnosis set here) and one written here, independently of
them: 6 conditions with unequal measured piles (1-4), three correlated observables (two flank angles and
a height, Student-t pile noise), conditions the base model ignores (so they share model piles: shared
predictions), a base response read only through the platform.
Rates at alpha 1 % and 5 %: the fit test (base gof), the pattern tests (any pattern at Holm p < alpha),
any candidate significant, "unexplained" (the overall test after the best), and patterns_unexplained.
Scenarios: null; null with stated SDs understated 1.5x (one measured pile per condition); power with a
humidity-type pattern no candidate reads.

  nice -n 10 python bench/diagnose_size.py --reps 300 --boot 500   # writes bench/diagnose_size.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import time
from pathlib import Path

import numpy as np

from calib.datasets import standin as SI
from calib.datasets import worlds as W
from calib.stats import gls as G
from calib.validate import diagnose as D

OUT = Path(__file__).with_name("diagnose_size.md")


# ---- generator 1 and 2: the package's stand-ins ------------------------------------------------------


def standin_set(kind):
    w = SI.world(kind)
    nz = SI.Noise(w)

    def make(rng, scenario):
        eff, a = {"null": (None, 0.0), "pattern": ("humid_friction", 6.0)}[scenario]
        cd, cands, pats, _ = SI.simulate(rng, kind, eff, a, w=w, noise=nz)
        return cd, cands, pats

    return make


def worlds_cliff_set():
    """calib.datasets.worlds.cliff as a diagnosis set: 4 temperatures, angle and height, X0 the free base
    parameter, sintering's slope the candidate (signature by finite difference of the mean)."""
    w = W.cliff()
    cond = w.conditions
    T = cond[:, 0]

    def make(rng, scenario, n=3, K=2, understate=1.0):
        truth = np.array([1.7e5, 0.0])
        model = np.array([1.62e5, 0.0])
        mu = w.mean(truth, cond)
        if scenario == "pattern":
            mu = mu + np.column_stack([5.0 * ((T + 10) ** 2 - 40) / 40, 0 * T])  # a U in T, not catalogued
        y = np.vstack([w.pile_noise(rng, mu) for _ in range(n)])  # (n C, 2) row-major by replicate
        g = np.tile(np.arange(len(T)), n)
        f0 = w.mean(model, cond)
        reps = np.stack([w.pile_noise(rng, f0) for _ in range(K)], axis=2)  # (C, 2, K)
        h = np.array([2e3, 1e-3])
        J = ((w.mean(model + [h[0], 0], cond) - f0) / h[0])[:, :, None]
        s = (w.mean(model + [0, h[1]], cond) - f0) / h[1]
        sd = np.array([2.5, 0.25]) / understate
        cd, _ = G.from_rows(
            y,
            reps.mean(2)[g],
            g,
            J[g],
            dem_reps=reps[g],
            sd_rows=np.tile(sd, (len(y), 1)) if n == 1 else None,
        )
        cands = {"sintering": {"s": s, "nested": True, "bounded": True, "shift": None}}
        pats = G.pattern_columns({"temperature_c": T.tolist()}, len(T), 2, w.observables)
        return cd, cands, pats

    return make


# ---- generator 3: written here ---------------------------------------------------------------------

TEMP = np.array([-18.0, -12, -6, -2, -12, -6])
PLAT = np.array([7.0, 7, 7, 7, 9, 9])
HUM = np.array([40.0, 70, 55, 30, 65, 45])
N_C = np.array([3, 1, 2, 4, 2, 3])  # unequal measured piles per condition


def _base(theta, P):
    ang = 29.0 + 9.0 * np.tanh(theta) + 0.6 * (P - 7.0)
    return np.column_stack([ang - 0.4, ang + 0.4, 2.4 + 0.06 * (ang - 30) + 0.1 * (P - 7)])


def _pile(rng, mean, scale):
    """Pile noise: Student t (6 dof), a common factor shared by the three observables of one pile."""
    t = rng.standard_t(6, (len(mean), 4)) / np.sqrt(1.5)
    e = np.column_stack(
        [0.7 * t[:, 0] + 0.71 * t[:, 1], 0.7 * t[:, 0] + 0.71 * t[:, 2], 0.5 * t[:, 0] + 0.87 * t[:, 3]]
    )
    return mean + e * scale


def own_set(rng, scenario, understate=1.0, one_pile=False):
    theta_true, theta_model, K = 0.32, 0.30, 3
    mu = _base(theta_true, PLAT)
    if scenario == "pattern":
        mu[:, :2] += 3.0 * ((HUM - 50.0) / 15.0)[:, None]
    n_c = np.ones_like(N_C) if one_pile else N_C
    g = np.repeat(np.arange(len(TEMP)), n_c)
    sd_meas = np.array([1.8, 1.8, 0.15])
    y = _pile(rng, mu[g], sd_meas)
    f0 = _base(theta_model, PLAT)
    # conditions that differ only in what the base ignores (T, humidity) share the same model piles
    spec = {p: _pile(rng, np.repeat(f0[[i]], K, 0), np.array([2.5, 2.5, 0.12])) for i, p in enumerate(PLAT)}
    reps = np.stack([spec[p].T for p in PLAT])  # (C, 3, K)
    h = 0.05
    J = ((_base(theta_model + h, PLAT) - f0) / h)[:, :, None]
    sint = np.column_stack([0.25 * (TEMP + 10), 0.25 * (TEMP + 10), 0.01 * (TEMP + 10)])
    memb = np.column_stack([0.8 * (PLAT - 8), 0.8 * (PLAT - 8), -0.02 + 0 * PLAT])
    sd_rows = np.tile(sd_meas / understate, (len(y), 1)) if one_pile else None
    cd, _ = G.from_rows(y, reps.mean(2)[g], g, J[g], dem_reps=reps[g], sd_rows=sd_rows)
    cands = {
        "sintering": {"s": sint, "nested": True, "bounded": True, "shift": None},
        "membrane": {"s": memb, "nested": True, "bounded": False, "shift": None},
    }
    obs = ["angle_left_deg", "angle_right_deg", "height_mm"]
    pats = G.pattern_columns(
        {"temperature_c": TEMP.tolist(), "humidity_pct": HUM.tolist(), "platform_diameter_mm": PLAT.tolist()},
        len(TEMP),
        3,
        obs,
    )
    return cd, cands, pats


# ---- the rates -------------------------------------------------------------------------------------


def decisions(res, alpha):
    gof = res["base"]["gof"]["p_value"]
    return {
        "fit test": bool(np.isfinite(gof) and gof < alpha),
        "pattern tests": any(p["p_adjusted"] < alpha for p in res["patterns"]),
        "any candidate": any(
            e["nested"] and e["distinguishable"] and np.isfinite(e["p_holm"]) and e["p_holm"] < alpha
            for e in res["effects"]
        ),
        "unexplained": bool(np.isfinite(res["gof_after"]["p_value"]) and res["gof_after"]["p_value"] < alpha),
    }


def run(make, reps, boot, seed):
    rng = np.random.default_rng(seed)
    hits = {a: {} for a in (0.01, 0.05)}
    for _ in range(reps):
        cd, cands, pats = make(rng)
        res = D.diagnose_conditions(cd, cands, patterns=pats, bootstrap=boot, seed=int(rng.integers(1 << 30)))
        for a in hits:
            for k, v in decisions(res, a).items():
                hits[a][k] = hits[a].get(k, 0) + int(v)
    return hits


def given_best(kind, reps, boot, seed, strength=0.1):
    """A true single effect (sintering): how often another candidate looks still needed given the best,
    with the best's signature noise (now) and with its signature taken as exact (before)."""
    rng = np.random.default_rng(seed)
    w = SI.world(kind)
    nz = SI.Noise(w)
    found, cnt = 0, {"with noise": [0, 0], "exact": [0, 0]}
    for _ in range(reps):
        cd, c, p, _ = SI.simulate(rng, kind, "sintering", strength, w=w, noise=nz)
        sd = int(rng.integers(1 << 30))
        r = D.diagnose_conditions(cd, c, patterns=p, bootstrap=boot, seed=sd)
        if r["best"] != "sintering":
            continue
        found += 1
        ce = {k: {**v, "s_reps": None} for k, v in c.items()}
        for lab, res in (
            ("with noise", r),
            ("exact", D.diagnose_conditions(cd, ce, patterns=p, bootstrap=boot, seed=sd)),
        ):
            ps = (
                [e.get("p_given_best", np.nan) for e in res["effects"][1:]]
                if res["best"] == "sintering"
                else []
            )
            for j, al in enumerate((0.01, 0.05)):
                cnt[lab][j] += int(any(np.isfinite(q) and q < al for q in ps))
    return found, cnt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--given-best", type=int, default=0, help="only the given-best section: this many sets")
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--boot", type=int, default=500)
    ap.add_argument("--seed", type=int, default=20261220)
    ap.add_argument("--rows", default="", help="only these rows of the table (comma-separated indices)")
    ap.add_argument("--out", default=str(OUT), help="the table's file (with --rows: printed only)")
    a = ap.parse_args()
    if a.given_best:
        lines = [
            "",
            "## Still needed given the best, with a true single effect (sintering 0.1)",
            "",
            f"{dt.date.today().isoformat()}; `nice -n 10 python bench/diagnose_size.py "
            f"--given-best {a.given_best} --boot {a.boot} --seed {a.seed}`; sets where sintering is the "
            "best; rate of any other candidate at Holm p < alpha given it (count/sets, Monte Carlo SE).",
            "",
            "| stand-in | sets (best = sintering) | signature | alpha 0.01 | alpha 0.05 |",
            "|---|---|---|---|---|",
        ]
        for i, kind in enumerate(("cliff", "resampled")):
            found, cnt = given_best(kind, a.given_best, a.boot, a.seed + 100 + i)
            for lab, v in cnt.items():
                rate = [x / max(found, 1) for x in v]
                cells = [
                    f"{x} = {100 * r:.1f} % ({100 * np.sqrt(r * (1 - r) / max(found, 1)):.1f})"
                    for x, r in zip(v, rate)
                ]
                lines.append(f"| {kind} | {a.given_best} ({found}) | {lab} | " + " | ".join(cells) + " |")
        with OUT.open("a") as fh:
            fh.write("\n".join(lines) + "\n")
        return
    wc = worlds_cliff_set()
    gens = [
        ("standin cliff", "null", standin_set("cliff")),
        ("standin resampled", "null", standin_set("resampled")),
        ("worlds cliff", "null", wc),
        ("worlds cliff, 1 pile, SD stated 1.5x small", "null", lambda r, s: wc(r, s, n=1, understate=1.5)),
        ("own (6 cond., 1-4 piles, 3 obs, shared piles)", "null", own_set),
        ("own, 1 pile, SD stated 1.5x small", "null", lambda r, s: own_set(r, s, 1.5, True)),
        ("standin cliff", "pattern", standin_set("cliff")),
        ("standin resampled", "pattern", standin_set("resampled")),
        ("worlds cliff", "pattern", wc),
        ("own (6 cond., 1-4 piles, 3 obs, shared piles)", "pattern", own_set),
        ("worlds cliff, 1 pile, SD stated right", "null", lambda r, s: wc(r, s, n=1, understate=1.0)),
        ("own, 1 pile, SD stated right", "null", lambda r, s: own_set(r, s, 1.0, True)),
        ("own, 1 pile, SD stated right", "pattern", lambda r, s: own_set(r, s, 1.0, True)),
    ]
    t0 = time.time()
    lines = [
        "# Size and power of the condition-level diagnosis (bench/diagnose_size.py)",
        "",
        f"{dt.date.today().isoformat()}; `nice -n 10 python bench/diagnose_size.py --reps {a.reps} "
        f"--boot {a.boot} --seed {a.seed}`; {a.reps} sets per row, bootstrap B = {a.boot} (redrawn with "
        "10 B where fewer than 10 draws reach the observed value, then the calibrated analytic tail). "
        "Rate: count/reps "
        "(Monte Carlo SE). null rows are sizes (targets at 1 %: <= 1.5 %, at 5 %: <= 6.5 %; "
        "understated SD <= 2 %); pattern rows are power (a pattern no candidate reads: humidity, "
        "or a U in T).",
        "",
        "| generator | scenario | alpha | fit test | pattern tests | any candidate | unexplained |",
        "|---|---|---|---|---|---|---|",
    ]
    only = {int(x) for x in a.rows.split(",") if x.strip()}
    for i, (name, scen, make) in enumerate(gens):
        if only and i not in only:
            continue
        hits = run(lambda r, mk=make, sc=scen: mk(r, sc), a.reps, a.boot, a.seed + i)
        for al, h in hits.items():
            cells = []
            for k in ("fit test", "pattern tests", "any candidate", "unexplained"):
                c = h.get(k, 0)
                p = c / a.reps
                cells.append(f"{c} = {100 * p:.1f} % ({100 * np.sqrt(max(p * (1 - p), 1e-12) / a.reps):.1f})")
            lines.append(f"| {name} | {scen} | {al:g} | " + " | ".join(cells) + " |")
        print(lines[-2] + "\n" + lines[-1], flush=True)
    lines += ["", f"wall {time.time() - t0:.0f} s"]
    if not only:
        Path(a.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
