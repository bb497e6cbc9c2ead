"""run_pile with the real LIGGGHTS engine (tiny preset): statuses, determinism, cache, interruption, sharing.

About 2 minutes on one free core. Every test here is marked `liggghts`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import DATA, set_key

from calib.model.presets import init_study
from calib.model.study import load
from calib.sim import runner
from calib.sim.spec import RunSpec, make_spec

pytestmark = pytest.mark.liggghts


def _small_study(folder: Path, n_grains: int = 250):
    """The tiny preset with fewer grains (a pile in ~4 s) for the process-level tests."""
    init_study(folder, "tiny")
    p = folder / "study.toml"
    p.write_text(set_key(p.read_text(), "n_grains", str(n_grains)))
    return load(folder)


def liggghts_pids_under(folder: Path) -> list[int]:
    """LIGGGHTS/mpirun processes whose working directory lies under `folder`."""
    out = []
    folder = str(folder.resolve())
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            cwd = os.readlink(d / "cwd")
        except OSError:
            continue
        if ("liggghts" in cmd or "mpirun" in cmd) and cwd.startswith(folder):
            out.append(int(d.name))
    return out


def assert_no_liggghts_under(folder: Path, wait_s: float = 10.0) -> None:
    """No LIGGGHTS left under `folder` (killed processes get a moment to be reaped)."""
    deadline = time.time() + wait_s
    while liggghts_pids_under(folder) and time.time() < deadline:
        time.sleep(0.2)
    assert not liggghts_pids_under(folder), "stray LIGGGHTS processes"


@pytest.fixture(scope="module")
def first(session_tiny):
    """The tiny study's default pile, run once for the module in a cache of its own (other modules may
    already have run the same pile in the session study's runs/)."""
    return runner.run_pile(make_spec(session_tiny), session_tiny.root / "runs-first")


def test_pile_ok(first, session_tiny):
    r = first
    assert r.status == "ok", r.reason
    o = r.observables
    for k in ("left_deg", "right_deg", "mean_deg", "sector_mean_deg"):
        assert math.isfinite(o[k]) and 5 < o[k] < 85, (k, o[k])
    assert o["n_inserted"] == 480
    assert 0.1 * 480 <= o["n_kept"] <= 480
    assert o["n_in_funnel"] < 0.2 * 480
    assert 0 < o["height_mm"] < session_tiny.sim_length("outlet_height") * 1000
    assert o["mass_kept_g"] == pytest.approx(o["n_kept"] * 571.25 * math.pi * 3.3e-3**3 / 6 * 1000)
    assert 50 < o["bulk_density_kg_m3"] < 571.25
    assert r.liggghts_s > 0 and r.wall_s >= r.liggghts_s and r.steps > 0
    assert not r.cached
    run = Path(r.run_dir)
    assert run.parent == session_tiny.root / "runs-first" and run.name == r.key
    for f in ("result.json", "spec.json", "in.deck", "final.vtk", "silhouette.png", "screen.txt"):
        assert (run / f).is_file(), f
    assert json.loads((run / "result.json").read_text())["status"] == "ok"
    assert not list(run.parent.glob(".*.tmp-*")), "temporary run folder left behind"


def _discharge_off_the_series(run: Path, n: int) -> tuple[float, float]:
    """(release time printed by the run, discharge time read off series.txt by hand): the first row at
    or after the release with at most 1 % of the grains left in the funnel."""
    screen = (run / "screen.txt").read_text()
    release = float(re.search(r"^SNOWCAL fill_done release_s=(\S+)", screen, flags=re.M).group(1))
    rows = [ln.split() for ln in (run / "series.txt").read_text().splitlines() if ln[:1].isdigit()]
    t = [float(r[0]) for r in rows if float(r[0]) >= release and float(r[3]) <= 0.01 * n]
    return release, t[0] - release


def test_discharge_time_is_the_one_of_the_mass_flow_series(first, session_tiny):
    """The run prints its release time (fill steps after `run 1`); the recorded discharge time equals
    the one read off the run's own series from that time."""
    spec = make_spec(session_tiny)
    release, by_hand = _discharge_off_the_series(Path(first.run_dir), 480)
    assert release == pytest.approx((spec.sim["fill_steps"] + 1) * spec.sim["dt"], rel=1e-9)
    assert first.observables["discharge_s"] == pytest.approx(by_hand, rel=1e-12)
    assert 0.02 < by_hand < 1.0


@pytest.mark.parametrize("effect", ["polydisperse"])
def test_release_time_is_the_fill_time_with_an_effect(tmp_path, session_tiny, effect):
    """With an effect that shrinks the time step the outlet still opens at the study's fill time
    (was 0.131 s instead of 0.2 s with polydisperse 0.25), and discharge is measured from it."""
    from calib.model import effects as E

    st = session_tiny
    spec = make_spec(st, effects={effect: E.params_with(effect, E.get_effect(effect).PROBE)})
    r = runner.run_pile(spec, tmp_path / "runs")
    assert r.status in ("ok", "run-off"), r.reason
    release, by_hand = _discharge_off_the_series(Path(r.run_dir), r.observables["n_inserted"])
    fill = st.simulation["fill_time_s"]
    assert fill <= release <= fill + 2 * spec.sim["dt"]
    assert spec.sim["dt"] < 0.8 * st.timestep
    assert r.observables["discharge_s"] == pytest.approx(by_hand, rel=1e-12)


