"""Record the report's study (issue 15) from a world folder made by this script's `make` commands.

    python tests/data/report_study/record.py make WORLD  # LIGGGHTS: 114 tiny piles, 45 min on 2 cores
    python tests/data/report_study/record.py copy WORLD tests/data/report_study

`make` runs, in WORLD: snowcal init st --preset tiny (target set to 30 deg, inside what tiny piles
give), calibrate --quick --steps 3, synth (sintering 0.05 /degC at -18, -10, -2 degC, 2 piles each),
compare, diagnose (sintering, polydisperse), plan, extend --add sintering (trust region kept small:
--verify 1 --trust-rounds 3, and --write-anyway so the extended study exists for the page even when the
fit did not converge; the page then says so). `copy` keeps only what the
report reads: route stage.json + the CSVs and plots it embeds, the loop's JSON files, the measurement
CSVs with the photographs the page shows, and of the runs only those the page shows (spec.json,
result.json, silhouette_debug.png; final.vtk for the two 3D views). mtimes.json keeps every copied
file's modification time, so a checkout (which loses them) can restore the order the steps were made.

Re-recorded on 2026-12-17 (issues 15, 11, 16): the deck fix of #11 (atom IDs kept, release time printed,
make_spec owning derived settings, per-run seeds) changed every run key, so the old copy pointed at
runs the page could no longer find; extend now calibrates by trust region (#16) and records its
verdict, reasons, rounds and t-based interval, which the page shows.

Re-recorded on 2026-12-18 (#11): seeds per surrogate point and `invert_gls` in unit-box coordinates
moved every extend run (35 min on two cores beside one other LIGGGHTS run). extend converged in two
rounds (63 piles): slope 0.0459 +- 0.0063 (90 % 0.0325 .. 0.0592; truth 0.05), X0 1.09e5 +- 4.9e3.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

ROUTE_FILES = [
    "stage.json",
    "points.csv",
    "runs.csv",
    "effects.csv",
    "path.csv",
    "anova.csv",
    "coefficients.csv",
    "groups.csv",
    "solutions.csv",
    "level_set_extents.csv",
    "verification.csv",
]
LOOP_FILES = {"compare": "compare.json", "diagnose": "diagnosis.json", "plan": "plan.json"}


def make(world: Path) -> None:
    py = [sys.executable, "-m", "calib"]
    run = lambda *a, **kw: subprocess.run([*py, *a], cwd=world, check=True, **kw)  # noqa: E731
    world.mkdir(parents=True, exist_ok=True)
    run("init", "st", "--preset", "tiny")
    t = (world / "st" / "study.toml").read_text()
    (world / "st" / "study.toml").write_text(t.replace("angle_deg = 40.75", "angle_deg = 30.0", 1))
    run("calibrate", "--route", "paper", "--study", "st", "--quick", "--steps", "3", "--jobs", "2")
    (world / "cond.csv").write_text("experiment,temperature_c\nT-18,-18\nT-10,-10\nT-2,-2\n")
    run(
        "synth",
        "--study",
        "st",
        "--effect",
        "sintering=0.05",
        "--conditions",
        "cond.csv",
        "--out",
        "m_sinter.csv",
        "--noise-deg",
        "0.5",
        "--replicates",
        "2",
        "--seed",
        "1",
        "--jobs",
        "2",
    )
    run("compare", "--study", "st", "--measurements", "m_sinter.csv", "--replicates", "2", "--jobs", "2")
    out = run(
        "diagnose",
        "--study",
        "st",
        "--measurements",
        "m_sinter.csv",
        "--effects",
        "sintering,polydisperse",
        "--replicates",
        "2",
        "--jobs",
        "2",
        "--json",
        capture_output=True,
        text=True,
    ).stdout
    d = json.loads(out.strip().splitlines()[-1])
    hint = [e["strength_estimate"] for e in d["effects"] if e["name"] == "sintering"][0]
    run("plan", "--study", "st", "--conditions", "cond.csv", "--jobs", "2", "--json", capture_output=True)
    run(
        "extend",
        "--study",
        "st",
        "--add",
        "sintering",
        "--measurements",
        "m_sinter.csv",
        "--replicates",
        "1",
        "--hint",
        str(hint),
        "--verify",
        "1",
        "--trust-rounds",
        "3",
        "--write-anyway",
        "--jobs",
        "2",
    )


def copy(world: Path, dest: Path) -> int:
    from calib.model.study import load
    from calib.report.page import TITLES, build_context

    st = world / "st"
    ctx = build_context(load(st))
    files: set[Path] = {st / "study.toml", st / "results" / "calibrate.json"}
    for stage in TITLES:
        folder = st / "results" / stage
        s = json.loads((folder / "stage.json").read_text()) if (folder / "stage.json").is_file() else {}
        files |= {folder / n for n in ROUTE_FILES + list(s.get("plots", []))}
    for kind, name in LOOP_FILES.items():
        files |= set((st / "results" / kind).glob(f"*/{name}"))
    for ext in st.glob("extended-*"):
        files |= {ext / n for n in ("study.toml", "extend.json", "extend-fit.json")}
    files |= set(world.glob("*.csv"))
    for g in ctx["groups"]:
        for card in (g["piles"] or {}).get("cards", []):
            for cell in card["cells"]:
                if cell.get("image"):
                    files.add(Path(cell["image"]))
                if cell.get("run"):
                    files |= {
                        Path(cell["run"]) / n for n in ("spec.json", "result.json", "silhouette_debug.png")
                    }
        for v in (g["piles"] or {}).get("views", []):
            files.add(Path(v["vtk"]))
    keep = {"record.py"}
    if dest.exists():
        for p in dest.iterdir():
            if p.name not in keep:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    mtimes = {}
    for f in sorted(p for p in files if p.is_file()):
        rel = f.relative_to(world)
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, dest / rel)
        mtimes[str(rel)] = f.stat().st_mtime
    (dest / "mtimes.json").write_text(json.dumps(mtimes, indent=0, sort_keys=True))
    return len(mtimes)


if __name__ == "__main__":
    if sys.argv[1] == "make":
        make(Path(sys.argv[2]))
    else:
        print(copy(Path(sys.argv[2]), Path(sys.argv[3])), "files recorded")
