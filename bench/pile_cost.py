"""CPU-seconds per pile today against the fast numerics, and the angle distribution of both; writes
bench/pile_cost.md (real LIGGGHTS piles, never a mock).

Two settings of the same preset study, on the same fresh seeds (base BASE_SEED, replicate i):
- today: timestep_fraction 0.2, neighbour skin 0.5 grain diameters (the deck every recorded run has);
- skin:  [numerics] neighbor_skin_diameters = 0.2 alone (no force changes: which pairs are tested);
- fast:  timestep_fraction 0.3 and the skin 0.2.
Each pile runs in a fresh cache folder, one at a time; its CPU time is the user+sys of the mpirun process
and its LIGGGHTS child (getrusage of the waited children around run_pile; mpirun's own start-up is
measured once and reported). Piles are appended to bench/pile_cost.jsonl as they finish (--resume keeps
the piles already there); the settings alternate pile by pile and the presets interleave, so a cut-short
run stays balanced.

Run: nice -n 10 python bench/pile_cost.py [--tiny 30] [--small 8] [--settings today,skin,fast]
(about 15 + 25 CPU-minutes); 30 small piles per setting: --small 30 (about 60 CPU-minutes more);
--resume adds to the piles in pile_cost.jsonl, --report-only rewrites the .md from them.
The recorded run: --tiny 30 --small 8 (cut at 20 tiny and 5 small per setting by the deadline), then
--resume --settings today,skin --tiny 30 --small 0.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import cpu_model, loadavg  # bench/machine.py
from scipy import stats

HERE = Path(__file__).resolve().parent
JSONL = HERE / "pile_cost.jsonl"
REPORT = HERE / "pile_cost.md"
BASE_SEED = 32452843  # a prime no recorded run uses: fresh piles
SETTINGS = {
    "today": {"timestep_fraction": 0.2, "skin": None},
    "skin": {"timestep_fraction": 0.2, "skin": 0.2},
    "fast": {"timestep_fraction": 0.3, "skin": 0.2},
}
RESPONSES = ("sector_mean_deg", "mean_deg", "mass_kept_g", "height_mm")


def study_text(preset: str, setting: str) -> str:
    """The preset's study.toml with the setting's time-step fraction and neighbour skin."""
    from calib.model.presets import study_text as preset_text

    s = SETTINGS[setting]
    text = preset_text(preset, name=f"pilecost-{preset}-{setting}")
    text, n = re.subn(
        r"^timestep_fraction = [0-9.]+", f"timestep_fraction = {s['timestep_fraction']}", text, flags=re.M
    )
    assert n == 1, "the preset's study text has no timestep_fraction line"
    text = re.sub(r"^\[numerics\][^\[]*", "", text, flags=re.M)
    if s["skin"] is not None:
        text += f"\n[numerics]\nneighbor_skin_diameters = {s['skin']}\n"
    return text


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def mpirun_overhead_s() -> float:
    """CPU of `mpirun -np 1 liggghts` on an empty deck: the fixed start-up inside every pile's figure."""
    from calib.sim.runner import launch

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "in.deck").write_text("units si\n")
        c0 = children_cpu()
        launch(Path(tmp), 1, 60.0)  # the one place LIGGGHTS starts
        return children_cpu() - c0


def run_one(preset: str, setting: str, i: int, work: Path) -> dict:
    from calib.model.study import load
    from calib.sim.runner import run_pile
    from calib.sim.spec import make_spec

    folder = work / f"{preset}-{setting}"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "study.toml").write_text(study_text(preset, setting))
    spec = make_spec(load(folder / "study.toml"), seed=BASE_SEED, replicate=i)
    c0, t0 = children_cpu(), time.perf_counter()
    res = run_pile(spec, folder / "runs")
    cpu = children_cpu() - c0
    obs = res.observables
    return {
        "preset": preset,
        "setting": setting,
        "replicate": i,
        "seed": spec.seed,
        "status": res.status,
        "reason": res.reason,
        "cached": res.cached,
        "cpu_s": cpu,
        "wall_s": time.perf_counter() - t0,
        "steps": res.steps,
        "dt": spec.sim["dt"],
        "load": loadavg(),
        **{k: obs.get(k, math.nan) for k in (*RESPONSES, "n_kept", "n_inserted")},
    }