def test_same_seed_same_pile(first, tmp_path, session_tiny):
    again = runner.run_pile(make_spec(session_tiny), tmp_path / "fresh")
    assert not again.cached and again.key == first.key
    for k in ("left_deg", "right_deg", "mean_deg", "sector_deg", "n_kept", "height_mm", "bulk_density_kg_m3"):
        assert json.dumps(again.observables[k]) == json.dumps(first.observables[k]), k  # NaN-safe, exact
    assert again.steps == first.steps


def test_cached_rerun_starts_no_process(first, session_tiny, monkeypatch):
    def no_process(*a, **k):
        raise AssertionError("a cached run started a process")

    monkeypatch.setattr(runner.subprocess, "Popen", no_process)
    monkeypatch.setattr(runner, "execute", no_process)
    again = runner.run_pile(make_spec(session_tiny), session_tiny.root / "runs-first")
    assert again.cached and again.status == "ok"
    assert json.dumps(again.observables, sort_keys=True) == json.dumps(first.observables, sort_keys=True)
    # a longer timeout is the same run
    longer = dataclasses.replace(make_spec(session_tiny), timeout_s=9999.0)
    assert runner.run_pile(longer, session_tiny.root / "runs-first").cached


def test_crash_is_recorded_with_its_error(tmp_path, session_tiny):
    spec = make_spec(session_tiny)
    bad = dataclasses.replace(spec, values={**spec.values, "X1": 1.5})  # restitution > 1: LIGGGHTS refuses
    r = runner.run_pile(bad, tmp_path / "runs")
    assert r.status == "crashed"
    assert "ERROR" in r.reason and "\n" not in r.reason, r.reason
    assert "estitution" in r.reason, r.reason
    assert r.observables == {}
    rec = json.loads((Path(r.run_dir) / "result.json").read_text())
    assert rec["status"] == "crashed" and rec["reason"] == r.reason
    # a crashed run is cached too, unless retry_failed
    assert runner.run_pile(bad, tmp_path / "runs").cached
    again = runner.run_pile(bad, tmp_path / "runs", retry_failed=True)
    assert not again.cached and again.status == "crashed"
    assert list((tmp_path / "runs").glob(f".{r.key}.failed-*")), "the first attempt's record is kept"


def test_broken_template_is_crashed(tmp_path, session_tiny, monkeypatch):
    orig = runner.render

    def broken(template, ctx, template_dir=None):
        return orig(template, ctx, template_dir).replace(
            "create_box      3 domain", "create_box      3 nowhere"
        )

    monkeypatch.setattr(runner, "render", broken)
    r = runner.run_pile(make_spec(session_tiny), tmp_path / "runs")
    assert (
        r.status == "crashed" and r.reason.startswith("ERROR") and "region ID does not exist" in r.reason
    ), r.reason


def test_jammed_funnel_is_clogged(tmp_path, session_tiny):
    r = runner.run_pile(make_spec(session_tiny, {"X0": 5e5}), tmp_path / "runs")
    assert r.status == "clogged", (r.status, r.reason)
    assert "funnel jammed" in r.reason
    o = r.observables
    assert o["n_in_funnel"] >= 0.2 * o["n_inserted"]
    assert o["n_kept"] + o["n_in_funnel"] <= o["n_inserted"]


def test_cohesionless_slippery_pile_runs_off(tmp_path, session_tiny):
    r = runner.run_pile(
        make_spec(session_tiny, {"X0": 0.0, "X2": 0.05, "X3": 0.0, "X5": 0.05, "X6": 0.0}), tmp_path / "runs"
    )
    assert r.status == "run-off", (r.status, r.reason)
    assert r.observables["n_kept"] < 0.1 * r.observables["n_inserted"]


def test_wall_clock_timeout(tmp_path, session_tiny):
    spec = dataclasses.replace(make_spec(session_tiny), timeout_s=1.0)
    t0 = time.perf_counter()
    r = runner.run_pile(spec, tmp_path / "runs")
    assert time.perf_counter() - t0 < 15
    assert r.status == "timeout" and "timeout_s" in r.reason
    assert_no_liggghts_under(tmp_path)


def test_step_cap_is_timeout(tmp_path, session_tiny):
    spec = make_spec(session_tiny)
    capped = dataclasses.replace(
        spec,
        sim={**spec.sim, "max_steps": spec.sim["fill_steps"] + 1, "min_steps": spec.sim["fill_steps"] + 1},
    )
    r = runner.run_pile(capped, tmp_path / "runs")
    assert r.status == "timeout" and "step cap" in r.reason, r.reason


def _simulate_cmd(folder: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "calib", "simulate", "--study", str(folder), "--json", *extra]


