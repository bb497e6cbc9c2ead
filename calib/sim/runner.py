"""Run one LIGGGHTS pile as a subprocess in a cache directory keyed by everything that determines it."""

from __future__ import annotations

import functools
import hashlib
import inspect
import json
import math
import os
import re
import shutil
import signal
import subprocess
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calib.errors import UserError
from calib.jsonsafe import plain
from calib.measure import observables
from calib.sim import cache, faults, geometry
from calib.sim.deck import render
from calib.sim.spec import RunSpec, deck_context

TEMPLATE = "funnel.in.j2"
# The measurement of a settled pile: when it changes, cached runs are re-measured from their dump.
# Bump by hand for a change outside these sources; every edit of them is caught by observables_version().
OBSERVABLES_VERSION = 3

# LIGGGHTS process groups still running in this process, so an interrupted batch can stop them;
# while a batch stops (_STOPPING), no new one starts.
_LIVE: set[int] = set()
_KILLED: set[int] = set()
_LIVE_LOCK = threading.Lock()
_STOPPING = threading.Event()


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by kill_live_runs: not an outcome, nothing is recorded."""


def kill_live_runs() -> None:
    """Kill every LIGGGHTS process group this process started and that is still running; until
    allow_runs(), a run about to start is stopped instead."""
    with _LIVE_LOCK:
        _STOPPING.set()
        for pgid in list(_LIVE):
            _KILLED.add(pgid)
            try:
                os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            _LIVE.discard(pgid)


def allow_runs() -> None:
    """End the stop begun by kill_live_runs (a stopped batch has finished its teardown)."""
    _STOPPING.clear()


@dataclass
class RunResult:
    """The record of one run: status (ok, clogged, run-off, crashed, timeout) and reason always;
    observables when a pile was measured."""

    key: str
    status: str
    reason: str
    run_dir: str
    seed: int
    np: int
    build: str
    values: dict
    wall_s: float = math.nan
    liggghts_s: float = math.nan
    steps: int = 0
    observables: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    observables_version: int | str = 0
    cached: bool = False
    notices: list = field(default_factory=list)  # what the cache did (a record set aside): not stored

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("cached")
        d.pop("notices")
        return d

    @classmethod
    def from_dict(cls, d: dict, cached: bool = False) -> RunResult:
        known = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in d.items() if k in known}, cached=cached)

    def flat(self) -> dict:
        """One table row: status, parameters and the headline observables."""
        row = {"key": self.key, "status": self.status, "reason": self.reason, "seed": self.seed}
        row.update(self.values)
        obs = self.observables
        for k in (
            "left_deg",
            "right_deg",
            "mean_deg",
            "sector_mean_deg",
            "sector_sd_deg",
            "height_mm",
            "mass_kept_g",
            "bulk_density_kg_m3",
            "discharge_s",
            "n_kept",
            "n_inserted",
            "image_r2",
            "traditional_deg",
        ):
            row[k] = obs.get(k, math.nan)
        row["run_dir"] = self.run_dir
        return row


# ---- environment ---------------------------------------------------------------------------------


def liggghts_binary() -> str:
    """Path of the LIGGGHTS executable (env SNOWCAL_LIGGGHTS overrides), or a UserError with the fix."""
    exe = os.environ.get("SNOWCAL_LIGGGHTS", "liggghts")
    path = shutil.which(exe)
    if path is None:
        raise UserError(
            f"LIGGGHTS binary {exe!r} not found on PATH; install it with "
            "`apt-get install liggghts` (or set SNOWCAL_LIGGGHTS)"
        )
    if shutil.which("mpirun") is None:
        raise UserError("mpirun not found on PATH; install OpenMPI (`apt-get install openmpi-bin`)")
    return path


@functools.lru_cache(maxsize=4)
def liggghts_build(binary: str | None = None) -> str:
    """A stable identity of the LIGGGHTS build: Debian package version and binary digest."""
    binary = binary or liggghts_binary()
    version = "unknown"
    try:
        out = subprocess.run(
            ["dpkg-query", "-W", "-f", "${Version}", "liggghts"], capture_output=True, text=True, timeout=20
        )
        if out.returncode == 0 and out.stdout.strip():
            version = out.stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        pass
    digest = hashlib.sha256(Path(binary).read_bytes()).hexdigest()[:12]
    return f"liggghts-{version}-{digest}"


def deck_digest(spec: RunSpec) -> str:
    """Digest of the deck this spec renders to, comments left out: a template edit that changes no
    command keeps every cached run, one that does change a command is a different run."""
    text = render(TEMPLATE, deck_context(spec, "KEY"))
    body = "\n".join(ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#"))
    return hashlib.sha256(body.encode()).hexdigest()[:12]


def run_key(spec: RunSpec) -> str:
    return spec.key(liggghts_build(), deck_digest(spec))


# ---- one run ------------------------------------------------------------------------------------


def write_geometry(spec: RunSpec, folder) -> tuple[Path, Path]:
    """The solid platform and the funnel of the simulated apparatus as STL (metres)."""
    a = spec.apparatus
    folder = Path(folder)
    n = spec.sim.get("wall_segments", geometry.REFERENCE_SEGMENTS)
    d = {k: geometry.polygon_diameter(a[k], n) for k in ("platform_diameter", "funnel_top_diameter")}
    return (
        geometry.platform_stl(
            folder / "platform.stl", d["platform_diameter"], a["platform_thickness"], segments=n
        ),
        geometry.funnel_stl(
            folder / "funnel.stl",
            d["funnel_top_diameter"],
            geometry.polygon_diameter(a["funnel_outlet_diameter"], n),
            a["funnel_height"],
            a["outlet_height"],
            segments=n,
        ),
    )


def write_inputs(spec: RunSpec, folder: Path, key: str) -> Path:
    """Geometry STLs, the rendered deck and the spec into `folder`; returns the deck path."""
    write_geometry(spec, folder)
    deck = folder / "in.deck"
    deck.write_text(render(TEMPLATE, deck_context(spec, key)))
    _atomic_json(folder / "spec.json", spec.to_dict())
    return deck


def _atomic_json(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    tmp.write_text(json.dumps(plain(data, finite_only=False), indent=1, allow_nan=True))
    os.replace(tmp, path)


def mpirun_command(np: int, binary: str) -> list[str]:
    """The command line of every LIGGGHTS run: `mpirun ... liggghts -in in.deck -log log.liggghts`."""
    cmd = ["mpirun"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--allow-run-as-root")
    # --bind-to none: separate mpirun calls otherwise all bind to core 0
    # The screen goes to stdout, captured in screen.txt: with `-screen FILE` an abort loses the
    # buffered ERROR line, and the screen-off option crashes on STL reads.
    cmd += ["--bind-to", "none", "-np", str(np), binary, "-in", "in.deck", "-log", "log.liggghts"]
    return cmd


_ERROR = re.compile(r"^(ERROR.*|.*ERROR on proc.*)$", re.M)


_SIGNAL = re.compile(r"Signal: ([^\n(]+?) \((\d+)\)")
_FRAME = re.compile(r"libliggghts\.so[^(]*\((_Z[^+)]+)")


def first_error(folder: Path) -> str:
    """LIGGGHTS' first ERROR line in screen.txt or log.liggghts, or the signal it died of ("": none)."""
    for name in ("screen.txt", "log.liggghts"):
        p = folder / name
        if p.is_file():
            m = _ERROR.search(p.read_text(errors="replace"))
            if m:
                return m.group(1).strip()[:300]
    p = folder / "screen.txt"
    text = p.read_text(errors="replace") if p.is_file() else ""
    sig = _SIGNAL.search(text)
    if sig:  # a crash inside the engine: its signal and innermost LIGGGHTS function
        frame = _FRAME.search(text)
        where = f" in {frame.group(1)}" if frame else ""
        return f"LIGGGHTS died of {sig.group(1)} (signal {sig.group(2)}){where}; see screen.txt"[:300]
    return ""


