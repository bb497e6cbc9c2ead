"""Benchmark of the simulation core (real LIGGGHTS); writes bench/simulate.md.

What it measures (issue 2):
- seconds per pile and particle-steps per second at 500, 1,000, 2,000 and 4,000 grains (studies derived
  from the `small` preset: n_grains and platform/funnel size varied together, N ~ D^3);
- snowcal's wall time over LIGGGHTS' own (RunResult.wall_s / liggghts_s, and the whole batch from outside);
- 4 tiny piles at --jobs 2 against --jobs 1 (parallel efficiency; CPU model and /proc/loadavg noted);
- `mpirun -np 2` against -np 1 for one 4,000-grain pile;
- peak memory per pile (ru_maxrss of the mpirun/LIGGGHTS children, each pile in its own Python process);
- the whitelisted contact model (hertz + sjkr, rolling friction off) against the one used (+ epsd2).

Every pile runs in a fresh cache folder, so nothing is reused.
Run: python bench/bench_simulate.py [--sections sizes,batch,np2,model] (about 10-20 minutes on 2 cores).
"""

from __future__ import annotations

import json
import math
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import cpu_model, loadavg  # bench/machine.py

HERE = Path(__file__).resolve().parent
SIZES = (500, 1000, 2000, 4000)
TINY_PLATFORM_MM, TINY_GRAINS = 7.0, 480  # the tiny preset: n_grains "auto" gives 480 at 7 mm


def sized_study_text(n_grains: int, name: str, max_time_s: float = 3.0) -> str:
    """The small preset with the platform scaled so that N grains make a pile (N ~ D^3)."""
    from calib.model.presets import study_text

    text = study_text("small", name=name)
    d_plat = TINY_PLATFORM_MM * (n_grains / TINY_GRAINS) ** (1 / 3)
    repl = {
        "platform_diameter_mm": d_plat,
        "funnel_top_diameter_mm": d_plat + 1.0,
        "funnel_outlet_diameter_mm": 5.0,
        "funnel_height_mm": max(5.0, 0.7 * d_plat),
        "outlet_height_mm": max(4.0, 0.6 * d_plat),
        "max_time_s": max_time_s,
        "timeout_s": 3600.0,
    }
    for key, val in repl.items():
        text, n = re.subn(rf"^{key}\s*=\s*[^#\n]*", f"{key} = {val:.4f}   ", text, flags=re.M)
        assert n == 1, key
    text, n = re.subn(r"^n_grains\s*=\s*[^#\n]*", f"n_grains = {n_grains}   ", text, flags=re.M)
    assert n == 1
    return text


def make_study(folder: Path, n_grains: int, **kw):
    from calib.model.study import load

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "study.toml").write_text(sized_study_text(n_grains, folder.name, **kw))
    return load(folder)


def particle_steps(run_dir: Path, spec) -> float:
    """Sum over the thermo rows of atoms x steps between rows (from series.txt)."""
    from calib.measure.observables import read_series

    s = read_series(Path(run_dir) / "series.txt")
    if s.size == 0:
        return math.nan
    steps = s[:, 0] / spec.sim["dt"]
    dsteps = np_diff0(steps)
    return float((s[:, 1] * dsteps).sum())


def np_diff0(a):
    import numpy as np

    return np.diff(np.concatenate([[0.0], a]))


# ---- one pile in its own process (so ru_maxrss of its children is this pile's) ----------------------


def one(spec_json: str, runs_dir: str, deck_sed: str | None) -> None:
    from calib.sim import runner
    from calib.sim.spec import RunSpec

    spec = RunSpec.from_dict(json.loads(Path(spec_json).read_text()))
    if deck_sed:  # swap the contact model in the rendered deck (bench only)
        old, new = deck_sed.split("=>")
        orig = runner.render

        def patched(template, ctx, template_dir=None):
            return orig(template, ctx, template_dir).replace(old, new)

        runner.render = patched
    t0 = time.perf_counter()
    res = runner.run_pile(spec, runs_dir)
    outer = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = res.to_dict()
    out.update(
        outer_s=outer,
        maxrss_mb=ru.ru_maxrss / 1024.0,
        cpu_s=ru.ru_utime + ru.ru_stime,
        particle_steps=particle_steps(Path(res.run_dir), spec),
    )
    print("BENCHJSON " + json.dumps(out, default=float))


def run_one(spec, runs_dir: Path, deck_sed: str | None = None) -> dict:
    runs_dir.mkdir(parents=True, exist_ok=True)
    sj = runs_dir / f"spec-{time.time_ns()}.json"
    sj.write_text(json.dumps(spec.to_dict()))
    cmd = [sys.executable, __file__, "--one", str(sj), str(runs_dir)] + ([deck_sed] if deck_sed else [])
    load0 = loadavg()
    p = subprocess.run(cmd, capture_output=True, text=True)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("BENCHJSON ")]
    if not line:
        raise RuntimeError(f"bench pile failed: {p.stderr[-2000:]}")
    out = json.loads(line[-1][len("BENCHJSON ") :])
    out["load_before"] = load0
    return out


