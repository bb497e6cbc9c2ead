"""CLI: `snowcal verify`, the contact law against analytic results (calib/sim/verify.py)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import click

from calib.cli.common import json_line
from calib.errors import UserError
from calib.model import presets
from calib.model.study import load, parse
from calib.sim import verify as V
from calib.sim.runner import liggghts_binary
from calib.viz.plots_verify import verify_plot


@click.command("verify")
@click.option(
    "--study",
    "study_path",
    type=click.Path(),
    default=None,
    help="study.toml (or its folder) whose material and contact law to verify; default: the tiny preset",
)
@click.option(
    "--case",
    "only",
    multiple=True,
    metavar="NAME",
    help="run only this case (repeatable); `--list` names them",
)
@click.option("--list", "list_cases", is_flag=True, help="print the case names and exit")
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    default=None,
    help="keep the decks and LIGGGHTS output in this folder (default: a temporary one, removed)",
)
@click.option("--json", "as_json", is_flag=True, help="one JSON object per compared quantity per line")
@click.option(
    "--plot", type=click.Path(dir_okay=False), default=None, help="write a PNG of the recorded series"
)
@click.option(
    "--markdown", type=click.Path(dir_okay=False), default=None, help="also write the table as markdown"
)
def verify_cmd(study_path, only, list_cases, out, as_json, plot, markdown):
    """Run tiny real LIGGGHTS cases of the study's contact law and compare each with theory.

    Exit 1 if any case is outside its tolerance or its run failed (docs/verification.md)."""
    names = V.case_names()
    if list_cases:
        click.echo("\n".join(names))
        return
    unknown = [n for n in only if n not in names]
    if unknown:
        raise UserError(f"--case {unknown[0]}: unknown case (known: {', '.join(names)})")
    liggghts_binary()
    study = load(study_path) if study_path else parse(presets.study_text("tiny", name="tiny"))
    mat = V.material_from_study(study)

    def progress(name, i, n):
        click.echo(f"[{i + 1}/{n}] {name}", err=True)

    with tempfile.TemporaryDirectory(prefix="snowcal-verify-") as tmp:
        folder = Path(out) if out else Path(tmp)
        results = V.run_suite(mat, folder, only=list(only) or None, progress=progress)
        if plot:
            click.echo(f"wrote {verify_plot(results, plot)}", err=True)
    if markdown:
        Path(markdown).write_text(V.markdown_table(results))
    if as_json:
        for r in results:
            click.echo(json_line(r.as_dict()))
    else:
        rows = [list(V.TABLE_COLUMNS)] + V.table_rows(results)
        widths = [max(len(row[j]) for row in rows) for j in range(len(rows[0]))]
        for row in rows:
            click.echo("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip())
        bad = [r for r in results if r.status in ("fail", "error")]
        for r in bad:
            click.echo(f"{r.status}: {r.case} {r.quantity}: {r.note}", err=True)
        click.echo(
            f"{len(results) - len(bad)} of {len(results)} within tolerance or reported only; "
            f"{len(bad)} failed",
            err=True,
        )
    if not V.passed(results):
        sys.exit(1)


COMMANDS = [verify_cmd]