_first_error = first_error  # the name classify calls: observables_version() digests classify's source


def _snowcal_lines(folder: Path) -> list[str]:
    p = folder / "screen.txt"
    if not p.is_file():
        return []
    return [
        ln[len("SNOWCAL ") :].strip()
        for ln in p.read_text(errors="replace").splitlines()
        if ln.startswith("SNOWCAL ")
    ]


def execute(
    spec: RunSpec, folder: Path, binary: str, lock_fd: int | None = None
) -> tuple[int | None, float, bool]:
    """Run a pile's LIGGGHTS in `folder`; returns (return code, wall seconds, timed out)."""
    return launch(folder, spec.np, spec.timeout_s, binary, lock_fd)


def launch(
    folder: Path, ranks: int, timeout_s: float, binary: str | None = None, lock_fd: int | None = None
) -> tuple[int | None, float, bool]:
    """The one place LIGGGHTS starts, for piles and verification decks alike: `in.deck` in `folder` on
    `ranks` MPI processes (mpirun_command; screen to screen.txt), in its own process group, stopped by
    the kernel if this process dies, holding the run's lock descriptor `lock_fd` while it lives; killed
    at `timeout_s`. Returns (return code, wall seconds, timed out)."""
    cmd = mpirun_command(ranks, binary or liggghts_binary())
    t0 = time.perf_counter()
    with open(folder / "screen.txt", "wb") as out, _LIVE_LOCK:
        if _STOPPING.is_set():
            raise RunInterrupted(f"run in {folder} was not started: the batch is stopping")
        try:
            proc = subprocess.Popen(
                cmd,
                cwd=folder,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                pass_fds=() if lock_fd is None else (lock_fd,),
                preexec_fn=faults.die_with_parent(os.getpid()),
            )
        except OSError as err:
            raise faults.missing_program(err, cmd[0], folder.name) from None
        _LIVE.add(proc.pid)
    try:
        rc = proc.wait(timeout=timeout_s)
        timed_out = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        rc, timed_out = None, True
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise
    finally:
        with _LIVE_LOCK:
            _LIVE.discard(proc.pid)
    if proc.pid in _KILLED:
        _KILLED.discard(proc.pid)
        raise RunInterrupted(f"run in {folder} was interrupted")
    return rc, time.perf_counter() - t0, timed_out


