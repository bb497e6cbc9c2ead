"""CLI of the simulation core: simulate --json keys, check, export."""

from __future__ import annotations

import json
import math
import re

import pytest
from click.testing import CliRunner

from calib.cli import main
from calib.model.study import load

JSON_KEYS = {
    "left_deg",
    "right_deg",
    "mean_deg",
    "sector_sd_deg",
    "height_mm",
    "bulk_density_kg_m3",
    "status",
    "run_dir",
}


@pytest.mark.liggghts
def test_simulate_json(session_tiny):
    res = CliRunner().invoke(main, ["simulate", "--study", str(session_tiny.root), "--json"])
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1
    row = json.loads(lines[0])
    assert JSON_KEYS <= set(row), JSON_KEYS - set(row)
    assert row["status"] == "ok"
    for k in JSON_KEYS - {"status", "run_dir"}:
        assert isinstance(row[k], float) and math.isfinite(row[k]), k
    assert row["run_dir"].startswith(str(session_tiny.root / "runs"))
    assert row["seed"] == 15485863


@pytest.mark.liggghts
def test_simulate_table(session_tiny):
    res = CliRunner().invoke(main, ["simulate", "--study", str(session_tiny.root)])
    assert res.exit_code == 0, res.output
    header = res.stdout.splitlines()[0].split()
    assert header[:3] == ["seed", "status", "sector_mean_deg"]  # the angle compare uses comes first
    assert "height_sim_mm" in header and "height_mm" not in header  # the scale is in the name
    assert "run dir:" in res.stdout


def test_check(tiny_study):
    res = CliRunner().invoke(main, ["check", "--study", str(tiny_study.root)])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert re.search(r"equivalent density \(kg/m3\)\s+571\.25", out)
    assert re.search(r"porosity implied by bulk/ice\s+0\.842", out)
    assert re.search(r"grains\s+480", out)
    assert re.search(r"Rayleigh time step \(s\)\s+4\.23\de-05", out)
    assert not (tiny_study.root / "runs").exists()


def test_export_liggghts(tiny_study):
    res = CliRunner().invoke(main, ["export", "--study", str(tiny_study.root), "--format", "liggghts"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    cmds = [ln for ln in lines if not ln.startswith("#")]
    assert all(ln.startswith("fix m") for ln in cmds) and len(cmds) == 6
    v = tiny_study.values()

    def nums(prefix):
        ln = next(ln for ln in cmds if prefix in ln)
        return [float(t) for t in ln.split(prefix, 1)[1].split()]

    assert nums("youngsModulus peratomtype") == [26e6, 113e6]
    assert nums("poissonsRatio peratomtype") == [0.3, 0.45]
    assert nums("coefficientRestitution peratomtypepair 2") == [v["X1"], v["X4"], v["X4"], v["X4"]]
    assert nums("coefficientFriction peratomtypepair 2") == [v["X2"], v["X5"], v["X5"], v["X5"]]
    assert nums("coefficientRollingFriction peratomtypepair 2") == [v["X3"], v["X6"], v["X6"], v["X6"]]
    k = nums("cohesionEnergyDensity peratomtypepair 2")
    assert k[0] == v["X0"] and k[1] == k[2] == v["X0"] * 1.0
    text = res.stdout
    assert "not yet calibrated" in text and "rolling_friction epsd2" in text and "R*" in text


def test_export_calibrated_and_json(tiny_study, tmp_path):
    p = tiny_study.root / "study.toml"
    p.write_text(p.read_text() + "\n[calibrated]\nX0_J_m3 = 1.2e5\nX2 = 0.45\n")
    res = CliRunner().invoke(main, ["export", "--study", str(p)])
    assert res.exit_code == 0, res.output
    assert "calibrated" in res.stdout.splitlines()[0] and "not yet" not in res.stdout
    assert "cohesionEnergyDensity peratomtypepair 2 120000.0 " in res.stdout
    out = tmp_path / "props.json"
    res = CliRunner().invoke(main, ["export", "--study", str(p), "--format", "json", "--out", str(out)])
    assert res.exit_code == 0 and out.is_file()
    d = json.loads(out.read_text())
    assert d["calibrated"] is True
    assert d["parameters"]["cohesion_snow_snow"] == 1.2e5 and d["parameters"]["friction_snow_snow"] == 0.45
    assert d["equivalent_surface_energy"]["gamma_snow_snow_J_m2"] > 0


def test_init_message(tmp_path):
    res = CliRunner().invoke(main, ["init", str(tmp_path / "s"), "--preset", "tiny"])
    assert res.exit_code == 0
    assert "480 grains of 3.30 mm" in res.stdout
    assert load(tmp_path / "s").name == "s"


@pytest.mark.parametrize("evil", ["x\nshell rm -rf /", "x\r\nshell rm -rf /", "x\n\nshell touch pwned"])
def test_study_name_cannot_inject_into_export(tmp_path, evil):
    """`export` writes the study name into a LIGGGHTS fragment: a newline there must not become a command.

    Either the study refuses the name (exit 2) or the exported text keeps it inside the comment.
    """
    from calib.model.presets import init_study

    folder = tmp_path / "s"
    init_study(folder, "tiny")
    p = folder / "study.toml"
    toml_name = json.dumps(evil)  # a TOML basic string is a JSON string here
    p.write_text(p.read_text().replace('name = "s"', f"name = {toml_name}"))
    res = CliRunner().invoke(main, ["export", "--study", str(folder)])
    if res.exit_code == 2:
        assert "[study] name" in res.output
        return
    assert res.exit_code == 0, res.output
    for ln in res.stdout.rstrip("\n").split("\n"):  # LIGGGHTS splits its input at \n only
        assert ln.startswith("#") or ln.startswith("fix m"), f"injected line {ln!r}"


@pytest.mark.liggghts
def test_simulate_in_a_non_ascii_folder_with_spaces(tmp_path, monkeypatch):
    """LIGGGHTS is run in a folder named `my study ❄ é`: the pile finishes and is cached there."""
    folder = tmp_path / "my study ❄ é"
    assert CliRunner().invoke(main, ["init", str(folder), "--preset", "tiny"]).exit_code == 0
    monkeypatch.chdir(folder)
    res = CliRunner().invoke(main, ["simulate", "--jobs", "1", "--json"])
    assert res.exit_code == 0, res.output
    row = json.loads(res.stdout.splitlines()[-1])
    assert row["status"] == "ok", row["reason"]
    assert math.isfinite(row["sector_mean_deg"])
    assert row["run_dir"].startswith(str(folder / "runs"))
