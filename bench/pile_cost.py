"""CPU-seconds per pile today against cheaper numerics, and the angle distribution of each; writes
bench/pile_cost.md (real LIGGGHTS piles, never a mock).

Settings of the same preset study, on the same fresh seeds (base BASE_SEED, replicate i):
- today:  timestep_fraction 0.2, neighbour skin 0.5 grain diameters, 64-gon walls (every recorded run);
- skin:   [numerics] neighbor_skin_diameters = 0.2 alone (no force changes: which pairs are tested);
- fast:   timestep_fraction 0.3 and the skin 0.2;
- walls:  [numerics] wall_segments = 24 alone (platform and funnel 24-gons of the 64-gon's area);
- lean:   the skin 0.2 and wall_segments 24;  lean32: the skin 0.2 and wall_segments 32.
Round 1 (rows without "round") ran today, skin, fast; round 2 today, walls, lean, lean32 (its today piles
came out bit for bit those of round 1: same seeds, same keys). Each pile runs in a fresh cache folder, one
at a time; its CPU time is the user+sys of the mpirun process and its LIGGGHTS child (getrusage of the
waited children around run_pile; mpirun's own start-up is measured once and reported). Piles are appended
to bench/pile_cost.jsonl as they finish (--resume keeps the piles already there); the settings alternate
pile by pile and the presets interleave, so a cut-short run stays balanced.

Run: nice -n 10 python bench/pile_cost.py --resume [--tiny 30] [--small 8] [--settings today,lean,walls:10]
(a setting NAME:N runs only replicates below N); without --resume the .jsonl starts afresh.
--report-only rewrites the .md from the .jsonl. The recorded runs: round 1 --tiny 30 --small 8 (cut at
20 tiny and 5 small per setting by the deadline), then --resume --settings today,skin --tiny 30 --small 0;
round 2 --resume --tiny 30 --small 0 --settings today,lean,walls:10, then --tiny 0 --small 5
--settings today,lean, then --tiny 30 --small 0 --settings today,walls,lean32:20.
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
    "today": {"timestep_fraction": 0.2, "skin": None, "segments": None},
    "skin": {"timestep_fraction": 0.2, "skin": 0.2, "segments": None},
    "fast": {"timestep_fraction": 0.3, "skin": 0.2, "segments": None},
    "walls": {"timestep_fraction": 0.2, "skin": None, "segments": 24},
    "lean": {"timestep_fraction": 0.2, "skin": 0.2, "segments": 24},
    "lean32": {"timestep_fraction": 0.2, "skin": 0.2, "segments": 32},
}
ROUND = 2  # round 1 (rows without a "round"): today, skin, fast; round 2: today, walls, lean, lean32;
# round 3 (--round 3): today, lean32 and walls again side by side, for their CPU ratio alone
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
    numerics = {"neighbor_skin_diameters": s["skin"], "wall_segments": s["segments"]}
    numerics = {k: v for k, v in numerics.items() if v is not None}
    if numerics:
        text += "\n[numerics]\n" + "".join(f"{k} = {v}\n" for k, v in numerics.items())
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
        "round": ROUND,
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


def collect(counts: dict, work: Path, settings: tuple[str, ...], caps: dict) -> None:
    """Run the plan; `caps` limits a setting to its first n replicates (walls:10)."""
    done = {(r["preset"], r["setting"], r["replicate"]) for r in read_rows() if r.get("round", 1) == ROUND}
    # both presets interleaved by progress (a cut-short run has some of each)
    plan = sorted(((i + 0.5) / n, preset, i) for preset, n in counts.items() for i in range(n))
    for _, preset, i in plan:
        if True:
            k = i % len(settings)
            order = settings[k:] + settings[:k]
            for setting in order:
                if (preset, setting, i) in done or i >= caps.get(setting, i + 1):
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


def preset_section(preset: str, rows: list[dict], title: str) -> list[str]:
    """One preset's CPU table and shift tables, every setting against today's piles of the same round."""
    by = {
        s: [r for r in rows if r["preset"] == preset and r["setting"] == s and not r["cached"]]
        for s in SETTINGS
    }
    by = {s: v for s, v in by.items() if v}
    ok = {s: [r for r in v if r["status"] == "ok"] for s, v in by.items()}
    if "today" not in ok or len(ok) < 2:
        return [f"### {title}, {preset}: no measured piles of two settings yet", ""]
    cpu = {s: np.array([r["cpu_s"] for r in v]) for s, v in by.items()}
    out = [f"### {title}: {preset} preset", ""]
    for s, v in by.items():
        bad = [f"{r['status']} ({r['reason'][:60]})" for r in v if r["status"] != "ok"]
        out.append(f"- {s}: {len(v)} piles, {len(ok[s])} ok" + (f"; others: {', '.join(bad)}" if bad else ""))
    out += [
        "",
        "| setting | piles | median CPU-s | IQR CPU-s | mean CPU-s (SE) | median steps | today / setting "
        "(median CPU-s, bootstrap 95 % CI) | same-seed pairs: median of today / setting (CI) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s, c in cpu.items():
        se = c.std(ddof=1) / math.sqrt(len(c)) if len(c) > 1 else math.nan
        q1, q3 = np.percentile(c, [25, 75])
        steps = np.median([r["steps"] for r in by[s]])
        out.append(
            f"| {s} | {len(c)} | {np.median(c):.1f} | {q1:.1f}-{q3:.1f} | {c.mean():.1f} ({se:.1f}) "
            f"| {steps:.0f} | {_ratio(cpu['today'], c)} | {_paired(by['today'], by[s])} |"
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


def _paired(today: list[dict], other: list[dict]) -> str:
    """Median over the replicates both settings ran of today's CPU-s over the setting's (same seed, run
    side by side), with a bootstrap 95 % CI over the pairs (4,000 resamples)."""
    t = {r["replicate"]: r["cpu_s"] for r in today}
    q = np.array([t[r["replicate"]] / r["cpu_s"] for r in other if r["replicate"] in t])
    if len(q) < 2:
        return "-"
    rng = np.random.default_rng(2)
    lo, hi = np.percentile([np.median(rng.choice(q, len(q))) for _ in range(4000)], [2.5, 97.5])
    return f"{np.median(q):.2f}x ({lo:.2f}-{hi:.2f}, {len(q)} pairs)"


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
        "Settings: today = timestep_fraction 0.2, neighbour skin 0.5 d, 64-gon walls; skin = "
        "`[numerics] neighbor_skin_diameters = 0.2` alone; fast = timestep_fraction 0.3 and that skin; "
        "walls = `[numerics] wall_segments = 24` alone; lean = the skin 0.2 d and wall_segments 24; "
        "lean32 = the skin and wall_segments 32. "
        "Same seeds in every setting (base "
        f"{BASE_SEED}, replicate i), fresh cache folders.",
        "",
    ]
    if overhead is not None:
        lines += [
            f"mpirun + LIGGGHTS start-up on an empty deck: {overhead:.2f} CPU-s (inside every figure).",
            "",
        ]
    titles = {
        2: "coarser wall polygons (walls) and with the skin (lean)",
        3: "the CPU ratio of walls and lean32 again, side by side with today",
        1: "the neighbour skin and the time step",
    }
    later = sorted({r.get("round", 1) for r in rows} - {1})
    for rnd in [*later, 1]:
        lines += [f"## Round {rnd}: {titles.get(rnd, 'more piles')}", ""] + (
            [NOTES_2, ""] if rnd == 2 else []
        )
        mine = [r for r in rows if r.get("round", 1) == rnd]
        for preset in ("tiny", "small"):
            if any(r["preset"] == preset for r in mine):
                lines += preset_section(preset, mine, f"Round {rnd}")
    REPORT.write_text("\n".join(lines).rstrip() + "\n" + NOTES)


NOTES_2 = """What round 2 found (2026-12-21; tiny 30 + 30, small 3 + 3, tables below):

