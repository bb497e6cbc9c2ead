"""Side by side: snowcal's recommended route (seek), the paper's route and GrainLearning on one study.

Each method calibrates the same study to the same target angle, as a whole procedure repeated with seeds
of its own (a study folder per method and repeat, so no pile is shared). Every answer is then verified
with the same number of fresh piles (replicate indices no design uses). Per method the table gives the
median and IQR of piles spent, the verified error |mean - target|, the share of repeats whose 95 % CI
covers the target, and wall time; and the paired difference of verified errors with its 95 % CI.

    nice -n 10 python bench/sample_efficiency.py --preset tiny --repeats 10    # appends to the results JSONL
    nice -n 10 python bench/sample_efficiency.py --preset small --repeats 3 --methods seek,grainlearning
    python bench/sample_efficiency.py --table-only                          # the tables of what finished

GrainLearning 2.0.5 (PyPI) is a benchmark peer, not a dependency: it runs in its own virtual environment
(--gl-python, default /tmp/glvenv/bin/python; `python3 -m venv /tmp/glvenv && /tmp/glvenv/bin/pip install
grainlearning==2.0.5`), which calls back into this checkout's `calib` for every pile
(bench/gl_driver.py). Its one-observation error diagnostic divides by max(obs) - min(obs) = 0 and is
replaced by |obs| normalisation (shared/notes/grainlearning.md); a failed pile gets an angle far from the
target (near-zero likelihood) and is counted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from machine import cpu_model, loadavg
from scipy import stats

import calib
from calib.model.presets import study_text
from calib.model.seeds import next_prime
from calib.model.study import PARAMETERS, parse
from calib.stats.refcurve import error_difference, fit_ref_curve

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / "bench" / "work" / "sample_efficiency"
PILES = ROOT / "bench" / "sample_efficiency_piles.csv"  # every pile on the X0 line (the folders are ignored)
VERIFY_REPLICATE = 7000  # verification piles: replicate indices far above every design's
REFERENCE_REPEAT = 100  # the reference piles' study takes the seed base of a repeat no stream runs
REPEAT_SEED_STEP = 2_000_003  # base seeds of two repeats lie this far apart (no shared primes)
TARGETS = {"tiny": 30.0, "small": 40.75}
# every answer verified by one observable: the 8-view mean angle (what seek and compare use)
ANGLE = "sector_mean_deg"
PILE_COLUMNS = ["preset", "run", "owner", "X0", ANGLE]


def set_key(text: str, section: str, key: str, value) -> str:
    """The study text with `key` in `[section]` set to `value` (first occurrence)."""
    lines, inside = text.splitlines(), False
    for i, line in enumerate(lines):
        if line.startswith("["):
            inside = line.strip() == f"[{section}]"
        elif inside and line.split("=")[0].strip() == key:
            lines[i] = f"{key} = {value}"
            return "\n".join(lines) + "\n"
    raise KeyError(f"{section}.{key}")


def make_study(folder: Path, preset: str, repeat: int, method_index: int) -> Path:
    """A fresh study folder for one method and repeat, with base seeds of its own."""
    if not (folder / "study.toml").is_file():
        subprocess.run(
            [sys.executable, "-m", "calib.cli", "init", str(folder), "--preset", preset], check=True
        )
        text = (folder / "study.toml").read_text()
        # the first three methods as always; a later one on seed bases no repeat of those uses (below 2^31)
        slot = 3 * repeat + method_index if method_index < 3 else 200 * method_index + repeat
        seed = next_prime(15485863 + REPEAT_SEED_STEP * slot)
        text = set_key(text, "simulation", "seed", seed)
        text = set_key(text, "target", "angle_deg", TARGETS[preset])
        (folder / "study.toml").write_text(text)
    return folder / "study.toml"


def values_from(calibrated: dict) -> dict:
    """{'X0_J_m3': v, 'X1': v, ...} -> {'X0': v, ...}."""
    return {k.split("_")[0]: float(v) for k, v in calibrated.items() if k.split("_")[0] in PARAMETERS}


def piles_spent(results: Path) -> int:
    """Piles the procedure ran: every stage's own piles (its verification included)."""
    return sum(json.loads(p.read_text()).get("piles", 0) for p in results.glob("*/stage.json"))