def classify(spec: RunSpec, folder: Path, rc: int | None, timed_out: bool) -> tuple[str, str, dict]:
    """Outcome of a finished process: (status, reason, facts parsed from the screen)."""
    lines = _snowcal_lines(folder)
    facts: dict = {"steps": 0}
    for ln in lines:
        if ln.startswith("inserted "):
            facts["n_inserted"] = int(float(ln.split()[1]))
        elif ln.startswith("fill_done"):
            kv = dict(p.split("=", 1) for p in ln.split()[1:] if "=" in p)
            if "release_s" in kv:
                facts["release_s"] = float(kv["release_s"])
        elif ln.startswith("stop="):
            facts["stop"] = ln[5:]
        elif ln.startswith("check "):
            kv = dict(p.split("=", 1) for p in ln.split()[1:] if "=" in p)
            facts["steps"] = int(float(kv.get("step", 0)))
            facts["last_check"] = kv
    if timed_out:
        return "timeout", f"wall-clock timeout after {spec.timeout_s:g} s (timeout_s)", facts
    if rc != 0 or "done" not in lines:
        err = _first_error(folder)
        why = err or f"LIGGGHTS exited with code {rc} before finishing; see screen.txt"
        return "crashed", why, facts
    n_ins = facts.get("n_inserted", 0)
    if n_ins == 0:
        return "crashed", "no grains were inserted (fill region too small?)", facts
    if facts.get("stop") == "capped":
        try:
            left = float(facts.get("last_check", {}).get("atoms", "nan"))
        except ValueError:
            left = math.nan
        if left < spec.sim["runoff_fraction"] * n_ins:
            # fewer grains left anywhere than a pile needs: a run-off, whatever the last ones still do
            return "ok", "", facts
        return "timeout", _CAPPED.format(spec.sim["max_steps"]), facts
    return "ok", "", facts


_CAPPED = "step cap {} (max_time_s) reached before the pile settled"


