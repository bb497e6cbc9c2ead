"""Faults a user's machine produces, injected into real LIGGGHTS runs of the tiny preset (250 grains):
a LIGGGHTS killed from outside, snowcal killed mid-batch, a corrupted record or dump, a full disk, a
missing program. Each case checks the exit code, the one-line message, that nothing finished is lost
and that nothing wrong is reused; no case ends in a traceback.
"""

from __future__ import annotations

import json
import os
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
from calib.sim import cache, faults, runner
from calib.sim.spec import make_spec

SNOWCAL = [sys.executable, "-m", "calib"]
MACHINE = faults.MachineError.exit_code


def _simulate(folder: Path, *extra: str) -> list[str]:
    return [*SNOWCAL, "simulate", "--study", str(folder), "--json", "--jobs", "1", *extra]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A 250-grain tiny study with its default pile run once; tests copy it (study and cache)."""
    folder = tmp_path_factory.mktemp("faults") / "clean"
    init_study(folder, "tiny")
    p = folder / "study.toml"
    p.write_text(set_key(p.read_text(), "n_grains", "250"))
    res = runner.run_pile(_spec(folder), folder / "runs")
    assert res.status == "ok", res.reason
    return folder, res


def _spec(folder: Path):
    """The spec of `snowcal simulate`'s first pile (replicate 0)."""
    return make_spec(load(folder), replicate=0, seed_rule="replicate")


def _copy(clean, dest: Path, runs: bool = True) -> Path:
    src, _ = clean
    shutil.copytree(src, dest, ignore=None if runs else shutil.ignore_patterns("runs"))
    return dest


def _error_line(stderr: str) -> str:
    """The one `error:` line of a failed command (progress lines may stand beside it), no traceback."""
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, stderr
    return lines[0]


def _records(folder: Path) -> dict[str, str]:
    return {
        p.parent.name: json.loads(p.read_text())["status"] for p in (folder / "runs").glob("*/result.json")
    }


def _temporaries(folder: Path) -> list[Path]:
    return [p for p in (folder / "runs").glob(".*.tmp-*")]


