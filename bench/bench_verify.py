"""Runs `snowcal verify`'s suite (tiny preset) plus a time-step sweep of the impact case, and writes the
measured tables into docs/verification.md (between the verify-table markers) and docs/verification.png.

Run: python bench/bench_verify.py   (about a minute on one core: every deck has 1 to 3 grains)
"""

from __future__ import annotations

import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).parent))

# Below the sys.path lines above: they make calib and bench/machine.py importable from a checkout.
from machine import cpu_model, loadavg  # noqa: E402 (bench/machine.py)

from calib.model import presets  # noqa: E402
from calib.model.study import parse  # noqa: E402
from calib.sim import verify as V  # noqa: E402
from calib.sim.runner import liggghts_build  # noqa: E402
from calib.viz.plots_verify import verify_plot  # noqa: E402

DOC = ROOT / "docs" / "verification.md"
START, END = "<!-- verify-table:start -->", "<!-- verify-table:end -->"


def dt_sweep(mat, folder: Path) -> str:
    """Impact error against the exact law at several Rayleigh fractions, three restitutions
    (grain-grain)."""
    lines = [
        "| Rayleigh fraction | dt (s) | e set | e realised (law) | steps per contact | e error "
        "| contact-time error |",
        "|---|---|---|---|---|---|---|",
    ]
    for frac in (0.2, 0.15, 0.1, 0.05):
        dt = mat.dt * frac / mat.timestep_fraction
        for e in (mat.values["X1"], 0.5, 0.9):
            rows = V.impact(mat, folder, "snow-snow", e, dt, f"sweep_{frac}_{e}", info=True)
            er, tc = rows
            steps = tc.reference / dt
            lines.append(
                f"| {frac:g} | {dt:.3g} | {e:g} | {er.reference:.4f} | {steps:.0f} | "
                f"{100 * er.deviation:+.2f} % | {100 * tc.deviation:+.2f} % |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    mat = V.material_from_study(parse(presets.study_text("tiny", name="tiny")))
    load0 = loadavg()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="snowcal-verify-bench-") as tmp:
        results = V.run_suite(
            mat, Path(tmp), progress=lambda n, i, k: print(f"[{i + 1}/{k}] {n}", flush=True)
        )
        wall = time.perf_counter() - t0
        sweep = dt_sweep(mat, Path(tmp))
    verify_plot(results, ROOT / "docs" / "verification.png")
    liggghts_s = sum({r.case: r.run_s for r in results}.values())
    block = "\n".join(
        [
            START,
            f"Measured with `python bench/bench_verify.py` on {cpu_model()} (load before: {load0}), "
            f"{liggghts_build()}; tiny preset (R = {mat.radius * 1e3:g} mm, E = {mat.E / 1e6:g} MPa, "
            f"dt = {mat.dt:.3g} s = {mat.timestep_fraction:g} of Rayleigh). Suite: {len(results)} rows, "
            f"{wall:.0f} s wall ({liggghts_s:.0f} s inside mpirun + LIGGGHTS, mostly start-up). "
            f"Verdict: {'PASS' if V.passed(results) else 'FAIL'}.",
            "",
            V.markdown_table(results),
            "Impact at other time steps (grain-grain, v = 0.5 m/s; "
            "error against the exact solution of the law):",
            "",
            sweep,
            "![verify series](verification.png)",
            END,
        ]
    )
    text = DOC.read_text()
    text = re.sub(re.escape(START) + ".*?" + re.escape(END), lambda m: block, text, flags=re.S)
    DOC.write_text(text)
    print(f"wrote {DOC} ({'PASS' if V.passed(results) else 'FAIL'})")


if __name__ == "__main__":
    main()
