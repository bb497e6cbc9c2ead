"""The whole calibration route with the REAL LIGGGHTS engine on the tiny preset (≈ 50 piles of ~10 s, 2 at
a time).

The tiny study's ranges are narrowed so that piles neither clog nor run off (checked with real runs: in the
tiny apparatus the funnel jams between k = 1.6e5 and 2.0e5 J/m3; every PB12 corner with X0 in 1.0e5–1.4e5
and the preset friction ranges gives a measured pile), and the target is set inside what the tiny piles
produce (their angles are toys, 15–38°, not the paper's 40.75°). The route runs with 3 centre points, at
most 2 outlier rounds and 2 verification piles. What it checks: every stage's files exist, every pile's
status is recorded, a [calibrated] table was written; not the calibrated numbers (tiny piles are too rough
for that).
"""

from __future__ import annotations

import json
import re
import shutil

import pandas as pd
import pytest
from click.testing import CliRunner

pytestmark = pytest.mark.liggghts

needs_liggghts = pytest.mark.skipif(
    shutil.which("liggghts") is None or shutil.which("mpirun") is None, reason="LIGGGHTS/mpirun not installed"
)

TARGET = 24.0  # near the mean of the tiny PB piles (15–38°), so the CCD box straddles it


def tiny_study(tmp_path):
    from calib.model.presets import init_study

    p = init_study(tmp_path / "tiny", "tiny")
    t = p.read_text()
    t = t.replace("angle_deg = 40.75", f"angle_deg = {TARGET}")
    t = re.sub(r"value_J_m3 = [0-9.e+]+", "value_J_m3 = 120000.0", t)
    t = re.sub(r"low_J_m3 = [0-9.e+]+", "low_J_m3 = 100000.0", t)
    t = re.sub(r"high_J_m3 = [0-9.e+]+", "high_J_m3 = 140000.0", t)
    p.write_text(t)
    return p


@needs_liggghts
def test_calibrate_tiny_with_liggghts(tmp_path):
    from calib import route
    from calib.cli import main
    from calib.model.study import load

    path = tiny_study(tmp_path)
    r = CliRunner().invoke(
        main,
        [
            "calibrate",
            "--route",
            "paper",
            "--study",
            str(path),
            "--centre",
            "3",
            "--max-rounds",
            "2",
            "--verify",
            "2",
            "--bounds",
            "clip",
            "--jobs",
            "2",
        ],
    )
    assert r.exit_code == 0, r.output
    res = route.results_dir(load(path))
    for f in [
        "pb/stage.json",
        "pb/effects.csv",
        "pb/runs.csv",
        "pb/pareto.png",
        "ascent/path.csv",
        "ascent/ccd_ranges.json",
        "ascent/ascent.png",
        "ccd/stage.json",
        "ccd/anova.csv",
        "ccd/runs.csv",
        "ccd/group1_qq.png",
        "ccd/contours.png",
        "optimize/stage.json",
        "optimize/verification.csv",
        "optimize/level_set.png",
        "calibrate.json",
    ]:
        assert (res / f).is_file(), f
    for stage in ("pb", "ascent", "ccd", "optimize"):
        name = "verification.csv" if stage == "optimize" else "runs.csv"
        runs = pd.read_csv(res / stage / name)
        assert runs["status"].isin(["ok", "clogged", "run-off", "crashed", "timeout"]).all()
        assert runs["seed"].notna().all() and runs["key"].notna().all()
    pb = pd.read_csv(res / "pb" / "runs.csv")
    assert len(pb) == 12 and (pb["status"] == "ok").all()
    ccd = json.loads((res / "ccd" / "stage.json").read_text())
    k = len(ccd["factors"])
    assert ccd["n_design_runs"] == 2**k + 2 * k + 3
    st = load(path)
    assert set(st.calibrated) == {"X0", "X1", "X2", "X3", "X4", "X5", "X6"}
    assert "[calibrated]" in path.read_text() and "# snowcal study file" in path.read_text()
    opt = json.loads((res / "optimize" / "stage.json").read_text())
    assert opt["verification"]["piles"] == 2
    r = CliRunner().invoke(main, ["report", "--study", str(path)])
    assert r.exit_code == 0, r.output
    html = (res / "report.html").read_text()
    assert "ANOVA" in html and "data:image/png;base64," in html


@needs_liggghts
def test_scan_cohesion_tiny_finds_the_clog(tmp_path):
    """Four real piles across the tiny funnel's jamming cliff (1.6e5–2.0e5 J/m3)."""
    from calib.cli import main

    path = tiny_study(tmp_path)
    r = CliRunner().invoke(
        main,
        [
            "scan-cohesion",
            "--study",
            str(path),
            "--points",
            "4",
            "--low-J-m3",
            "6e4",
            "--high-J-m3",
            "2.7e5",
            "--jobs",
            "2",
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads((path.parent / "results" / "scan" / "stage.json").read_text())
    assert s["cliffs"]["high_side"] == "clogged"
    assert s["suggested_high_J_m3"] < 2.0e5
    assert (path.parent / "results" / "scan" / "scan.png").is_file()