def _processes_under(folder: Path, names=("liggghts", "mpirun")) -> list[tuple[int, int, str]]:
    """(pid, ppid, program) of the LIGGGHTS/mpirun processes working under `folder`."""
    out = []
    for d in Path("/proc").iterdir():
        try:
            argv0 = (d / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
            cwd = os.readlink(d / "cwd")
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if Path(argv0).name in names and cwd.startswith(str(folder.resolve())):
            out.append((int(d.name), ppid, Path(argv0).name))
    return out


def _wait_for(folder: Path, name: str = "liggghts", timeout_s: float = 120.0) -> tuple[int, int]:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        found = [(pid, ppid) for pid, ppid, prog in _processes_under(folder) if prog == name]
        if found:
            return found[0]
        time.sleep(0.1)
    raise AssertionError(f"no {name} started under {folder}")


def _none_left(folder: Path, wait_s: float = 10.0) -> bool:
    deadline = time.time() + wait_s
    while _processes_under(folder) and time.time() < deadline:
        time.sleep(0.2)
    return not _processes_under(folder)


@pytest.mark.liggghts
def test_liggghts_killed_from_outside_is_retried_not_recorded(clean, tmp_path):
    """SIGKILL to one LIGGGHTS (as the OOM killer does): exit 75 with one line, the other pile kept, no
    'crashed' record; the next run runs the killed pile."""
    folder = _copy(clean, tmp_path / "st")  # replicate 0 is cached, replicate 1 runs and is killed
    key0 = clean[1].key
    proc = subprocess.Popen(
        _simulate(folder, "--replicates", "2"), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        pid, _ = _wait_for(folder)
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    line = _error_line(err.decode())
    assert proc.returncode == MACHINE, line
    assert "1 of 2 piles did not finish" in line and "SIGKILL from outside" in line, line
    assert "1 finished pile is kept" in line and "run the same command again" in line, line
    assert _records(folder) == {key0: "ok"} and not _temporaries(folder)
    rerun = subprocess.run(
        _simulate(folder, "--replicates", "2"), capture_output=True, text=True, timeout=300
    )
    assert rerun.returncode == 0 and "Traceback" not in rerun.stderr, rerun.stderr
    rows = [json.loads(ln) for ln in rerun.stdout.splitlines()]
    assert [r["status"] for r in rows] == ["ok", "ok"] and [r["cached"] for r in rows] == [True, False]


@pytest.mark.liggghts
def test_killed_snowcal_takes_its_liggghts_along_and_a_live_run_is_never_deleted(clean, tmp_path):
    """SIGKILL to snowcal mid-pile: its mpirun and LIGGGHTS die too (parent-death signal). A run whose
    lock is still held (here by `flock`, as by a live LIGGGHTS) keeps its folder until it ends."""
    folder = _copy(clean, tmp_path / "st", runs=False)
    key = clean[1].key
    proc = subprocess.Popen(_simulate(folder), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _, mpirun = _wait_for(folder)
        held = [os.readlink(f) for f in Path(f"/proc/{mpirun}/fd").iterdir()]
        assert str(folder / "runs" / f".{key}.lock") in held, "mpirun does not hold the run's lock"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert _none_left(folder), f"orphaned LIGGGHTS: {_processes_under(folder)}"
    left = _temporaries(folder)
    assert len(left) == 1 and not _records(folder)  # the dead run's folder, nothing recorded
    holder = subprocess.Popen(["flock", str(folder / "runs" / f".{key}.lock"), "sleep", "3"])
    time.sleep(0.5)
    rerun = subprocess.Popen(_simulate(folder), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.5)
    assert left[0].is_dir() and rerun.poll() is None, "a rerun touched the folder of a run still alive"
    holder.wait(timeout=10)
    out, err = rerun.communicate(timeout=300)
    assert rerun.returncode == 0 and "Traceback" not in err, err
    row = json.loads(out)
    assert row["status"] == "ok" and row["mean_deg"] == clean[1].observables["mean_deg"]
    assert not _temporaries(folder) and _records(folder) == {key: "ok"}


@pytest.mark.liggghts
def test_truncated_record_is_set_aside_and_run_again(clean, tmp_path):
    folder = _copy(clean, tmp_path / "st")
    run = folder / "runs" / clean[1].key
    text = (run / "result.json").read_text()
    (run / "result.json").write_text(text[: len(text) // 2])
    res = subprocess.run(_simulate(folder), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    row = json.loads(res.stdout)
    assert not row["cached"] and row["status"] == "ok"
    assert row["mean_deg"] == clean[1].observables["mean_deg"]
    notes = [w for w in row["warnings"] if "set aside" in w]
    assert len(notes) == 1 and "result.json is unreadable" in notes[0], row["warnings"]
    (moved,) = (folder / "runs" / cache.QUARANTINE).iterdir()
    assert str(moved) in notes[0] and (moved / "result.json").read_text() == text[: len(text) // 2]


@pytest.mark.liggghts
def test_runs_lists_an_emptied_record_as_set_aside(clean, tmp_path):
    folder = _copy(clean, tmp_path / "st")
    run = folder / "runs" / clean[1].key
    (run / "result.json").write_text("")
    res = subprocess.run(
        [*SNOWCAL, "runs", "--study", str(folder)], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert "1 runs: 1 set-aside" in res.stdout and cache.QUARANTINE in res.stdout, res.stdout
    assert not run.exists() and len(list((folder / "runs" / cache.QUARANTINE).iterdir())) == 1


@pytest.mark.liggghts
def test_corrupt_dump_at_remeasure_is_set_aside_and_run_again(clean, tmp_path):
    """A dump damaged after it was recorded, found when a code update re-measures the cache: the pile is
    run again, never measured as a run-off."""
    folder = _copy(clean, tmp_path / "st")
    run = folder / "runs" / clean[1].key
    rec = json.loads((run / "result.json").read_text())
    cache.write_record(run, {**rec, "observables_version": "0"})  # as measured by older code
    (run / "final.vtk").write_bytes(os.urandom(100))
    res = subprocess.run(_simulate(folder), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    row = json.loads(res.stdout)
    assert row["status"] == "ok" and not row["cached"], row
    assert row["mean_deg"] == clean[1].observables["mean_deg"]
    assert any("final.vtk does not match its checksum" in w and "set aside" in w for w in row["warnings"])


@pytest.mark.liggghts
@pytest.mark.parametrize("damage", ["truncated", "random bytes"])
def test_corrupt_dump_of_an_old_record_is_never_measured(clean, tmp_path, monkeypatch, damage):
    """A record from before checksums (trusted as it is) whose dump is damaged: re-measuring sets the run
    aside and starts a new run (stopped here by a stand-in for LIGGGHTS) instead of saving a run-off."""
    folder = _copy(clean, tmp_path / "st")
    run = folder / "runs" / clean[1].key
    rec = json.loads((run / "result.json").read_text())
    old = {k: v for k, v in rec.items() if k not in ("files", "digest")}
    (run / "result.json").write_text(json.dumps({**old, "observables_version": 0}))
    vtk = (run / "final.vtk").read_bytes()
    (run / "final.vtk").write_bytes(vtk[: len(vtk) // 2] if damage == "truncated" else os.urandom(100))

    class Started(Exception):
        pass

    def stand_in(*a, **k):
        raise Started

    monkeypatch.setattr(runner, "execute", stand_in)
    with pytest.raises(Started):
        runner.run_pile(_spec(folder), folder / "runs")
    assert not run.exists()
    (moved,) = (folder / "runs" / cache.QUARANTINE).iterdir()
    assert json.loads((moved / "result.json").read_text())["status"] == "ok"  # never saved as a run-off


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MB tmpfs: room for the study and two tiny piles, not a third."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(disk)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here ({mounted.stderr.decode().strip()})")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


def _fill(disk: Path) -> None:
    """Write into `disk` until it is full."""
    with open(disk / "filler", "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError as err:
            assert faults.is_disk_full(err), err


@pytest.mark.liggghts
def test_full_disk_stops_the_batch_and_keeps_the_finished_runs(clean, small_disk):
    folder = _copy(clean, small_disk / "st")  # replicate 0 cached
    key0 = clean[1].key
    proc = subprocess.Popen(
        _simulate(folder, "--replicates", "3"), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        _wait_for(folder)  # replicate 1 runs: the disk fills under it
        _fill(small_disk)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    line = _error_line(err.decode())
    assert proc.returncode == MACHINE, line
    assert line.startswith(f"error: disk full: {folder / 'runs'} ran out of space while pile"), line
    need = f"a pile of 250 grains needs about {faults.pile_bytes(250) / 1e6:.2f} MB"
    assert need in line and "finished runs are kept" in line, line
    assert _records(folder) == {key0: "ok"} and not _temporaries(folder)
    assert cache.read_record(folder / "runs" / key0)[1] == ""  # the finished run is whole
    assert _none_left(folder)
    # with the disk still full, the next run starts no pile and says how much room one needs
    again = subprocess.run(_simulate(folder, "--replicates", "3"), capture_output=True, text=True, timeout=60)
    line = _error_line(again.stderr)
    assert again.returncode == MACHINE and "has too little space to start pile" in line, line
    assert _records(folder) == {key0: "ok"} and not _temporaries(folder)


@pytest.mark.liggghts
def test_missing_program_is_a_machine_failure(clean, tmp_path):
    """A LIGGGHTS that mpirun cannot start (its interpreter gone): one line, exit 75, nothing recorded."""
    folder = _copy(clean, tmp_path / "st", runs=False)
    fake = tmp_path / "liggghts"
    fake.write_text("#!/nonexistent/sh\n")
    fake.chmod(0o755)
    res = subprocess.run(
        _simulate(folder),
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "SNOWCAL_LIGGGHTS": str(fake)},
    )
    line = _error_line(res.stderr)
    assert res.returncode == MACHINE and "mpirun could not start LIGGGHTS" in line, line
    assert not _records(folder) and not _temporaries(folder)


def test_signals_from_outside_are_told_from_crashes():
    assert faults.external_signal(137, "mpirun noticed ... exited on signal 9 (Killed).") == signal.SIGKILL
    assert faults.external_signal(-9, "") == signal.SIGKILL  # mpirun itself killed
    assert faults.external_signal(131, "mpirun was unable to launch") is None  # mpirun's own code
    assert faults.external_signal(1, "x exited on signal 9 (Killed).") == signal.SIGKILL
    assert faults.external_signal(139, "exited on signal 11") is None  # the engine's own crash
    assert faults.external_signal(134, "exited on signal 6 (Aborted).") is None
    assert faults.external_signal(1, "ERROR: Illegal fix") is None
    assert faults.external_signal(0, "") is None


def test_recorded_runs_without_checksums_still_load():
    """Records from before checksums (tests/data) are trusted as before."""
    recs = sorted(DATA.glob("**/runs/*/result.json")) + sorted(DATA.glob("pile_*/result.json"))
    assert len(recs) > 100
    for rec in recs:
        res, problem = runner.load_cached(rec.parent, retry_failed=False)
        assert res is not None and problem == "", (rec, problem)


def test_checksum_catches_an_edit(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "series.txt").write_text("1 2 3\n")
    cache.write_record(run, {"key": "k", "status": "ok", "mean_deg": 30.0})
    assert cache.read_record(run)[1] == ""
    rec = json.loads((run / "result.json").read_text())
    (run / "result.json").write_text(json.dumps({**rec, "mean_deg": 31.0}))
    assert cache.read_record(run) == (None, "result.json does not match its checksum")
    cache.write_record(run, {"key": "k", "status": "ok"})
    (run / "series.txt").write_text("1 2 4\n")
    assert cache.read_record(run) == (None, "series.txt does not match its checksum")


def _batch_of_three(monkeypatch, tmp_path, errors: dict):
    """run_batch over three specs of a tiny study, piles replaced by stand-ins: an ok result each,
    or the error `errors` gives for its index."""
    from calib.sim import batch

    init_study(tmp_path / "st", "tiny")
    specs = [make_spec(load(tmp_path / "st"), replicate=r, seed_rule="replicate") for r in range(3)]
    index = {s.seed: i for i, s in enumerate(specs)}

    def run_pile(spec, runs_dir, binary, retry_failed):
        i = index[spec.seed]
        if i in errors:
            raise errors[i]
        return runner.RunResult(
            key=f"k{i}", status="ok", reason="", run_dir="", seed=spec.seed, np=1, build="", values={}
        )

    monkeypatch.setattr(batch, "run_pile", run_pile)
    monkeypatch.setattr(batch, "liggghts_binary", lambda: "liggghts")
    return lambda **kw: batch.run_batch(specs, tmp_path / "runs", jobs=1, **kw)


def test_on_failure_record_keeps_a_failed_pile_but_never_a_machine_failure(monkeypatch, tmp_path):
    """The one run path: on_failure="record" turns a pile that raised into a 'crashed' result; by default
    the error stops the batch; a machine failure is never recorded (the batch raises one line at its end)."""
    run = _batch_of_three(monkeypatch, tmp_path, {1: ValueError("degenerate silhouette")})
    res = run(on_failure="record")
    assert [r.status for r in res] == ["ok", "crashed", "ok"]
    assert res[1].reason == "measuring the pile failed: ValueError: degenerate silhouette"
    with pytest.raises(ValueError, match="degenerate silhouette"):
        run()
    with pytest.raises(ValueError, match="on_failure 'skip': expected one of raise, record"):
        run(on_failure="skip")
    run = _batch_of_three(
        monkeypatch, tmp_path / "m", {1: faults.MachineError("pile k1: LIGGGHTS was killed")}
    )
    with pytest.raises(
        faults.MachineError, match=r"^1 of 3 piles did not finish: pile k1: .*2 finished piles"
    ):
        run(on_failure="record")
    run = _batch_of_three(monkeypatch, tmp_path / "d", {0: faults.DiskFull("disk full: x")})
    with pytest.raises(faults.DiskFull, match="^disk full: x$"):
        run(on_failure="record")