def run_cli_route(study_file: Path, route: str, jobs: int) -> dict:
    """`snowcal calibrate --route ROUTE` as a user runs it; its answer and cost from the stage files."""
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "calib.cli", "calibrate", "--study", str(study_file), "--route", route]
    proc = subprocess.run(cmd + ["--jobs", str(jobs)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    results = study_file.parent / "results"
    stage = "seek" if route == "seek" else "optimize"
    sj = results / stage / "stage.json"
    if not sj.is_file():
        return {
            "ok": False,
            "why": (proc.stderr.strip().splitlines() or ["no stage.json"])[-1],
            "wall_s": wall,
        }
    res = json.loads(sj.read_text())
    if route == "seek":
        answer = {res["parameter"]: res["value"]} if res.get("value") is not None else None
    else:
        answer = values_from(res.get("calibrated") or {}) or values_from(res["solution"].get("actual", {}))
    return {
        "ok": answer is not None,
        "answer": answer,
        "reached": bool(res.get("target_reached")),
        "piles": piles_spent(results),
        "wall_s": wall,
    }


def run_grainlearning(study_file: Path, args, iterations: int) -> dict:
    """GrainLearning's iterative Bayesian filter over X0, in its own venv, piles through calib."""
    t0 = time.perf_counter()
    out = study_file.parent / "gl_result.json"
    cmd = [args.gl_python, str(ROOT / "bench" / "gl_driver.py"), str(study_file), str(out)]
    cmd += [
        "--iterations",
        str(iterations),
        "--samples",
        str(args.gl_samples),
        "--jobs",
        str(args.jobs),
    ]
    cmd += ["--piles-python", sys.executable]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0 or not out.is_file():
        return {"ok": False, "why": (proc.stderr.strip().splitlines() or ["failed"])[-1], "wall_s": wall}
    res = json.loads(out.read_text())
    # the answer: the final iteration's posterior mean (GrainLearning's estimated_params); on noisy piles it
    # beats the single most probable sample (a synthetic check is in bench/sample_efficiency.md)
    return {
        "ok": True,
        "answer": {"X0": res["X0_mean"]},
        "reached": None,
        "piles": res["piles"],
        "wall_s": wall,
        "gl": res,
    }


def verify(study_file: Path, answer: dict, n: int, jobs: int) -> dict:
    """n fresh piles at the answer: mean, 95 % t CI, error to the target."""
    study = calib.load_study(study_file)
    specs = [
        calib.make_spec(study, answer, replicate=VERIFY_REPLICATE + k, seed_rule="replicate")
        for k in range(n)
    ]
    runs = calib.run_batch(specs, study.root / "runs", jobs=jobs)
    y = np.array([r.observables.get(ANGLE, math.nan) for r in runs if r.status == "ok"], float)
    y = y[np.isfinite(y)]
    target = float(study.target["angle_deg"])
    if len(y) < 2:
        return {"n_ok": len(y), "failed": n - len(y), "error_deg": math.nan, "covers": False}
    m, se = y.mean(), y.std(ddof=1) / math.sqrt(len(y))
    h = stats.t.ppf(0.975, len(y) - 1) * se
    return {
        "n_ok": len(y),
        "failed": n - len(y),
        "mean_deg": m,
        "sem_deg": se,
        "ci95_deg": [m - h, m + h],
        "error_deg": abs(m - target),
        "covers": bool(m - h <= target <= m + h),
    }


def one(method: str, preset: str, repeat: int, args) -> dict:
    """One whole procedure of one method, then its verification; a finished row is kept in its folder."""
    folder = WORK / preset / f"r{repeat:02d}" / method
    done = folder / "bench_row.json"
    if done.is_file():
        return json.loads(done.read_text())
    study_file = make_study(folder, preset, repeat, METHODS.index(method))
    if method == "grainlearning":
        row = run_grainlearning(study_file, args, args.gl_iterations)
    elif method == "grainlearning_2x8":
        row = run_grainlearning(study_file, args, 2)
    else:
        row = run_cli_route(study_file, method, args.jobs)
    if row["ok"]:
        row["verification"] = verify(study_file, row["answer"], args.verify, args.jobs)
    row.update(method=method, preset=preset, repeat=repeat, finished=time.strftime("%Y-%m-%dT%H:%M:%SZ"))
    done.write_text(json.dumps(row, indent=1, default=float))
    return row


# grainlearning_2x8: GrainLearning at 2 iterations of its samples (16 piles at the default 8), near seek's
# median spend: the comparison at the same pile budget
METHODS = ("seek", "paper", "grainlearning", "grainlearning_2x8")


def reference_piles(preset: str, grid: list[float], per: int, jobs: int) -> list[tuple[float, float]]:
    """Fresh piles along X0 (the other parameters at the preset's values) in a study of their own:
    (X0, angle) of each finished pile; a failed pile is left out and counted in reference.json."""
    folder = WORK / preset / "reference"
    study_file = make_study(folder, preset, REFERENCE_REPEAT, 0)
    study = calib.load_study(study_file)
    specs = [calib.make_spec(study, {"X0": x}, replicate=k) for x in grid for k in range(per)]
    runs = calib.run_batch(specs, study.root / "runs", jobs=jobs, on_failure="record")
    rows = [
        (s.values["X0"], r.observables.get(ANGLE, math.nan)) for s, r in zip(specs, runs) if r.status == "ok"
    ]
    rows = [(x, y) for x, y in rows if np.isfinite(y)]
    failed = [
        {"X0": s.values["X0"], "status": r.status, "reason": r.reason}
        for s, r in zip(specs, runs)
        if r.status != "ok"
    ]
    (folder / "reference.json").write_text(json.dumps({"piles": rows, "failed": failed}, indent=1))
    return rows


def claim(method: str, preset: str, repeat: int) -> bool:
    """Whether this process may run the repeat: no other live stream is running it (a marker file)."""
    folder = WORK / preset / f"r{repeat:02d}" / method
    folder.mkdir(parents=True, exist_ok=True)
    mark = folder / "claimed_by"
    if mark.is_file():
        pid = int(mark.read_text() or 0)
        if pid != os.getpid() and Path(f"/proc/{pid}").exists():
            return False
    mark.write_text(str(os.getpid()))
    return True


def load_rows(path: Path) -> list[dict]:
    """The finished repeats in the results JSONL (the last line wins for one method, preset, repeat)."""
    rows = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                rows[(r["method"], r["preset"], r["repeat"])] = r
    return list(rows.values())


def append_row(path: Path, row: dict) -> None:
    with open(path, "a") as fh:  # one line per finished repeat: a partial run still yields a table
        fh.write(json.dumps(row, default=float) + "\n")


def quartiles(x, fmt: str = ".3g") -> str:
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], float)
    if not len(x):
        return "–"
    q1, q2, q3 = np.percentile(x, [25, 50, 75])
    return f"{q2:{fmt}} ({q1:{fmt}}–{q3:{fmt}})"


