"""Side by side: snowcal's recommended route (seek), the paper's route and GrainLearning on one study.

Each method calibrates the same study to the same target angle, as a whole procedure repeated with seeds
of its own (a study folder per method and repeat, so no pile is shared). Every answer is then verified
with the same number of fresh piles (replicate indices no design uses). Per method the table gives the
median and IQR of piles spent, the verified error |mean - target|, the share of repeats whose 95 % CI
covers the target, and wall time; and the paired difference of verified errors with its 95 % CI.

    python bench/sample_efficiency.py --preset tiny --repeats 10           # writes bench/sample_efficiency.md
    python bench/sample_efficiency.py --preset small --repeats 3 --methods seek,grainlearning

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
    return {"ok": True, "answer": {"X0": res["X0"]}, "reached": None, "piles": res["piles"], "wall_s": wall}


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
    row.update(method=method, preset=preset, repeat=repeat)
    done.write_text(json.dumps(row, indent=1, default=float))
    return row


METHODS = ("seek", "paper", "grainlearning")


def quartiles(x) -> str:
    x = np.asarray([v for v in x if np.isfinite(v)], float)
    if not len(x):
        return "–"
    q1, q2, q3 = np.percentile(x, [25, 50, 75])
    return f"{q2:.3g} ({q1:.3g}–{q3:.3g})"


def table(rows: list[dict], preset: str, methods) -> list[str]:
    out = [
        f"### {preset} preset, target {TARGETS[preset]:g} deg",
        "",
        "| method | repeats (answered) | piles: median (IQR) | verified error deg: median (IQR) | "
        "95 % CI covers target | verification SEM deg (median) | wall s: median |",
        "|---|---|---|---|---|---|---|",
    ]
    err = {}
    for m in methods:
        rs = [r for r in rows if r["method"] == m and r["preset"] == preset]
        ok = [r for r in rs if r["ok"] and r["verification"]["n_ok"] >= 2]
        err[m] = {r["repeat"]: r["verification"]["error_deg"] for r in ok}
        cov = sum(r["verification"]["covers"] for r in ok)
        out.append(
            f"| {m} | {len(rs)} ({len(ok)}) | {quartiles([r['piles'] for r in ok])} | "
            f"{quartiles([r['verification']['error_deg'] for r in ok])} | {cov} of {len(ok)} | "
            f"{quartiles([r['verification']['sem_deg'] for r in ok])} | "
            f"{quartiles([r['wall_s'] for r in rs])} |"
        )
    if "seek" in err:
        out += ["", "Paired difference of verified errors (other − seek), same repeat index:", ""]
        for m in methods:
            if m == "seek":
                continue
            common = sorted(set(err["seek"]) & set(err[m]))
            d = np.array([err[m][k] - err["seek"][k] for k in common])
            if len(d) >= 2:
                h = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d))
                out.append(
                    f"- {m} − seek: {d.mean():+.2f} deg, 95 % CI {d.mean() - h:+.2f} .. {d.mean() + h:+.2f} "
                    f"({len(d)} pairs)"
                )
    return out + [""]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=sorted(TARGETS), default="tiny")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--verify", type=int, default=8, help="fresh verification piles per answer")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--gl-python", default="/tmp/glvenv/bin/python")
    ap.add_argument("--gl-iterations", type=int, default=3)
    ap.add_argument("--gl-samples", type=int, default=8)
    ap.add_argument("--out", default=str(ROOT / "bench" / "sample_efficiency.md"))
    args = ap.parse_args()
    methods = [m for m in args.methods.split(",") if m]
    rows = [one(m, args.preset, r, args) for r in range(args.repeats) for m in methods]
    every = [json.loads(p.read_text()) for p in sorted(WORK.glob("*/r*/*/bench_row.json"))]
    lines = [
        "# Sample efficiency: seek, the paper's route and GrainLearning on one study",
        "",
        f"Made by `python bench/sample_efficiency.py` ({time.strftime('%Y-%m-%d')}); {cpu_model()}, "
        f"load {loadavg()}.",
        f"Verification: {args.verify} fresh piles per answer (replicates {VERIFY_REPLICATE}+); free "
        "parameter X0 for seek and GrainLearning; the paper's route screens all seven and calibrates what "
        "its PB finds.",
        f"GrainLearning: {args.gl_iterations} iterations x {args.gl_samples} samples, X0 over the study's "
        "box.",
        "",
    ]
    for preset in sorted({r["preset"] for r in every}):
        lines += table(every, preset, [m for m in METHODS if any(r["method"] == m for r in every)])
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    return rows


if __name__ == "__main__":
    main()