- **Still no setting reaches 1.5x at a distribution shown unchanged; the presets keep their defaults.**
  The new opt-in `[numerics] wall_segments` (platform and funnel polygons, 16-256 sides, absent = the
  64-gons of every recorded run) is there for a study that wants it.
- The wall facets are the largest lever after the time step. LIGGGHTS' timing (one tiny pile of seed
  replicate 0 per count, load 6-7, so +-15 %; this build folds the fixes into "Other"): Other
  9.7-10.1 s of a 19.7-22.6 s loop at 64 sides, 7.3 s at 32, 5.9-7.2 s at 24, 5.9 s at 16 (no gain
  below 24); platform 24 alone 7.7 s, funnel 24 alone 6.5 s; Pair (9.8-12.6 s at 64 sides) falls with
  the skin (6.4 s at 0.2 d).
- walls (24 sides alone): tiny 1.23x fewer CPU-s (median of the 10 same-seed pairs run side by side,
  bootstrap CI 1.08-1.37; the 1.38x over all 30 pairs mixes in piles run later at a lower load). No
  response shifts at 30 + 30: sector_mean_deg +0.92 deg (CI -0.36 .. +2.20, KS p 0.39).
- lean (skin 0.2 d + 24 sides): tiny 1.32x (30 pairs side by side, CI 1.25-1.42); small 1.27x (3 pairs,
  1.20-1.28; cut from 5 + 5 by the deadline). But tiny sector_mean_deg comes out +1.53 deg
  (CI +0.24 .. +2.82, Welch p 0.021, KS p 0.071) and mass_kept_g -0.04 g (p 0.032): a shift not ruled
  out (4 responses tested: Bonferroni 0.0125 would not reject; neither would it show no shift). The
  walls alone point the same way (+0.92 deg), the skin alone did not (+0.21, round 1): the 24-gon
  funnel (facets 3.5 mm = 1.1 grain diameters at the outlet) is the suspect. Not recommended as it is.
