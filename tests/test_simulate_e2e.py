"""End to end through the installed `snowcal` entry point: init, check, simulate --json, rerun cached."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.liggghts


def _snowcal(*args, timeout=300):
    exe = shutil.which("snowcal")
    cmd = [exe, *args] if exe else [sys.executable, "-m", "calib.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_init_simulate_rerun(tmp_path):
    folder = tmp_path / "e2e"
    r = _snowcal("init", str(folder), "--preset", "tiny")
    assert r.returncode == 0, r.stderr
    r = _snowcal("check", "--study", str(folder))
    assert r.returncode == 0 and "571.25" in r.stdout
    r = _snowcal("simulate", "--study", str(folder), "--set", "X0=1.3e5", "--json")
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout.strip().splitlines()[-1])
    assert row["status"] == "ok" and not row["cached"]
    assert row["values"]["X0"] == 1.3e5
    assert all(math.isfinite(row[k]) for k in ("left_deg", "right_deg", "mean_deg", "height_mm"))
    # the recorded pile in tests/data was made by exactly this command: the engine reproduces it
    rec = json.loads((Path(__file__).parent / "data" / "pile_x0_1.3e5" / "result.json").read_text())
    from calib.runner import liggghts_build

    if rec["build"] == liggghts_build():
        assert row["n_kept"] == rec["observables"]["n_kept"]
        assert row["mean_deg"] == pytest.approx(rec["observables"]["mean_deg"], abs=1e-9)
    r2 = _snowcal("simulate", "--study", str(folder), "--set", "X0=1.3e5", "--json")
    row2 = json.loads(r2.stdout.strip().splitlines()[-1])
    assert row2["cached"] and row2["mean_deg"] == row["mean_deg"] and row2["run_dir"] == row["run_dir"]
