"""Before/after the contact-history fix (#11): the same tiny piles (same seeds) on the old deck, whose
`delete_atoms` renumbers every atom ID at each check, and on the same deck with `compress no`.

Paired by seed: pile i of both arms starts from the same fill. Writes a JSON line per pile to --out and
prints the paired mean shift of sector_mean_deg with its SE. Run with `nice -n 10`.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from calib.model.presets import init_study
from calib.model.study import load
from calib.sim import runner
from calib.sim.deck import render
from calib.sim.spec import deck_context, make_spec

OLD = "f3d2263"
FIXED_LINE = "delete_atoms    region below compress no"


def old_template(folder: Path) -> Path:
    """The deck of commit f3d2263 (IDs renumbered at every check) and the same deck with the fix."""
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(
        ["git", "show", f"{OLD}:templates/funnel.in.j2"], cwd=root, check=True, capture_output=True, text=True
    ).stdout
    (folder / "old.in.j2").write_text(text)
    assert "delete_atoms    region below\n" in text
    (folder / "fixed.in.j2").write_text(text.replace("delete_atoms    region below\n", FIXED_LINE + "\n"))
    return folder


def run_one(spec, template: str, tdir: Path, work: Path) -> dict:
    work.mkdir(parents=True)
    runner.write_geometry(spec, work)
    ctx = deck_context(spec, "bench")
    (work / "in.deck").write_text(render(template, ctx, template_dir=tdir))
    rc, wall, timed_out = runner.execute(spec, work, runner.liggghts_binary())
    status, reason, facts = runner.classify(spec, work, rc, timed_out)
    out = {"status": status, "reason": reason, "wall_s": wall, "steps": facts.get("steps", 0)}
    if status == "ok":
        obs = runner.measure(spec, work, facts.get("n_inserted", 0))
        d = obs.to_dict()
        out.update(sector_mean_deg=d.get("sector_mean_deg"), n_kept=obs.n_kept, height_mm=obs.height_mm)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--piles", type=int, default=4)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--point", default="preset", help="preset | rough (X2=X5=0.8, X3=X6=0.3)")
    ap.add_argument("--out", default="history_shift.jsonl")
    a = ap.parse_args(argv)
    points = {"preset": {}, "rough": {"X2": 0.8, "X5": 0.8, "X3": 0.3, "X6": 0.3}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        init_study(tmp / "tiny", "tiny")
        st = load(tmp / "tiny")
        tdir = old_template(tmp)
        for r in range(a.start, a.start + a.piles):
            spec = make_spec(st, points[a.point], replicate=r, seed_rule="replicate")
            rec = {"point": a.point, "replicate": r, "seed": spec.seed}
            for arm in ("old", "fixed"):
                rec[arm] = run_one(spec, f"{arm}.in.j2", tdir, tmp / f"{arm}-{r}")
            with open(a.out, "a") as f:
                f.write(json.dumps(rec) + "\n")
            print(json.dumps(rec), flush=True)


def summarise(path: str) -> dict:
    """Paired shift fixed - old of sector_mean_deg per point: mean, SD of differences, SE, n."""
    rows = [json.loads(ln) for ln in Path(path).read_text().splitlines() if ln.strip()]
    out = {}
    for p in sorted({r["point"] for r in rows}):
        pairs = [
            (r["old"].get("sector_mean_deg"), r["fixed"].get("sector_mean_deg"))
            for r in rows
            if r["point"] == p and r["old"]["status"] == "ok" and r["fixed"]["status"] == "ok"
        ]
        pairs = np.array([x for x in pairs if None not in x and all(map(math.isfinite, x))], float)
        d = pairs[:, 1] - pairs[:, 0]
        n = len(d)
        out[p] = {
            "n": n,
            "old_mean": pairs[:, 0].mean(),
            "old_sd": pairs[:, 0].std(ddof=1),
            "fixed_mean": pairs[:, 1].mean(),
            "fixed_sd": pairs[:, 1].std(ddof=1),
            "shift": d.mean(),
            "sd_diff": d.std(ddof=1),
            "se_shift": d.std(ddof=1) / math.sqrt(n),
            "corr": float(np.corrcoef(pairs.T)[0, 1]),
        }
    return out


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "summary":
        print(json.dumps(summarise(sys.argv[2]), indent=1))
    else:
        main()
