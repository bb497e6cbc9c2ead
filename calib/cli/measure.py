"""`snowcal measure`: repose angle of pile images (thin wrapper over calib.repose)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click
from rich.console import Console
from rich.table import Table

from calib.errors import UserError
from calib.fmt import fmt
from calib.measure.repose import (
    DEFAULT_EPS,
    ORDER_RULES,
    SLOPE_RULES,
    PileAngles,
    measure_image,
    save_debug_overlay,
)


def _table(results):
    t = Table(title="repose angle (deg)")
    for col in (
        "file",
        "shape",
        "left",
        "right",
        "mean",
        "traditional",
        "line L",
        "line R",
        "R²",
        "order",
        "height",
        "doubtful",
    ):
        t.add_column(col, justify="left" if col == "file" else "right")
    for r in results:
        height = f"{fmt(r.height_mm, 1)} mm" if r.height_mm is not None else f"{fmt(r.height_px, 0)} px"
        order = "/".join("-" if o is None else str(o) for o in r.poly_order)
        t.add_row(
            Path(r.file).name,
            r.shape,
            fmt(r.left_deg),
            fmt(r.right_deg),
            fmt(r.mean_deg),
            fmt(r.traditional_deg),
            fmt(r.line_left_deg),
            fmt(r.line_right_deg),
            fmt(r.r2, 4),
            order,
            height + (" ≥" if r.height_lower_bound else ""),
            r.doubtful or "-",
        )
    console = Console()
    if not console.is_terminal:
        console.width = 160
    console.print(t)


@click.command()
@click.argument("images", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="One JSON object per image per line.")
@click.option(
    "--debug",
    "debug_dir",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write an overlay PNG per image into this folder.",
)
@click.option(
    "--eps",
    type=float,
    default=DEFAULT_EPS,
    show_default=True,
    help="Bound on |y''| for a linear interval, x and y scaled so the pile base is 1000 units wide.",
)
@click.option("--mm-per-px", type=float, help="Image scale, for heights in mm.")
@click.option(
    "--platform-width-mm", type=float, help="Known platform width; sets the scale if --mm-per-px is absent."
)
@click.option(
    "--order-rule",
    type=click.Choice(ORDER_RULES),
    default="cv",
    show_default=True,
    help="cv: the paper's single polynomial, order by cross-validation; average: every order's "
    "angle weighted by its CV error (docs/measurement.md).",
)
@click.option(
    "--slope-rule",
    type=click.Choice(SLOPE_RULES),
    default="points",
    show_default=True,
    help="points: each linear interval's slope is a line through its outline points; paper: the mean of "
    "the fit's y' over the intervals, as the paper words it (docs/measurement.md, step 9).",
)
def measure(images, as_json, debug_dir, eps, mm_per_px, platform_width_mm, order_rule, slope_rule):
    """Measure the repose angle of pile side images (polynomial fit + linear intervals, paper §3.1).

    Each image is measured on its own: one that cannot be read or holds no measurable pile gets one line
    `error: <file>: <reason>` (with --json also its row: ok false, the reason in warnings) and no table
    row; the exit code is 2 only when no image could be measured. A measured pile whose paper angle and
    line fit disagree (or that has no linear interval, no level, no platform) is flagged in the
    `doubtful` column / field with the reason (docs/measurement.md).
    """
    for opt, v in (("--mm-per-px", mm_per_px), ("--platform-width-mm", platform_width_mm)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UserError(
                f"{opt} {v}: a scale must be a positive number (mm per pixel, or the platform's width in mm)"
            )
    results = []
    for path in images:
        try:
            r = measure_image(
                path,
                eps=eps,
                mm_per_px=mm_per_px,
                platform_width_mm=platform_width_mm,
                order_rule=order_rule,
                slope_rule=slope_rule,
            )
        except UserError as err:
            why = str(err).removeprefix(f"{path}: ")
            r = PileAngles(file=str(path), ok=False, shape="none", warnings=[why])
        else:
            if debug_dir is not None:
                save_debug_overlay(r, path, Path(debug_dir) / f"{path.stem}_repose.png")
        results.append(r)
        if as_json:
            click.echo(json.dumps(r.to_dict()))
    measured = [r for r in results if r.ok]
    if not as_json and measured:
        _table(measured)
        for r in measured:
            for w in r.warnings:
                click.echo(f"warning: {r.file}: {w}", err=True)
        doubtful = [Path(r.file).name for r in measured if r.doubtful]
        if doubtful:
            click.echo(
                f"warning: doubtful measurement(s), see the doubtful column: {', '.join(doubtful)}", err=True
            )
    for r in results:
        if not r.ok:
            click.echo(f"error: {r.file}: {r.warnings[-1] if r.warnings else 'no pile found'}", err=True)
    if not measured:
        raise SystemExit(2)


COMMANDS = [measure]
