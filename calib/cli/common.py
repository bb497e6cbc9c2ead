"""Shared CLI pieces: the study option, batch options and a rich progress bar with an ETA."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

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

from calib.errors import UserError
from calib.jsonsafe import plain
from calib.measure import measurements as M
from calib.model import study as S
from calib.model.seeds import check_seed
from calib.model.study import parse_free


def doubtful_option(when: str = ""):
    """--doubtful: what to do with rows whose photograph the image method doubts (`when`: a help prefix)."""
    return click.option(
        "--doubtful",
        type=click.Choice(M.DOUBTFUL_CHOICES),
        default=M.DEFAULT_DOUBTFUL,
        show_default=True,
        help=f"{when}rows whose photograph the image method doubts: keep them (named in a warning), "
        "downweight (angle SD x 3) or drop them",
    )


def load_measurements(study_path, meas_path, doubtful=M.DEFAULT_DOUBTFUL):
    """The study and its measurements; the loader's warnings (doubtful photos) go to stderr."""
    st = S.load(study_path)
    meas = M.load(meas_path, study=st, doubtful=doubtful)
    for line in meas.warnings:
        click.echo(f"warning: {line}", err=True)
    return st, meas


def _study_file(ctx, param, value) -> str:
    """--study PATH (a study.toml or its folder), or the study.toml of the current folder; checked at once."""
    where = Path(value) if value else Path(".")
    path = where / "study.toml" if where.is_dir() else where
    if not path.is_file():
        if value is None:
            raise UserError(
                f"no study.toml in the current folder ({Path.cwd()}); pass --study PATH or create one with "
                "`snowcal init DIR`"
            )
        raise UserError(f"--study {value}: study file not found; create one with `snowcal init DIR`")
    return str(path)


STUDY = click.option(
    "--study",
    "study_path",
    default=None,
    type=click.Path(),
    callback=_study_file,
    help="study.toml (or its folder); runs and results go beside it  [default: ./study.toml]",
)

AXIAL_NAMES = ("rotatable", "orthogonal", "face")


class Axial(click.ParamType):
    """A CCD axial distance: rotatable, orthogonal, face, or a positive number."""

    name = "rotatable|orthogonal|face|NUMBER"

    def convert(self, value, param, ctx):
        if isinstance(value, float) or str(value).lower() in AXIAL_NAMES:
            return value if isinstance(value, float) else str(value).lower()
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not (math.isfinite(number) and number > 0):
            raise UserError(f"--axial {value}: use rotatable, orthogonal, face or a positive number")
        return number


def axial_option(f):
    """--axial (the CCD axial distance), and the old spelling --alpha refused with a pointer to it."""

    def refuse(ctx, param, value):
        if value is not None:
            raise UserError(
                f"--alpha {value}: the CCD axial distance is --axial here (rotatable, orthogonal, face or a "
                "number); --alpha is the significance level of run-pb and diagnose"
            )

    f = click.option(
        "--alpha",
        hidden=True,
        expose_value=False,
        callback=refuse,
        help="renamed: the CCD axial distance is --axial",
    )(f)
    return click.option(
        "--axial",
        type=Axial(),
        default="rotatable",
        show_default=True,
        help="CCD axial distance in coded units: rotatable, orthogonal, face or a number",
    )(f)


class FreeNames(click.ParamType):
    """A comma-separated list of contact parameters (X0..X6), checked by calib.model.study.parse_free."""

    name = "X0,X2,..."

    def __init__(self, allow_none: bool = False):
        self.allow_none = allow_none

    def convert(self, value, param, ctx):
        if isinstance(value, list):
            return value
        if self.allow_none and str(value).strip().lower() == "none":
            return []
        return parse_free(value, param.opts[0] if param else "--free")


class Finite(click.ParamType):
    """A finite real number, optionally at least (or above) a lower bound (click's FloatRange lets NaN by)."""

    name = "NUMBER"

    def __init__(self, low: float | None = None, low_open: bool = False):
        self.low, self.low_open = low, low_open

    def convert(self, value, param, ctx):
        where = param.opts[0] if param else "value"
        try:
            number = float(value)
        except ValueError:
            raise UserError(f"{where} {value}: not a number") from None
        if not math.isfinite(number):
            raise UserError(f"{where} {value}: give a finite number")
        if self.low is not None and (number <= self.low if self.low_open else number < self.low):
            raise UserError(
                f"{where} {value}: must be {'above' if self.low_open else 'at least'} {self.low:g}"
            )
        return number


class PrimeSeed(click.ParamType):
    """A LIGGGHTS base seed, checked by calib.model.seeds.check_seed (the rule study.toml obeys)."""

    name = "PRIME"

    def convert(self, value, param, ctx):
        try:
            number = int(value)
        except ValueError:
            raise UserError(
                f"--seed {value}: not a whole number; use a prime above 10000, e.g. 10007"
            ) from None
        return check_seed(number, "--seed")


def batch_options(f):
    """--jobs, --executor, --scheduler, --retry-failed."""
    f = click.option(
        "--retry-failed", is_flag=True, help="re-run crashed and timed-out runs instead of reusing them"
    )(f)
    f = click.option("--scheduler", default=None, help="Dask scheduler address, with --executor dask")(f)
    f = click.option(
        "--executor",
        type=click.Choice(["local", "dask"]),
        default="local",
        show_default=True,
        help="where piles run: this machine, or a Dask cluster (--scheduler)",
    )(f)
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


def stamped(result: dict) -> dict:
    """A result to write as a file, with the time it was made (`created_utc`: the report orders by it)."""
    now = datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    return {"created_utc": now, **result}


def json_line(obj) -> str:
    """One JSON object per line; NaN becomes null."""
    return json.dumps(plain(obj))