def _finished(folder: Path) -> list[Path]:
    return sorted((folder / "runs").glob("*/result.json"))


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """`snowcal simulate --replicates 4 --jobs 1`, SIGTERM while the second pile runs, then the same again."""
    st = _small_study(tmp_path_factory.mktemp("kill") / "kill")
    folder = st.root
    cmd = _simulate_cmd(folder, "--replicates", "4", "--jobs", "1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while len(_finished(folder)) < 1 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.2)
        time.sleep(1.0)  # the second pile is running now
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert_no_liggghts_under(folder)
    records = {p.parent.name: json.loads(p.read_text()) for p in _finished(folder)}
    leftovers = list((folder / "runs").glob(".*.tmp-*"))
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    return {
        "rc": proc.returncode,
        "err": err,
        "records": records,
        "leftovers": leftovers,
        "rerun": rerun,
        "folder": folder,
    }


def test_killed_batch_stops_cleanly(killed):
    assert killed["rc"] == 130, (killed["rc"], killed["err"])
    assert "resume" in killed["err"]
    assert not killed["leftovers"], "half-written run folder left behind"
    ok = [k for k, r in killed["records"].items() if r["status"] == "ok"]
    assert 1 <= len(ok) <= 2


def test_killed_batch_resumes_with_finished_runs(killed):
    res = killed["rerun"]
    assert res.returncode == 0, res.stderr
    rows = [json.loads(ln) for ln in res.stdout.splitlines()]
    assert len(rows) == 4 and len(_finished(killed["folder"])) == 4
    assert len({r["seed"] for r in rows}) == 4
    ok_before = {k for k, r in killed["records"].items() if r["status"] == "ok"}
    cached = {Path(r["run_dir"]).name for r in rows if r["cached"]}
    assert ok_before <= cached, "finished piles were run again"


def test_interrupted_pile_is_not_recorded(killed):
    """A pile stopped by the interrupt is not an outcome: nothing is cached for it, the rerun runs it."""
    assert all(r["status"] == "ok" for r in killed["records"].values()), [
        (r["status"], r["reason"]) for r in killed["records"].values()
    ]
    rows = [json.loads(ln) for ln in killed["rerun"].stdout.splitlines()]
    assert all(r["status"] == "ok" for r in rows)


def test_two_processes_share_one_cache(tmp_path):
    st = _small_study(tmp_path / "share")
    folder = st.root
    cmd = _simulate_cmd(folder, "--replicates", "2", "--jobs", "1")
    a = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    b = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out_a, err_a = a.communicate(timeout=300)
    out_b, err_b = b.communicate(timeout=300)
    assert a.returncode == 0 and b.returncode == 0, (err_a, err_b)
    rows_a = [json.loads(ln) for ln in out_a.splitlines()]
    rows_b = [json.loads(ln) for ln in out_b.splitlines()]
    runs = folder / "runs"
    dirs = [p for p in runs.iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert len(dirs) == 2, "each pile must be run and stored once"
    assert not [p for p in runs.iterdir() if p.is_dir() and p.name.startswith(".")], "stray temporary folders"
    for ra, rb in zip(rows_a, rows_b):
        assert ra["run_dir"] == rb["run_dir"]
        assert ra["mean_deg"] == rb["mean_deg"] and ra["status"] == rb["status"] == "ok"
        assert ra["cached"] or rb["cached"], "both processes ran the same pile"
    for d in dirs:
        rec = json.loads((d / "result.json").read_text())
        assert rec["key"] == d.name and rec["status"] == "ok"
        assert runner.RunResult.from_dict(rec).observables["n_inserted"] == 250


def test_stale_observables_are_remeasured_without_a_run(tmp_path, monkeypatch):
    """A cached run measured by older code is measured again from its dump; LIGGGHTS is not started."""
    binary = shutil.which("liggghts")
    if binary is None:
        pytest.skip("LIGGGHTS not installed (its build string keys the cache)")
    src = DATA / "pile_x0_1.3e5"
    spec = RunSpec.from_dict(json.loads((src / "spec.json").read_text()))
    key = runner.run_key(spec)
    folder = tmp_path / "runs" / key
    shutil.copytree(src, folder)
    rec = json.loads((folder / "result.json").read_text())
    good = rec["observables"]["mean_deg"]
    rec.update(
        key=key, status="ok", observables_version=0, observables={**rec["observables"], "mean_deg": -1.0}
    )
    (folder / "result.json").write_text(json.dumps(rec))

    def no_process(*a, **k):
        raise AssertionError("re-measuring started LIGGGHTS")

    monkeypatch.setattr(runner, "execute", no_process)
    r = runner.run_pile(spec, tmp_path / "runs", binary)
    assert r.cached and r.status == "ok"
    assert r.observables["mean_deg"] == pytest.approx(good, rel=1e-9)
    assert r.observables_version == runner.observables_version()
    assert (
        json.loads((folder / "result.json").read_text())["observables_version"]
        == runner.observables_version()
    )