def measure(
    spec: RunSpec, folder: Path, n_inserted: int, release_s: float | None = None
) -> observables.PileObservables:
    """Observables of the final snapshot: sectors from coordinates, image angles from the silhouette.
    release_s: the simulated time the outlet opened, as the run printed it (default: read from the
    run's screen.txt); a run that did not print it has no discharge time."""
    a = spec.apparatus
    r_plat = a["platform_diameter"] / 2
    grains = observables.read_vtk(folder / "final.vtk")
    observables.save_npz(grains, folder / "final.npz")
    kept = observables.on_platform(grains.select(grains.xyz[:, 2] <= a["outlet_height"]), r_plat)
    in_funnel = int(np.sum(grains.xyz[:, 2] > a["outlet_height"])) if len(grains) else 0
    # from each sphere's own radius (polydisperse grains); overlapping clump spheres are counted whole
    mass = float(np.sum(spec.material["density"] * 4.0 / 3.0 * math.pi * kept.radius**3))
    volume = observables.pile_volume(kept, r_plat)
    series = observables.read_series(folder / "series.txt")
    release = release_time(folder) if release_s is None else release_s
    obs = observables.PileObservables(
        n_inserted=n_inserted,
        n_kept=len(kept),
        n_in_funnel=in_funnel,
        mass_kept_g=mass * 1000.0,
        height_mm=float(np.max(kept.xyz[:, 2] + kept.radius) * 1000.0) if len(kept) else 0.0,
        bulk_density_kg_m3=mass / volume if volume > 0 else math.nan,
        sector=observables.sector_angles(kept, r_plat),
        surface=observables.surface_angles(kept, r_plat),
        discharge_s=(
            observables.discharge_time(series, release, n_inserted) if math.isfinite(release) else math.nan
        ),
    )
    if not math.isfinite(release):
        obs.warnings.append(
            "the run did not print its release time (a deck from an older template): no discharge time"
        )
    if len(kept) >= 10:
        img, mm_per_px, row0 = observables.silhouette(kept, r_plat, a["platform_thickness"])
        cv2.imwrite(str(folder / "silhouette.png"), img)
        try:
            angles = measure_silhouette(img, mm_per_px, row0, folder)
        except Exception as err:  # a pile that cannot be measured has no angle, never a made-up one
            angles = {
                "left_deg": math.nan,
                "right_deg": math.nan,
                "mean_deg": math.nan,
                "warnings": [f"image measurement of the silhouette failed: {type(err).__name__}: {err}"],
            }
        obs.left_deg, obs.right_deg, obs.mean_deg = (
            angles["left_deg"],
            angles["right_deg"],
            angles["mean_deg"],
        )
        obs.image_r2 = angles.get("r2", math.nan)
        obs.traditional_deg = angles.get("traditional_deg", math.nan)
        obs.warnings.extend(angles.get("warnings", []))
    return obs


def release_time(folder: Path) -> float:
    """The simulated time the outlet opened, read from the run's `SNOWCAL fill_done release_s=` line."""
    for ln in _snowcal_lines(Path(folder)):
        if ln.startswith("fill_done"):
            kv = dict(p.split("=", 1) for p in ln.split()[1:] if "=" in p)
            if "release_s" in kv:
                return float(kv["release_s"])
    return math.nan


def measure_silhouette(
    img: np.ndarray, mm_per_px: float, platform_row: int, folder: Path | None = None
) -> dict:
    """The image method of calib.repose on a DEM silhouette (debug overlay kept beside it)."""
    from calib.measure import repose

    res = repose.measure_mask(img > 127, mm_per_px=mm_per_px, platform_row=platform_row)
    if folder is not None:
        try:
            repose.save_debug_overlay(res, img, folder / "silhouette_debug.png")
        except Exception as err:  # an overlay is a convenience, never a reason to lose the run
            res.warnings.append(f"debug overlay failed: {err}")
    return res.to_dict()