def fmt(v, d=2):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{d}f}"


MD = HERE / "simulate.md"
# the raw section results ride along at the end of simulate.md, so one section can be re-run
# (--sections np2,model)
_DATA_TAG = "<!-- bench-data"


def load_data() -> dict:
    if not MD.is_file() or _DATA_TAG not in MD.read_text():
        return {}
    raw = MD.read_text().split(_DATA_TAG, 1)[1].rsplit("-->", 1)[0]
    return json.loads(raw)


def write_md(data: dict) -> None:
    MD.write_text(render_md(data) + f"\n{_DATA_TAG}\n{json.dumps(data, default=float)}\n-->\n")


SECTIONS = ("sizes", "batch", "np2", "model")


def section_sizes(tmp: Path) -> dict:
    out = {}
    for n in SIZES:
        st = make_study(tmp / f"n{n}", n)
        spec = make_spec_(st)
        out[str(n)] = {"dt": spec.sim["dt"], **run_one(spec, tmp / f"n{n}" / "runs")}
        print(n, out[str(n)]["status"], out[str(n)]["liggghts_s"], flush=True)
    return out


def section_batch(tmp: Path) -> dict:
    from calib.model.presets import init_study
    from calib.model.study import load
    from calib.sim.batch import run_batch

    out = {}
    for jobs in (1, 2):
        folder = tmp / f"batch{jobs}"
        init_study(folder, "tiny")
        st = load(folder)
        specs = [make_spec_(st, replicate=r) for r in range(4)]
        l0 = loadavg()
        t0 = time.perf_counter()
        res = run_batch(specs, folder / "runs", jobs=jobs)
        out[str(jobs)] = {
            "wall": time.perf_counter() - t0,
            "lig": sum(r.liggghts_s for r in res),
            "wsum": sum(r.wall_s for r in res),
            "statuses": [r.status for r in res],
            "load_before": l0,
            "load_after": loadavg(),
        }
    return out


def section_np2(tmp: Path) -> dict:
    st = make_study(tmp / "np", 4000)
    out = {}
    for np_ in (1, 2):
        spec = make_spec_(st, np_override=np_)
        out[str(np_)] = run_one(spec, tmp / f"np{np_}" / "runs")
        print("np", np_, out[str(np_)]["status"], out[str(np_)]["liggghts_s"], flush=True)
    return out


def section_model(tmp: Path) -> dict:
    st = make_study(tmp / "model", 1000, max_time_s=0.8)
    st = st.with_values(simulation={**st.simulation, "min_time_s": 0.79, "max_time_s": 0.8})
    spec = make_spec_(st)
    used = run_one(spec, tmp / "model" / "used")
    white = run_one(spec, tmp / "model" / "white", "rolling_friction epsd2=>rolling_friction off")
    warn = "whitelist" in (Path(used["run_dir"]) / "screen.txt").read_text(errors="replace")
    warn_white = "whitelist" in (Path(white["run_dir"]) / "screen.txt").read_text(errors="replace")
    return {"used": used, "white": white, "warn_used": warn, "warn_white": warn_white}


def make_spec_(st, **kw):
    from calib.sim.spec import make_spec

    return make_spec(st, **kw)


