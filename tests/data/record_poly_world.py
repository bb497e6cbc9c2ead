"""Make the recorded polydisperse world (tests/data/hidden_polydisperse) again from real runs.

    PYTHONPATH=. nice -n 10 python tests/data/record_poly_world.py WORK_DIR [--record] [--jobs N]

The tiny study calibrated at X0 = 1.3e5 J/m3; truth = polydisperse spread 0.25 at platforms 5.5 / 7 / 9 mm,
two piles each (`snowcal synth`, observables angle, height, mass, discharge); then the four commands the
tests run (compare, diagnose, extend --add polydisperse, plan) fill the run cache. With --record the world
is copied into tests/data/hidden_polydisperse by record_world.py. About 400 tiny piles (2026-12-17:
396, 75 min at --jobs 2 on two cores; the extend is the trust-region fit with its base refit).
"""

from __future__ import annotations

import sys
from pathlib import Path

from click.testing import CliRunner

from calib.cli import main as cli
from calib.model.presets import init_study

HERE = Path(__file__).parent


JOBS = sys.argv[sys.argv.index("--jobs") + 1] if "--jobs" in sys.argv else "1"  # runs at once


def run_command(args):
    res = CliRunner().invoke(cli, args + ["--jobs", JOBS], catch_exceptions=False)
    if res.exit_code != 0:
        raise SystemExit(res.output)
    print(res.output.strip().splitlines()[-1][:200], flush=True)


def make(world: Path) -> None:
    st = world / "st"
    if not (st / "study.toml").exists():
        init_study(st, "tiny")
        with open(st / "study.toml", "a") as fh:
            fh.write("\n[calibrated]\nX0_J_m3 = 130000.0\n")
    cond = world / "cond.csv"
    cond.write_text("experiment,platform_diameter_mm\nP5.5,5.5\nP7,7\nP9,9\n")
    m = str(world / "m_poly.csv")
    run_command(
        [
            "synth",
            "--study",
            str(st),
            "--effect",
            "polydisperse=0.25",
            "--conditions",
            str(cond),
            "--out",
            m,
            "--noise-deg",
            "0.5",
            "--replicates",
            "2",
            "--observables",
            "angle_deg,height_mm,mass_g,discharge_s",
        ]
    )
    for args in commands(world):
        run_command(args)


def commands(world: Path) -> list[list[str]]:
    """The four commands the tests run on the world; their runs are what the recording holds."""
    st, m, cond = str(world / "st"), str(world / "m_poly.csv"), str(world / "cond.csv")
    return [
        ["compare", "--study", st, "--measurements", m, "--json"],
        ["diagnose", "--study", st, "--measurements", m, "--json"],
        ["extend", "--study", st, "--add", "polydisperse", "--measurements", m, "--json"],
        ["plan", "--study", st, "--conditions", cond, "--json"],
    ]


if __name__ == "__main__":
    world = Path(sys.argv[1])
    make(world)
    if "--record" in sys.argv:
        sys.path.insert(0, str(HERE))
        from record_world import record

        print(record(world, HERE / "hidden_polydisperse"), "runs recorded")