def _assess(spec: RunSpec, work: Path, res: RunResult, facts: dict) -> None:
    """Measure a finished pile into `res`; a pile that jammed or ran off gets that status instead."""
    obs = measure(spec, work, facts.get("n_inserted", 0), facts.get("release_s", math.nan))
    n_ins = max(obs.n_inserted, 1)
    if obs.n_in_funnel >= spec.sim["clogged_fraction"] * n_ins:
        res.status = "clogged"
        res.reason = f"funnel jammed: {obs.n_in_funnel} of {obs.n_inserted} grains stayed in the funnel"
    elif obs.n_kept < spec.sim["runoff_fraction"] * n_ins:
        res.status = "run-off"
        res.reason = (
            f"only {obs.n_kept} of {obs.n_inserted} grains stayed on the platform "
            f"(runoff_fraction {spec.sim['runoff_fraction']:g})"
        )
    if obs.n_inserted < spec.sim["n_grains"]:
        obs.warnings.append(f"only {obs.n_inserted} of {spec.sim['n_grains']} grains could be inserted")
    last = facts.get("last_check", {})
    try:
        ke, rke = float(last.get("ke", "nan")), float(last.get("rke", "nan"))
        if rke > 100 * max(ke, 1e-30) and rke > 1e-6:
            obs.warnings.append(
                f"rotational energy {rke:.3g} J far above translational {ke:.3g} J "
                "at the end (a grain spinning in place?)"
            )
    except ValueError:
        pass
    if facts.get("stop") == "capped":
        if res.status == "ok":  # cannot happen when classify let it through; never a settled pile anyway
            res.status, res.reason = "timeout", _CAPPED.format(spec.sim["max_steps"])
            return
        res.reason += "; the step cap was reached while the last grains still moved"
    res.observables = obs.to_dict()
    res.warnings = list(obs.warnings)


def run_pile(spec: RunSpec, runs_dir, binary: str | None = None, retry_failed: bool = False) -> RunResult:
    """Run (or reuse) one pile under `runs_dir/<key>`; safe with other processes sharing the folder.
    A cached record (or dump) failing its checksum is set aside and the pile run again; a failure of the
    machine (faults.MachineError, DiskFull) records nothing."""
    binary = binary or liggghts_binary()
    runs = Path(runs_dir)
    runs.mkdir(parents=True, exist_ok=True)
    build = liggghts_build(binary)
    key = spec.key(build, deck_digest(spec))
    final = runs / key
    cached, _ = load_cached(final, retry_failed)
    if cached is not None and not is_stale(cached):
        return cached
    notices: list[str] = []
    with cache.run_lock(runs / f".{key}.lock") as lock_fd:
        cached = _checked(final, retry_failed, notices)
        if cached is not None and not is_stale(cached):
            return cached
        if cached is not None:
            again = _remeasure_or_set_aside(spec, final, cached, notices)
            if again is not None:
                return again
        if final.exists():  # a failed run being retried: keep its record beside the new attempt
            final.rename(runs / f".{key}.failed-{uuid.uuid4().hex[:6]}")
        for stale in runs.glob(f".{key}.tmp-*"):  # the lock is free: no process runs in them
            shutil.rmtree(stale, ignore_errors=True)
        faults.check_space(runs, spec.sim["n_grains"], key)
        result = _run_and_store(spec, runs, key, binary, build, lock_fd)
    result.notices = notices
    return result


def _run_and_store(spec: RunSpec, runs: Path, key: str, binary: str, build: str, lock_fd: int) -> RunResult:
    """Run the pile in a temporary folder, then move it into place with its record; nothing stays behind
    when it fails (a full disk is a DiskFull, never an outcome)."""
    final = runs / key
    work = runs / f".{key}.tmp-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    try:
        work.mkdir()
        result = _run_in(spec, work, key, binary, build, lock_fd)
        result.run_dir = str(final)
        cache.write_record(work, result.to_dict())
        os.replace(work, final)
    except OSError as err:
        shutil.rmtree(work, ignore_errors=True)
        if faults.is_disk_full(err):
            raise faults.DiskFull(faults.disk_full_message(runs, key, spec.sim["n_grains"])) from None
        raise
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return result


def _checked(final: Path, retry_failed: bool, notices: list[str]) -> RunResult | None:
    """The cached run under the lock; a record failing its checks is set aside (notice) and None."""
    cached, problem = load_cached(final, retry_failed)
    if problem:
        notices.append(cache.set_aside(final, problem)[1])
    return cached


def _remeasure_or_set_aside(spec: RunSpec, final: Path, cached: RunResult, notices: list[str]):
    """Re-measure a stale run from its dump; a dump that cannot be read is set aside (None: run again),
    never measured as an empty platform."""
    problem = dump_problem(final)
    if not problem:
        try:
            return remeasure(spec, final, cached)
        except (OSError, ValueError, KeyError, IndexError, EOFError) as err:
            problem = f"its dump could not be measured again ({type(err).__name__}: {str(err)[:80]})"
    notices.append(cache.set_aside(final, problem)[1])
    return None