- lean32 (skin 0.2 d + 32 sides): tiny 1.25x (round 3: 6 same-seed pairs side by side, CI 1.06-1.46;
  walls again 1.20x, CI 1.06-1.28). No response shifts at 20 + 30 (sector_mean_deg +1.03 deg, CI -0.51 ..
  +2.57, KS p 0.49; height -0.19 mm, CI -0.72 .. +0.35). Its 1.41-1.51x against the round-2 today piles
  is a load artefact: those ran 20-40 min earlier at a higher load (round 3's today piles: 9.6 CPU-s,
  round 2's: 12.1, the same piles bit for bit); every ratio here that counts pairs piles run side by side.
- The same-seed piles do not pair: their responses correlate at -0.5 .. +0.3 (chaos after the first
  changed rounding), so the Welch two-sample test is the right one, as the issue asks.
- Today's 30 tiny piles of round 2 came out bit for bit those of round 1 (same seeds, same run keys).
- The fill lever: the tiny bed is not at rest when its 0.20 s fill ends (kinetic energy 1.4e-8 J, top
  speed 0.05 m/s at 0.19 s; the discharge's settle rule wants < 0.02 m/s): a stop-on-rest fill saves
  nothing on tiny. The small bed meets the settle rule at the 0.20 s check (top speed 0.011 m/s) and
  falls below 1e-10 J at 0.24 s of its 0.30 s: 0.06-0.10 s of about 1.0 simulated s, 6-10 % of a small
  pile (at most 1.1x), and a release at 0.20 s leaves a bed over 100x more energetic than at 0.30 s.
  Below the 1.1x bar: not built; fill_time_s 0.24 s is a study value a study may lower.
- The closing plug: the deck unfixes it at release (`unfix plug`), so it costs nothing while the outlet
  is open; during the fill it is one primitive plane (a distance per grain per step), no lever.
- Geometry of a coarser wall: each polygon keeps the area of the 64-gon (0.16 % below the circle's);
  a 24-gon's corners lie 0.49 % outside the 64-gon's vertex circle and its flats 0.37 % inside it
  (tiny platform, 42 mm: +0.10 / -0.08 mm = 0.03 grain diameters; 32 sides: +0.24 % / -0.24 %).
  The inscribed 24-gon would have had 1.1 % less area, the inscribed 32-gon 0.6 %.
- Recommendation for the presets next: skin 0.2 d + 32-sided walls (lean32: 1.25x tiny, no shift seen),
  once 30 + 30 small piles show no shift and give its small CPU ratio (`--resume --round 4 --tiny 0
  --small 30 --settings today,lean32`, about 90 CPU-minutes); the 24-sided walls (1.32x with the skin)
  only after a larger tiny sample clears the +1.5 deg signal.
  Reaching 1.5x without touching the physics needs a lever not found here (Pair, the contact law's
  unoptimised template, is 55-64 % of the loop and only the skin moves it).
"""

NOTES = """
## What round 1 found (2026-12-20, counts as in the round 1 tables)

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
    global ROUND
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", type=int, default=30, help="tiny piles per setting")
    ap.add_argument("--small", type=int, default=8, help="small piles per setting (30 for the full count)")
    ap.add_argument("--work", type=Path, default=None, help="cache folder (default: a new temporary one)")
    ap.add_argument(
        "--settings", default="today,skin,fast", help="comma-separated, of " + ", ".join(SETTINGS)
    )
    ap.add_argument("--resume", action="store_true", help="keep the piles already in pile_cost.jsonl")
    ap.add_argument("--round", type=int, default=ROUND, help="the round tag of the new piles")
    ap.add_argument("--report-only", action="store_true", help="rewrite the .md from pile_cost.jsonl")
    args = ap.parse_args()
    ROUND = args.round
    if args.report_only:
        report(mpirun_overhead_s())
        return
    if not args.resume:
        JSONL.unlink(missing_ok=True)
    work = args.work or Path(tempfile.mkdtemp(prefix="pilecost-"))
    overhead = mpirun_overhead_s()
    names = tuple(x.split(":")[0] for x in args.settings.split(","))
    caps = {x.split(":")[0]: int(x.split(":")[1]) for x in args.settings.split(",") if ":" in x}
    collect({"tiny": args.tiny, "small": args.small}, work, names, caps)
    report(overhead)


if __name__ == "__main__":
    main()
