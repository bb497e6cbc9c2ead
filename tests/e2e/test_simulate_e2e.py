"""End to end through the installed `snowcal` entry point: init, check, simulate --json, rerun cached."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import DATA

pytestmark = pytest.mark.liggghts
RECORDED = DATA / "pile_x0_1.3e5"


def _snowcal(*args, timeout=300):
    exe = shutil.which("snowcal")
    cmd = [exe, *args] if exe else [sys.executable, "-m", "calib", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def _determining(spec: dict) -> dict:
    return {k: v for k, v in spec.items() if k not in ("study_name", "timeout_s")}


def test_init_simulate_rerun(tmp_path):
    from calib.sim.runner import liggghts_build

    rec = json.loads((RECORDED / "result.json").read_text())
    rec_spec = json.loads((RECORDED / "spec.json").read_text())
    folder = tmp_path / "e2e"
    r = _snowcal("init", str(folder), "--preset", "tiny")
    assert r.returncode == 0, r.stderr
    r = _snowcal("check", "--study", str(folder))
    assert r.returncode == 0 and "571.25" in r.stdout
    sets = [a for k, v in rec_spec["values"].items() for a in ("--set", f"{k}={v!r}")]
    r = _snowcal("simulate", "--study", str(folder), *sets, "--json")
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout.strip().splitlines()[-1])
    assert row["status"] == "ok" and not row["cached"]
    assert row["values"] == rec_spec["values"]
    assert all(math.isfinite(row[k]) for k in ("left_deg", "right_deg", "mean_deg", "height_mm"))
    # the recorded pile in tests/data was made with these values: while the build and every number of the
    # spec are the same, the engine reproduces it digit for digit (same seed, same -np)
    new_spec = json.loads((Path(row["run_dir"]) / "spec.json").read_text())
    if rec["build"] == liggghts_build() and _determining(new_spec) == _determining(rec_spec):
        assert Path(row["run_dir"]).name == rec["key"]
        assert row["n_kept"] == rec["observables"]["n_kept"]
        assert row["height_mm"] == rec["observables"]["height_mm"]
        assert row["mean_deg"] == pytest.approx(rec["observables"]["mean_deg"], abs=1e-9)
    r2 = _snowcal("simulate", "--study", str(folder), *sets, "--json")
    row2 = json.loads(r2.stdout.strip().splitlines()[-1])
    assert row2["cached"] and row2["mean_deg"] == row["mean_deg"] and row2["run_dir"] == row["run_dir"]