def dump_problem(folder: Path) -> str:
    """What is wrong with a run's final.vtk ("" when it is a whole LIGGGHTS dump): its header, its
    declared point count, the radius and type of every point."""
    path = Path(folder) / "final.vtk"
    try:
        with open(path, "rb") as f:
            head = f.read(512).decode("ascii", errors="replace").splitlines()
    except OSError:
        return "final.vtk is missing"
    points = next((ln.split() for ln in head[:8] if ln.startswith("POINTS ")), None)
    if not head or not head[0].startswith("# vtk DataFile") or points is None or not points[1].isdigit():
        return "final.vtk is not a VTK dump (no header)"
    n = int(points[1])
    try:
        grains = observables.read_vtk(path)
    except (OSError, ValueError, KeyError, IndexError) as err:
        return f"final.vtk is incomplete ({type(err).__name__}: {str(err)[:60]})"
    if len(grains) != n or len(grains.radius) != n or len(grains.type) != n:
        return f"final.vtk is incomplete ({len(grains)} of its {n} grains)"
    return ""


_MEASURED = ("ok", "clogged", "run-off")


@functools.lru_cache(maxsize=1)
def observables_version() -> str:
    """OBSERVABLES_VERSION plus a digest of the code that measures a pile (observables, repose, this
    module's measure/classify/_assess): no one has to remember to bump it."""
    from calib.measure import repose

    try:
        src = "".join(
            inspect.getsource(o)
            for o in (observables, repose, measure, measure_silhouette, release_time, classify, _assess)
        )
    except (OSError, TypeError):  # no sources shipped: the hand-kept number alone
        return str(OBSERVABLES_VERSION)
    return f"{OBSERVABLES_VERSION}-{hashlib.sha256(src.encode()).hexdigest()[:10]}"


def is_stale(res: RunResult) -> bool:
    """A measured run whose observables predate the current measurement code."""
    return (
        res.status in _MEASURED
        and str(res.observables_version) != observables_version()
        and (Path(res.run_dir) / "final.vtk").is_file()
    )


def remeasure(spec: RunSpec, folder: Path, res: RunResult) -> RunResult:
    """Measure a cached run again from its dump with the current code (no new LIGGGHTS run)."""
    status, reason, facts = classify(spec, folder, 0, False)
    res.status, res.reason, res.observables, res.warnings = status, reason, {}, []
    if status == "ok":
        _assess(spec, folder, res, facts)
    res.observables_version = observables_version()
    cache.write_record(folder, res.to_dict())
    return res


def load_cached(final: Path, retry_failed: bool) -> tuple[RunResult | None, str]:
    """(the cached run of `final` or None, what is wrong with its record or files: "" when nothing)."""
    rec, problem = cache.read_record(final)
    if rec is None:
        return None, problem
    try:
        res = RunResult.from_dict(rec, cached=True)
    except TypeError as err:  # a field missing
        return None, f"result.json is not a whole run record ({err})"
    if retry_failed and res.status in ("crashed", "timeout"):
        return None, ""
    res.run_dir = str(final)
    return res, ""


def _run_in(spec: RunSpec, work: Path, key: str, binary: str, build: str, lock_fd: int | None = None):
    write_inputs(spec, work, key)
    t0 = time.perf_counter()
    rc, lig_s, timed_out = execute(spec, work, binary, lock_fd)
    if not timed_out:
        faults.check_finished_process(work, rc, key, spec.sim["n_grains"])
    status, reason, facts = classify(spec, work, rc, timed_out)
    if status == "ok" and dump_problem(work):
        raise faults.MachineError(
            f"pile {key}: LIGGGHTS finished but {dump_problem(work)} (a file system error?); not recorded"
        )
    res = RunResult(
        key=key,
        status=status,
        reason=reason,
        run_dir=str(work),
        seed=spec.seed,
        np=spec.np,
        build=build,
        values=dict(spec.values),
        liggghts_s=lig_s,
        steps=facts.get("steps", 0),
    )
    if status == "ok":
        _assess(spec, work, res, facts)
    res.observables_version = observables_version()
    res.wall_s = time.perf_counter() - t0
    return res