def collect(counts: dict, work: Path, settings: tuple[str, ...]) -> None:
    done = {(r["preset"], r["setting"], r["replicate"]) for r in read_rows()}
    # both presets interleaved by progress (a cut-short run has some of each)
    plan = sorted(((i + 0.5) / n, preset, i) for preset, n in counts.items() for i in range(n))
    for _, preset, i in plan:
        if True:
            k = i % len(settings)
            order = settings[k:] + settings[:k]
            for setting in order:
                if (preset, setting, i) in done:
                    continue
                row = run_one(preset, setting, i, work)
                with JSONL.open("a") as f:
                    f.write(json.dumps(row) + "\n")
                print(f"{preset} {setting} {i}: {row['status']} cpu {row['cpu_s']:.1f} s", file=sys.stderr)


def read_rows() -> list[dict]:
    if not JSONL.is_file():
        return []
    return [json.loads(ln) for ln in JSONL.read_text().splitlines() if ln.strip()]


def compare(a: np.ndarray, b: np.ndarray) -> dict:
    """fast minus today: difference of means with its Welch 95 % CI, Welch t and Kolmogorov-Smirnov p."""
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    diff = b.mean() - a.mean()
    q = stats.t.ppf(0.975, dof)
    return {
        "diff": diff,
        "lo": diff - q * se,
        "hi": diff + q * se,
        "t_p": stats.ttest_ind(b, a, equal_var=False).pvalue,
        "ks_p": stats.ks_2samp(b, a).pvalue,
    }


def preset_section(preset: str, rows: list[dict]) -> list[str]:
    by = {
        s: [r for r in rows if r["preset"] == preset and r["setting"] == s and not r["cached"]]
        for s in SETTINGS
    }
    by = {s: v for s, v in by.items() if v}
    ok = {s: [r for r in v if r["status"] == "ok"] for s, v in by.items()}
    if "today" not in ok or len(ok) < 2:
        return [f"## {preset}: no measured piles of two settings yet", ""]
    cpu = {s: np.array([r["cpu_s"] for r in v]) for s, v in by.items()}
    out = [f"## {preset} preset", ""]
    for s, v in by.items():
        bad = [f"{r['status']} ({r['reason'][:60]})" for r in v if r["status"] != "ok"]
        out.append(f"- {s}: {len(v)} piles, {len(ok[s])} ok" + (f"; others: {', '.join(bad)}" if bad else ""))
    out += [
        "",
        "| setting | piles | median CPU-s | IQR CPU-s | mean CPU-s (SE) | median steps | today / setting "
        "(median CPU-s, bootstrap 95 % CI) |",
        "|---|---|---|---|---|---|---|",
    ]
    for s, c in cpu.items():
        se = c.std(ddof=1) / math.sqrt(len(c)) if len(c) > 1 else math.nan
        q1, q3 = np.percentile(c, [25, 75])
        steps = np.median([r["steps"] for r in by[s]])
        out.append(
            f"| {s} | {len(c)} | {np.median(c):.1f} | {q1:.1f}-{q3:.1f} | {c.mean():.1f} ({se:.1f}) "
            f"| {steps:.0f} | {_ratio(cpu['today'], c)} |"
        )
    for s in ok:
        if s != "today":
            out += _shift_table(s, ok["today"], ok[s])
    return [*out, ""]


def _ratio(today: np.ndarray, other: np.ndarray) -> str:
    """Median CPU-s today over the setting's, with a bootstrap 95 % CI (4,000 resamples)."""
    rng = np.random.default_rng(1)
    boot = [
        np.median(rng.choice(today, len(today))) / np.median(rng.choice(other, len(other)))
        for _ in range(4000)
    ]
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return f"**{np.median(today) / np.median(other):.2f}x** ({lo:.2f}-{hi:.2f})"