def bootstrap_difference(a, b, n_boot: int = 20000, seed: int = 1) -> tuple[float, float, float]:
    """Mean(a) - mean(b) and its 95 % percentile bootstrap CI, resampling each method's repeats.

    Unpaired: the methods share no pile and no seed, so repeat k of one method has nothing in common
    with repeat k of another; pairing by index would be arbitrary.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    rng = np.random.default_rng(seed)
    da = a[rng.integers(0, len(a), size=(n_boot, len(a)))].mean(axis=1)
    db = b[rng.integers(0, len(b), size=(n_boot, len(b)))].mean(axis=1)
    lo, hi = np.percentile(da - db, [2.5, 97.5])
    return float(a.mean() - b.mean()), float(lo), float(hi)


def verified(r: dict) -> bool:
    return bool(r.get("ok")) and r.get("verification", {}).get("n_ok", 0) >= 2


def table(rows: list[dict], preset: str, methods) -> list[str]:
    out = [
        f"### {preset} preset, target {TARGETS[preset]:g} deg",
        "",
        "| method | repeats run (answered, verified) | piles spent: median (IQR) | "
        "verified error deg: median (IQR) | 95 % CI covers target | verification SEM deg: median | "
        "wall s: median (IQR) |",
        "|---|---|---|---|---|---|---|",
    ]
    err, spent = {}, {}
    for m in methods:
        rs = [r for r in rows if r["method"] == m and r["preset"] == preset]
        ok = [r for r in rs if verified(r)]
        err[m] = {r["repeat"]: r["verification"]["error_deg"] for r in ok}
        spent[m] = [float(r["piles"]) for r in ok]
        cov = sum(r["verification"]["covers"] for r in ok)
        answered = sum(bool(r.get("ok")) for r in rs)
        out.append(
            f"| {m} | {len(rs)} ({answered}, {len(ok)}) | {quartiles([r['piles'] for r in ok])} | "
            f"{quartiles([r['verification']['error_deg'] for r in ok], '.2f')} | {cov} of {len(ok)} | "
            f"{quartiles([r['verification']['sem_deg'] for r in ok], '.2f').split(' ')[0]} | "
            f"{quartiles([r['wall_s'] for r in rs], '.0f')} |"
        )
        for r in rs:
            if not r.get("ok"):
                out.append(f"|  | repeat {r['repeat']} gave no answer: {r.get('why', '?')[:90]} | | | | | |")
    if "seek" in err:
        out += ["", "Difference of mean verified errors, seek − other (unpaired bootstrap over repeats):", ""]
        for m in methods:
            if m == "seek" or len(err.get(m, {})) < 2 or len(err["seek"]) < 2:
                continue
            a, b = list(err["seek"].values()), list(err[m].values())
            d, lo, hi = bootstrap_difference(a, b)
            verdict = "excludes zero" if lo > 0 or hi < 0 else "includes zero"
            w = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
            few = (
                " — too few repeats: a bootstrap CI understates the spread" if min(len(a), len(b)) < 5 else ""
            )
            out.append(
                f"- seek − {m}: {d:+.2f} deg, 95 % bootstrap CI {lo:+.2f} .. {hi:+.2f} "
                f"({len(a)} and {len(b)} repeats; the CI {verdict}{few}); Welch t 95 % CI "
                f"{w.low:+.2f} .. {w.high:+.2f}"
            )
        out += ["", "Difference of mean piles spent, seek − other (unpaired bootstrap over repeats):", ""]
        for m in methods:
            if m == "seek" or len(spent.get(m, [])) < 2 or len(spent["seek"]) < 2:
                continue
            d, lo, hi = bootstrap_difference(spent["seek"], spent[m])
            verdict = "excludes zero" if lo > 0 or hi < 0 else "includes zero"
            out.append(
                f"- seek − {m}: {d:+.1f} piles, 95 % bootstrap CI {lo:+.1f} .. {hi:+.1f} (the CI {verdict})"
            )
    return out + [""]


def line_piles(preset: str, record: Path = PILES) -> list[tuple[str, float, float]]:
    """Every finished pile of this preset on the X0 line (the other six parameters at the preset's values):
    (folder it belongs to: 'rNN/method' or 'reference', X0, angle). The pile folders are git-ignored, so
    each pile is also kept in `record` (committed, one CSV row per pile, keyed by its run folder): a clean
    clone's --table-only reads the record, a run adds its new piles to it."""
    base = parse(study_text(preset), root=WORK).values({})
    kept = pd.read_csv(record) if record.exists() else pd.DataFrame(columns=PILE_COLUMNS)
    seen = {(r.preset, r.run) for r in kept.itertuples()}
    new = []
    for f in sorted((WORK / preset).glob("*/*/runs/*/result.json")) + sorted(
        (WORK / preset).glob("reference/runs/*/result.json")
    ):
        rel = f.relative_to(WORK / preset).parts
        run = "/".join(rel[:-1])
        if (preset, run) in seen:
            continue
        r = json.loads(f.read_text())
        v, y = r["values"], (r.get("observables") or {}).get(ANGLE)
        off_line = any(not math.isclose(v[k], float(base[k])) for k in PARAMETERS if k != "X0")
        if r["status"] != "ok" or y is None or not np.isfinite(y) or off_line:
            continue
        owner = "reference" if rel[0] == "reference" else f"{rel[0]}/{rel[1]}"
        new.append({"preset": preset, "run": run, "owner": owner, "X0": float(v["X0"]), ANGLE: float(y)})
    if new:
        kept = pd.concat([kept, pd.DataFrame(new)], ignore_index=True).sort_values(["preset", "run"])
        kept.to_csv(record, index=False, float_format="%.10g")
    mine = kept[kept["preset"] == preset].sort_values("run")
    return [(str(o), float(x), float(y)) for o, x, y in zip(mine["owner"], mine["X0"], mine[ANGLE])]


def reference_fits(rows: list[dict], preset: str):
    """(piles, full curve, {method: [(answer X0, curve without its own repeat's piles, row)]}), or None
    with fewer than 20 piles on the line."""
    piles = line_piles(preset)
    if len(piles) < 20:
        return None
    owner = np.array([p[0] for p in piles])
    x, y = np.array([p[1] for p in piles]), np.array([p[2] for p in piles])
    full = fit_ref_curve(x, y)
    pairs: dict[str, list] = {}
    for r in rows:
        ans = r.get("answer") or {}
        if r["preset"] != preset or not r.get("ok") or set(ans) != {"X0"}:
            continue
        own = owner != f"r{r['repeat']:02d}/{r['method']}"
        curve = fit_ref_curve(x[own], y[own]) if (~own).any() else full
        pairs.setdefault(r["method"], []).append((float(ans["X0"]), curve, r))
    return piles, full, pairs


def plot_reference(got, preset: str, out: Path) -> None:
    """Left: the reference curve with every pile on the line and each method's answers on it; right: each
    repeat's error read off the curve against the piles it spent. got: reference_fits' answer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if got is None:
        return
    piles, full, pairs = got
    target = TARGETS[preset]
    colours = {"seek": "tab:blue", "grainlearning": "tab:orange", "grainlearning_2x8": "tab:purple"}
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = np.array([p[1] for p in piles])
    a.scatter(x / 1e3, [p[2] for p in piles], s=5, c="0.75", label=f"piles on the line ({len(piles)})")
    g = np.linspace(x.min(), x.max(), 300)
    m, se = full.predict(g), full.se(g)
    a.plot(g / 1e3, m, c="k", lw=1.2, label=f"reference curve (degree {full.degree}) ± 95 %")
    a.fill_between(g / 1e3, m - 1.96 * se, m + 1.96 * se, color="k", alpha=0.15, lw=0)
    a.axhline(target, c="crimson", ls="--", lw=1, label=f"target {target:g}°")
    for meth, pr in pairs.items():
        xs = np.array([p[0] for p in pr])
        a.scatter(
            xs / 1e3,
            [c.predict(v)[0] for v, c, _ in pr],
            s=28,
            c=colours.get(meth, "k"),
            edgecolor="k",
            lw=0.4,
            zorder=3,
            label=f"{meth} answers",
        )
        err = [abs(c.predict(v)[0] - target) for v, c, _ in pr]
        b.scatter(
            [r["piles"] for _, _, r in pr],
            err,
            s=30,
            c=colours.get(meth, "k"),
            edgecolor="k",
            lw=0.4,
            label=f"{meth}: mean error {np.mean(err):.2f}°",
        )
    a.set_xlabel("X0, cohesion energy density (kJ/m³)")
    a.set_ylabel("8-view mean angle (deg)")
    a.set_ylim(target - 9, target + 9)
    a.legend(fontsize=7, loc="lower right")
    b.set_xlabel("piles spent by the repeat (seek's own verification piles included)")
    b.set_ylabel("|curve at the answer − target| (deg)")
    b.legend(fontsize=8)
    a.set_title(f"{preset} preset: where the answers on the X0 line land", fontsize=10)
    b.set_title("error against cost, one dot per repeat", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def reference_table(got, preset: str) -> list[str]:
    """Each X0 answer's error read off the reference curve of every pile on the line except that repeat's own;
    per method and seek − other, with the curve's uncertainty shared by all answers. got: reference_fits'."""
    if got is None:
        n = len(line_piles(preset))
        return [
            f"### {preset} preset: errors read off the reference curve",
            "",
            f"Not fitted: {n} piles on the X0 line in {PILES.name} and the pile folders (20 needed).",
            "",
        ]
    piles, full, fits = got
    target = TARGETS[preset]
    pairs = {m: [(a, c) for a, c, _ in pr] for m, pr in fits.items()}
    owner = np.array([p[0] for p in piles])
    n_ref = int((owner == "reference").sum())
    out = [
        f"### {preset} preset: errors read off the reference curve",
        "",
        f"Curve: {len(piles)} piles on the X0 line ({n_ref} fresh reference piles, the rest every method's "
        f"design and verification piles), degree {full.degree}, lack-of-fit p {full.lack_of_fit_p:.2f}, "
        f"pile SD {full.sigma:.2f} deg. Each answer is read off the curve refitted without its own "
        "repeat's piles.",
        "",
        "| method | answers | error deg: median (IQR) | mean error deg | "
        "curve SE at the answer deg: median |",
        "|---|---|---|---|---|",
    ]
    for m, pr in pairs.items():
        err = np.array([abs(c.predict(a)[0] - target) for a, c in pr])
        se = [c.se(a)[0] for a, c in pr]
        out.append(f"| {m} | {len(pr)} | {quartiles(err, '.2f')} | {err.mean():.2f} | {np.median(se):.2f} |")
    z = [
        (r["verification"]["mean_deg"] - c.predict(a)[0])
        / math.hypot(r["verification"]["sem_deg"], c.se(a)[0])
        for pr in fits.values()
        for a, c, r in pr
        if verified(r)
    ]
    if len(z) > 2:
        out += [
            "",
            "Check on the DEM piles: each answer's own verification piles (left out of its curve) against "
            "the curve there, z = (verification mean − curve) / √(SEM² + curve SE²): "
            f"mean {np.mean(z):+.2f}, SD {np.std(z, ddof=1):.2f} over {len(z)} answers (a right curve gives "
            "mean 0 and SD 1.13, a t with 9 dof for 10 piles' estimated SEM).",
        ]
    if "seek" in pairs:
        out += ["", "Difference of mean errors, seek − other (bootstrap over repeats and the curve):", ""]
        for m, pr in pairs.items():
            if m == "seek" or len(pr) < 2 or len(pairs["seek"]) < 2:
                continue
            d = error_difference(pairs["seek"], pr, target)
            lo, hi = d["ci"]
            verdict = "excludes zero" if lo > 0 or hi < 0 else "includes zero"
            out.append(
                f"- seek − {m}: {d['difference']:+.2f} deg, 95 % CI {lo:+.2f} .. {hi:+.2f} "
                f"({len(pairs['seek'])} and {len(pr)} repeats; the CI {verdict})"
            )
    return out + [""]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=sorted(TARGETS), default="tiny")
    ap.add_argument("--repeats", type=int, default=10, help="repeats 0..N-1 (finished ones are skipped)")
    ap.add_argument("--first-repeat", type=int, default=0)
    ap.add_argument("--reverse", action="store_true", help="repeats from the last down (a second stream)")
    ap.add_argument("--methods", default=",".join(METHODS[:3]))
    ap.add_argument("--verify", type=int, default=10, help="fresh verification piles per answer")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--gl-python", default="/tmp/glvenv/bin/python")
    ap.add_argument("--gl-iterations", type=int, default=3)
    ap.add_argument("--gl-samples", type=int, default=8)
    ap.add_argument("--results", default=str(ROOT / "bench" / "sample_efficiency.jsonl"))
    ap.add_argument("--table-only", action="store_true", help="print the tables of the results JSONL")
    ap.add_argument("--plot", default="", help="also draw the reference curve and the errors to this PNG")
    ap.add_argument(
        "--reference",
        default="",
        help="run fresh reference piles along X0 first: LO:HI:STEP:PER (e.g. 95000:150000:5000:6)",
    )
    args = ap.parse_args()
    results = Path(args.results)
    methods = [m for m in args.methods.split(",") if m]
    if args.reference and not args.table_only:
        lo, hi, step, per = (float(v) for v in args.reference.split(":"))
        grid = list(np.arange(lo, hi + step / 2, step))
        reference_piles(args.preset, grid, int(per), args.jobs)
        return
    if not args.table_only:
        order = range(args.first_repeat, args.repeats)
        for rep in reversed(order) if args.reverse else order:
            for m in methods:
                have = {(r["method"], r["preset"], r["repeat"]) for r in load_rows(results)}
                if (m, args.preset, rep) not in have and claim(m, args.preset, rep):
                    append_row(results, one(m, args.preset, rep, args))
    every = load_rows(results)
    for preset in sorted({r["preset"] for r in every}):
        print("\n".join(table(every, preset, [m for m in METHODS if any(r["method"] == m for r in every)])))
        fits = reference_fits(every, preset)  # reads every pile and fits one curve per answer: once
        print("\n".join(reference_table(fits, preset)))
        if args.plot:
            plot_reference(fits, preset, Path(args.plot))
    print(f"{cpu_model()}, load {loadavg()}")


if __name__ == "__main__":
    main()