def render_md(data: dict) -> str:
    from calib.sim.runner import liggghts_build

    lines = [
        "# Simulation benchmark (real LIGGGHTS)",
        "",
        f"CPU: {cpu_model()}, {os.cpu_count()} cores; LIGGGHTS build {liggghts_build()}. "
        "The machine is shared "
        "with other engineers running LIGGGHTS: the load average (1, 5, 15 min) before each run is in the "
        "tables; with load above 2 on 2 cores the times are upper bounds.",
        "",
        "Studies: the `small` preset with n_grains fixed and platform diameter scaled as N^(1/3) "
        "(7 mm real at 480 grains, x6 in the simulation), funnel outlet 5 mm real (9 grains). "
        "Every pile in a fresh cache; -np 1 unless stated; contact model hertz + sjkr + epsd2. "
        "particle-steps = sum over thermo rows of atoms x steps (grains fallen off are deleted).",
        "",
    ]
    if "sizes" in data:
        lines += [
            "## Seconds per pile, throughput, memory",
            "",
            "| grains (asked / inserted) | status | simulated s | steps | LIGGGHTS s | snowcal wall_s | "
            "wall_s / liggghts_s | outside / liggghts_s | particle-steps/s (M) | peak RSS MB | load before |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for n, r in data["sizes"].items():
            obs = r.get("observables", {})
            lines.append(
                f"| {n} / {obs.get('n_inserted', '-')} | {r['status']} | {r['steps'] * r['dt']:.2f} | "
                f"{r['steps']} | {r['liggghts_s']:.1f} | {r['wall_s']:.1f} | "
                f"{r['wall_s'] / r['liggghts_s']:.3f} | {r['outer_s'] / r['liggghts_s']:.3f} | "
                f"{r['particle_steps'] / r['liggghts_s'] / 1e6:.2f} | {r['maxrss_mb']:.0f} | "
                f"{r['load_before']} |"
            )
        lines += [
            "",
            "wall_s is RunResult.wall_s (LIGGGHTS plus measuring the pile; it starts after the deck "
            "and STLs are written); `outside` is the whole run_pile call timed by the caller. Goal: <= 1.05. "
            "Peak RSS: ru_maxrss of the children (mpirun, LIGGGHTS) of a fresh Python process per pile.",
            "",
        ]
    if "batch" in data:
        b = data["batch"]
        w1 = b["1"]["wall"]
        lines += [
            "## 4 tiny piles (480 grains): --jobs 1 against --jobs 2",
            "",
            "| jobs | batch wall s | sum LIGGGHTS s | sum wall_s | batch wall / (sum LIGGGHTS s / jobs) | "
            "speed-up | efficiency | statuses | load before / after |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for jobs, r in b.items():
            j = int(jobs)
            lines.append(
                f"| {j} | {r['wall']:.1f} | {r['lig']:.1f} | {r['wsum']:.1f} | "
                f"{r['wall'] / (r['lig'] / j):.3f} "
                f"| {w1 / r['wall']:.2f} | {w1 / r['wall'] / j:.2f} | {', '.join(r['statuses'])} | "
                f"{r['load_before']} / {r['load_after']} |"
            )
        lines += [
            "",
            "efficiency = speed-up / jobs; at --jobs 2 each run is slower than alone when the second "
            "core is also used by others (see the load).",
            "",
        ]
    if "np2" in data:
        r1, r2 = data["np2"]["1"], data["np2"]["2"]
        p1 = r1["particle_steps"] / r1["liggghts_s"]
        lines += [
            "## mpirun -np 2 against -np 1, one 4,000-grain pile",
            "",
            "| np | status | steps | LIGGGHTS s | particle-steps/s (M) | speed-up per particle-step | "
            "speed-up per pile | mean_deg | peak RSS MB (largest child) | load before |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for np_, r in (("1", r1), ("2", r2)):
            p = r["particle_steps"] / r["liggghts_s"]
            lines.append(
                f"| {np_} | {r['status']} | {r['steps']} | {r['liggghts_s']:.1f} | {p / 1e6:.2f} | "
                f"{p / p1:.2f} | {r1['liggghts_s'] / r['liggghts_s']:.2f} | "
                f"{fmt(r.get('observables', {}).get('mean_deg'))} | {r['maxrss_mb']:.0f} | "
                f"{r['load_before']} |"
            )
        lines += [
            "",
            "The process count changes the pile (shared/notes/liggghts.md), so the two runs do not "
            "take the same number of steps: the fair figure is the speed-up per particle-step. A 2-rank run "
            "waits at every step for its slower rank: with other users' LIGGGHTS on the same two cores "
            "(load in the table) -np 2 is slower than -np 1; it pays only on cores the run has to itself.",
            "",
        ]
    if "model" in data:
        m = data["model"]
        pu = m["used"]["particle_steps"] / m["used"]["liggghts_s"]
        lines += [
            "## Contact model: hertz+sjkr+epsd2 (used) against hertz+sjkr without rolling friction "
            "(whitelisted)",
            "",
            "1,000 grains, both runs stopped at the same step (min_time 0.79 s, step cap 0.8 s: status "
            "`timeout` is the cap, as intended).",
            "",
            "| model | status | steps | LIGGGHTS s | particle-steps/s (M) | throughput relative to used | "
            "whitelist warning | load before |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, r, w in (
            ("hertz+sjkr+epsd2 (used)", m["used"], m["warn_used"]),
            ("hertz+sjkr, rolling off (whitelisted)", m["white"], m["warn_white"]),
        ):
            p = r["particle_steps"] / r["liggghts_s"]
            lines.append(
                f"| {name} | {r['status']} | {r['steps']} | {r['liggghts_s']:.1f} | {p / 1e6:.2f} | "
                f"{p / pu:.2f} | {'yes' if w else 'no'} | {r['load_before']} |"
            )
        lines.append("")
    for sec, t in data.get("_when", {}).items():
        lines.append(f"- section `{sec}`: run {t}")
    lines.append("")
    return "\n".join(lines)


def main(sections=SECTIONS) -> None:
    data = load_data()
    tmp = Path(tempfile.mkdtemp(prefix="snowcal-bench-"))
    fns = {"sizes": section_sizes, "batch": section_batch, "np2": section_np2, "model": section_model}
    for sec in sections:
        t0 = time.perf_counter()
        l0 = loadavg()
        data[sec] = fns[sec](tmp)
        data.setdefault("_when", {})[sec] = (
            f"{time.strftime('%Y-%m-%d %H:%M')} in {(time.perf_counter() - t0) / 60:.1f} "
            f"min, load {l0} -> {loadavg()}"
        )
        write_md(data)
    print(render_md(data))


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "--one":
        one(sys.argv[2], sys.argv[3], sys.argv[4] if len(sys.argv) > 4 else None)
    elif len(sys.argv) >= 3 and sys.argv[1] == "--sections":
        main(tuple(sys.argv[2].split(",")))
    else:
        main()