def _shift_table(setting: str, today: list[dict], other: list[dict]) -> list[str]:
    out = [
        "",
        f"{setting} minus today ({len(other)} and {len(today)} ok piles): Welch 95 % CI of the difference of "
        "means, Welch t and two-sample Kolmogorov-Smirnov p.",
        "",
        f"| response | today mean (SD) | {setting} mean (SD) | difference | 95 % CI | Welch p | KS p |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in RESPONSES:
        a = np.array([r[k] for r in today], dtype=float)
        b = np.array([r[k] for r in other], dtype=float)
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if len(a) < 2 or len(b) < 2:
            continue
        c = compare(a, b)
        out.append(
            f"| {k} | {a.mean():.2f} ({a.std(ddof=1):.2f}) | {b.mean():.2f} ({b.std(ddof=1):.2f}) "
            f"| {c['diff']:+.2f} | {c['lo']:+.2f} .. {c['hi']:+.2f} | {c['t_p']:.3f} | {c['ks_p']:.3f} |"
        )
    return out


def report(overhead: float | None) -> None:
    rows = read_rows()
    lines = [
        "# Cost per pile: today's numerics against cheaper ones",
        "",
        "Written by `nice -n 10 python bench/pile_cost.py` (real LIGGGHTS piles, one at a time). "
        f"Machine: {cpu_model()}, "
        "shared with other work (load average 4-13 on 2 cores, per pile in pile_cost.jsonl); scipy's KS "
        "falls back to its asymptotic p where the exact one fails. CPU-s are "
        "user+sys, yet a loaded machine inflates them (a small pile of today's deck: 5.2e-4 CPU-s per step "
        "at load 4, 7.3e-4 at load 12); the settings alternate pile by pile, so all see the same load.",
        "",
        "Settings: today = timestep_fraction 0.2 and neighbour skin 0.5 d; skin = "
        "`[numerics] neighbor_skin_diameters = 0.2` alone; fast = timestep_fraction 0.3 and that skin. "
        "Same seeds in every setting (base "
        f"{BASE_SEED}, replicate i), fresh cache folders.",
        "",
    ]
    if overhead is not None:
        lines += [
            f"mpirun + LIGGGHTS start-up on an empty deck: {overhead:.2f} CPU-s (inside every figure).",
            "",
        ]
    for preset in ("tiny", "small"):
        lines += preset_section(preset, rows)
    REPORT.write_text("\n".join(lines).rstrip() + "\n" + NOTES)


NOTES = """
## What this run found (2026-12-20, counts as in the tables above)

- **No setting reaches 1.5x at a distribution shown unchanged.** Nothing changes in the presets; the
  `[numerics] neighbor_skin_diameters` field is there for a study that wants it.
- fast (timestep_fraction 0.3 + skin 0.2 d): small piles 1.86x fewer median CPU-s (5 + 5 piles, CI 1.58-2.07),
  tiny 1.50x (median of the 20 same-seed pairs run side by side; 1.48x ratio of medians). Angles show no
  shift (tiny sector_mean_deg +0.90 deg, CI -0.42 .. +2.22; small +1.08, CI -2.95 .. +5.11), but the tiny
  piles come out lower: height_mm -0.62 mm (CI -1.19 .. -0.05, Welch p 0.035; -0.95 mm, p 0.004 against
  the 20 today piles run beside them) and mass_kept_g -0.05 g (p 0.05). The larger step changes the
  physics (damping per step, the epsd2 rolling spring): not shipped.
- skin alone (0.2 d, no force changes): tiny 1.17x (the 10 same-seed pairs run side by side; 1.09x against
  today piles run an hour earlier at a higher load), no shift in any response (30 + 30 piles: sector_mean_deg
  +0.21 deg, CI -1.33 .. +1.74; height -0.28 mm, CI -0.75 .. +0.19). Far from 1.5x on its own.
- CPU figures of piles run at different times are not comparable here (the load went from 13 to 6 during the
  run and tiny today piles fell from 11 to 9 CPU-s); the ratios above pair piles run side by side.
- Not run for lack of CPU before the deadline: small piles of the skin setting, 30 small per setting
  (`--small 30`), and a time-step fraction between (0.25 with the skin: about 1.5x if the step scales).

## Where a pile's CPU goes (profile of today's deck)

LIGGGHTS' timing breakdown (log.liggghts, summed over a pile's `run` commands; one small pile, seed
15485863, X at the preset's values, 1,860 grains, 115,762 steps):

| phase | steps | share of loop time | Pair | Neigh | Comm | Output | Other (fixes: mesh walls, integration) |
|---|---|---|---|---|---|---|---|
| fill (outlet closed) | 35,436 | 46 % | 64 % | 0.7 % | 0.1 % | 0.2 % | 35 % |
| discharge + settle | 80,325 | 54 % | 61 % | 1.7 % | 0.1 % | 0.1 % | 37 % |

Tiny pile (480 grains): Pair 46-48 %, Neigh < 1 %, Output 0.13-0.15 %, Other 52 % per chunk.
What that says about each lever:
- thermo / `fix print` / dumps: Output is at most 0.2 %; the runner needs series.txt (discharge time), the
  SNOWCAL check lines and the final dumps, and nothing else is written: no lever.
- `neigh_modify` every/delay/check and binning: Neigh is at most 1.7 %; 1-96 list builds per chunk: no lever
  on its own.
- the neighbour skin: 0.5 d makes every pair and wall neighbour list reach 1.5 d past contact, and Pair is
  61-64 % of the time (the contact law is hertz + sjkr + epsd2, off LIGGGHTS' whitelist: the unoptimised
  template). Same deck, skin only (one pile each, same seed): fill + one chunk of the small pile 24.8 -> 20.0
  CPU-s at 0.2 d (1.24x); tiny pile 1.43e-4 -> 1.15e-4 CPU-s per step at 0.2 d (1.24x), 1.21e-4 at 0.1 d
  (more list builds eat the gain). The skin changes no force: it decides which pairs are tested.
- the time step: 0.2 -> 0.3 of the Rayleigh step (the study's own limit, DT_FRACTION_LIMIT) is 1.5x fewer
  steps for the same simulated seconds; with the skin 0.2 d the larger step costs more list builds per step.
- the settle/stop rule: the check every 0.04 s stops the small pile one chunk after the last grain left the
  platform (on-platform count 1,198 -> 1,197 over the last two chunks, settled at 0.98 s; min_time_s 0.6 s
  does not bind, on tiny neither): at most one chunk (about 2 % of a pile) to gain. Left as it is.
- the fill: the bed in the closed funnel is at rest (kinetic energy < 1e-10 J) from 0.23 s of the 0.30 s
  fill_time_s of the small preset: about 10 % of a small pile runs on a resting bed. fill_time_s is a study
  value that sets the state at release (a physics choice); not changed here, a candidate (0.24 s) for a
  study of its own.
- `run` chunks: 12-19 per pile, each re-neighbours once: included in the Neigh share above.
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", type=int, default=30, help="tiny piles per setting")
    ap.add_argument("--small", type=int, default=8, help="small piles per setting (30 for the full count)")
    ap.add_argument("--work", type=Path, default=None, help="cache folder (default: a new temporary one)")
    ap.add_argument(
        "--settings", default="today,skin,fast", help="comma-separated, of " + ", ".join(SETTINGS)
    )
    ap.add_argument("--resume", action="store_true", help="keep the piles already in pile_cost.jsonl")
    ap.add_argument("--report-only", action="store_true", help="rewrite the .md from pile_cost.jsonl")
    args = ap.parse_args()
    if args.report_only:
        report(mpirun_overhead_s())
        return
    if not args.resume:
        JSONL.unlink(missing_ok=True)
    work = args.work or Path(tempfile.mkdtemp(prefix="pilecost-"))
    overhead = mpirun_overhead_s()
    collect({"tiny": args.tiny, "small": args.small}, work, tuple(args.settings.split(",")))
    report(overhead)


if __name__ == "__main__":
    main()
