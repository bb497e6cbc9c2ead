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
from machine import cpu_model, loadavg
from scipy import stats

import calib
from calib.model.seeds import next_prime
from calib.model.study import PARAMETERS

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / "bench" / "work" / "sample_efficiency"
VERIFY_REPLICATE = 7000  # verification piles: replicate indices far above every design's
REPEAT_SEED_STEP = 2_000_003  # base seeds of two repeats lie this far apart (no shared primes)
TARGETS = {"tiny": 30.0, "small": 40.75}
# every answer verified by one observable: the 8-view mean angle (what seek and compare use)
ANGLE = "sector_mean_deg"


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
        seed = next_prime(15485863 + REPEAT_SEED_STEP * (3 * repeat + method_index))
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


def run_grainlearning(study_file: Path, args) -> dict:
    """GrainLearning's iterative Bayesian filter over X0, in its own venv, piles through calib."""
    t0 = time.perf_counter()
    out = study_file.parent / "gl_result.json"
    cmd = [args.gl_python, str(ROOT / "bench" / "gl_driver.py"), str(study_file), str(out)]
    cmd += [
        "--iterations",
        str(args.gl_iterations),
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
        row = run_grainlearning(study_file, args)
    else:
        row = run_cli_route(study_file, method, args.jobs)
    if row["ok"]:
        row["verification"] = verify(study_file, row["answer"], args.verify, args.jobs)
    row.update(method=method, preset=preset, repeat=repeat, finished=time.strftime("%Y-%m-%dT%H:%M:%SZ"))
    done.write_text(json.dumps(row, indent=1, default=float))
    return row


METHODS = ("seek", "paper", "grainlearning")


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
    err = {}
    for m in methods:
        rs = [r for r in rows if r["method"] == m and r["preset"] == preset]
        ok = [r for r in rs if verified(r)]
        err[m] = {r["repeat"]: r["verification"]["error_deg"] for r in ok}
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
    return out + [""]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=sorted(TARGETS), default="tiny")
    ap.add_argument("--repeats", type=int, default=10, help="repeats 0..N-1 (finished ones are skipped)")
    ap.add_argument("--first-repeat", type=int, default=0)
    ap.add_argument("--reverse", action="store_true", help="repeats from the last down (a second stream)")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--verify", type=int, default=10, help="fresh verification piles per answer")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--gl-python", default="/tmp/glvenv/bin/python")
    ap.add_argument("--gl-iterations", type=int, default=3)
    ap.add_argument("--gl-samples", type=int, default=8)
    ap.add_argument("--results", default=str(ROOT / "bench" / "sample_efficiency.jsonl"))
    ap.add_argument("--table-only", action="store_true", help="print the tables of the results JSONL")
    args = ap.parse_args()
    results = Path(args.results)
    methods = [m for m in args.methods.split(",") if m]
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
    print(f"{cpu_model()}, load {loadavg()}")


if __name__ == "__main__":
    main()
