"""The recommended route (seek) end to end through `snowcal calibrate`, REAL engine, tiny preset.

Five tiny piles (~10 s each, one at a time): a two-value design inside X0 1.0e5–1.4e5 (piles neither clog
nor run off there), then one verification batch of three at the root. The target 25° lies inside what these
piles give (about 16–32°) and the tolerance is loose (12°), so the stage can end reached on so few piles. What
it checks: the CLI default route is seek, every pile's status is recorded, the stage's files and stage.json
are written and its summary printed; not the calibrated number (tiny piles are too rough for that).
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


@needs_liggghts
def test_calibrate_default_route_seeks_on_tiny_with_liggghts(tmp_path, monkeypatch):
    from calib import route
    from calib.cli import main
    from calib.model.presets import init_study
    from calib.model.study import load

    p = init_study(tmp_path / "tiny", "tiny")
    t = p.read_text().replace("angle_deg = 40.75", "angle_deg = 25.0")
    t = re.sub(r"low_J_m3 = [0-9.e+]+", "low_J_m3 = 100000.0", t)
    p.write_text(re.sub(r"high_J_m3 = [0-9.e+]+", "high_J_m3 = 140000.0", t))
    small = route.SeekOptions(points=2, batch=3, tolerance_deg=12.0, budget=5)
    monkeypatch.setattr(route, "run_seek_route", _with_options(route.run_seek_route, small))
    r = CliRunner().invoke(main, ["calibrate", "--study", str(p), "--jobs", "1"])
    assert r.exit_code == 0, r.output
    assert "seek 25 deg by X0" in r.output and "route seek finished" in r.output
    st = load(p)
    res = route.read_stage(st, "seek", "test")
    runs = pd.read_csv(route.results_dir(st, "seek") / "runs.csv")
    assert res.piles == len(runs) <= 5 and runs["status"].notna().all()
    assert set(runs["phase"]) <= {"design", "step", "verify"}
    assert (route.results_dir(st, "seek") / "seek.png").is_file()
    total = json.loads((route.results_dir(st) / "calibrate.json").read_text())
    assert total["route"] == "seek" and total["piles"] == res.piles
    if res.target_reached:
        assert st.calibrated["X0"] == pytest.approx(res.value)
        assert res.verification["half_width_deg"] <= 12.0


def _with_options(fn, options):
    """run_seek_route with the test's small options (the CLI passes the defaults)."""

    def wrapped(*a, **kw):
        return fn(*a, **{**kw, "options": options})

    return wrapped
