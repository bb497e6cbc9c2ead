"""Shared CLI pieces: the study option, batch options and a rich progress bar with an ETA."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import time

import click
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from calib.jsonsafe import plain

STUDY = click.option(
    "--study",
    "study_path",
    required=True,
    type=click.Path(),
    help="study.toml (or its folder); runs and results go beside it",
)


def parse_alpha(text: str) -> float | str:
    """A CCD axial distance option: a number, or a name (rotatable, orthogonal, face) passed on as text."""
    try:
        return float(text)
    except ValueError:
        return text


def batch_options(f):
    """--jobs, --executor, --scheduler, --retry-failed."""
    f = click.option(
        "--retry-failed", is_flag=True, help="re-run crashed and timed-out runs instead of reusing them"
    )(f)
    f = click.option("--scheduler", default=None, help="Dask scheduler address, with --executor dask")(f)
    f = click.option("--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True)(
        f
    )
    f = click.option(
        "--jobs",
        type=click.IntRange(1, 512),
        default=None,
        help="runs at once (default: the cores / MPI processes per run)",
    )(f)
    return f


@contextlib.contextmanager
def progress_bar(label: str, enabled: bool = True):
    """Yields a callback(done, total, result) that drives a progress bar with an ETA on stderr."""
    if not enabled:
        yield None
        return

    console = Console(stderr=True)
    if not console.is_terminal:
        yield _plain_progress(label)
        return
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[last]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    ) as prog:
        task = None

        def update(done, total, result):
            nonlocal task
            if task is None:
                task = prog.add_task(label, total=total, last="")
            tag = "cached" if getattr(result, "cached", False) else result.status
            prog.update(task, completed=done, last=f"{result.key[:8]} {tag}")

        yield update


def _plain_progress(label: str):
    """Progress as one line per finished run, with elapsed time and ETA (for logs and pipes)."""
    t0 = time.monotonic()

    def update(done, total, result):
        elapsed = time.monotonic() - t0
        eta = elapsed / done * (total - done) if done else math.nan
        tag = "cached" if getattr(result, "cached", False) else result.status
        click.echo(
            f"{label} {done}/{total} {result.key[:8]} {tag}  elapsed {_hms(elapsed)}  ETA {_hms(eta)}",
            err=True,
        )

    return update


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "-:--"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


@contextlib.contextmanager
def terminate_as_interrupt():
    """SIGTERM behaves like Ctrl-C, so an interrupted batch stops its LIGGGHTS runs and can resume."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    except KeyboardInterrupt:
        click.echo("interrupted: finished runs are kept; run the same command again to resume", err=True)
        sys.exit(130)
    finally:
        signal.signal(signal.SIGTERM, old)


def json_line(obj) -> str:
    """One JSON object per line; NaN becomes null."""
    return json.dumps(plain(obj))


def fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)
