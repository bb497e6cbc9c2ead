"""CLI for the calibration routes: scan-cohesion, run-pb, ascent, run-ccd, optimize, seek, calibrate, report
(thin)."""

from __future__ import annotations

import click

from calib import route
from calib.cli.common import (
    STUDY,
    Finite,
    FreeNames,
    axial_option,
    batch_options,
    doubtful_option,
    load_measurements,
    progress_bar,
    terminate_as_interrupt,
)
from calib.errors import UserError
from calib.measure import measurements as M
from calib.model.study import load
from calib.model.studyfile import study_file
from calib.report import page as rep
from calib.stats.design import SCREENING_DESIGNS
from calib.validate.extend import calibrate_to_measurements


def _runner(st, jobs, executor, scheduler, retry_failed):
    return route.make_runner(
        st,
        progress_factory=progress_bar,
        jobs=jobs,
        executor=executor,
        scheduler=scheduler,
        retry_failed=retry_failed,
    )


def echo_result(st, result):
    """A stage's summary, then where its files are."""
    click.echo(result.summary().as_text())
    click.echo(f"  results: {route.results_dir(st, result.STAGE)}")


def echo_route(total, study_path):
    """A whole route's totals, and how to see it."""
    click.echo(f"{total.summary().as_text()}; `snowcal report --study {study_path}` writes the HTML report")


@click.command("scan-cohesion")
@STUDY
@click.option("--points", type=click.IntRange(3, 200), default=9, show_default=True, help="scan points in X0")
@click.option(
    "--low-J-m3",
    "low",
    type=Finite(0, True),
    default=None,
    help="scan start (default: half the study's X0 low)",
)
@click.option(
    "--high-J-m3",
    "high",
    type=Finite(0, True),
    default=None,
    help="scan end (default: 1.5 x the study's X0 high)",
)
@click.option(
    "--replicates",
    type=click.IntRange(1, 100),
    default=1,
    show_default=True,
    help="piles per design point (each with its own seed)",
)
@batch_options
def scan_cohesion(study_path, points, low, high, replicates, jobs, executor, scheduler, retry_failed):
    """1-D scan of X0: where piles stop running off and start to clog; suggests an X0 range."""
    st = load(study_path)
    with terminate_as_interrupt():
        s = route.scan_cohesion(
            st, _runner(st, jobs, executor, scheduler, retry_failed), points, low, high, replicates
        )
    echo_result(st, s)


@click.command("run-pb")
@STUDY
@click.option(
    "--design",
    type=click.Choice(SCREENING_DESIGNS),
    default="pb",
    show_default=True,
    help="pb: Plackett–Burman 12 (the paper); foldover: 24 runs; dsd: definitive screening, 17 runs",
)
@click.option(
    "--replicates",
    type=click.IntRange(1, 100),
    default=1,
    show_default=True,
    help="piles per design point (each with its own seed)",
)
@click.option(
    "--alpha",
    "alpha",
    type=click.FloatRange(0, 1, min_open=True, max_open=True),
    default=0.05,
    show_default=True,
    help="significance level",
)
@click.option("--x0-from-scan", is_flag=True, help="use the X0 range suggested by scan-cohesion")
@batch_options
def run_pb(study_path, design, replicates, alpha, x0_from_scan, jobs, executor, scheduler, retry_failed):
    """Screening of X0–X6: run the design, effects table, t/p, significant factors, Pareto chart."""
    st = load(study_path)
    with terminate_as_interrupt():
        s = route.run_pb(
            st,
            _runner(st, jobs, executor, scheduler, retry_failed),
            design,
            replicates,
            alpha,
            x0_from_scan=x0_from_scan,
        )
    echo_result(st, s)


BEYOND = click.option(
    "--beyond",
    type=click.IntRange(0, 20),
    default=0,
    show_default=True,
    help="when the ascent's last step is closest and still short of the target, run up to this many more "
    "steps past the screening box",
)


@click.command("ascent")
@STUDY
@click.option(
    "--steps",
    type=click.IntRange(2, 50),
    default=6,
    show_default=True,
    help="points along the steepest-ascent path",
)
@click.option(
    "--start",
    type=click.Choice(["edge", "centre"]),
    default="edge",
    show_default=True,
    help="edge: −1 → +1 over the steps; centre: 0 → +1",
)
@click.option(
    "--replicates",
    type=click.IntRange(1, 100),
    default=1,
    show_default=True,
    help="piles per design point (each with its own seed)",
)
@click.option(
    "--factors",
    type=FreeNames(),
    default=None,
    help="override the PB-significant factors, e.g. X0,X2,X5",
)
@click.option(
    "--max-factors",
    type=click.IntRange(2, 7),
    default=4,
    show_default=True,
    help="at most this many significant factors go on (the largest effects)",
)
@BEYOND
@batch_options
def ascent(
    study_path,
    steps,
    start,
    replicates,
    factors,
    max_factors,
    beyond,
    jobs,
    executor,
    scheduler,
    retry_failed,
):
    """Steepest ascent toward the target over the significant factors; writes the CCD ranges."""
    st = load(study_path)
    names = factors or None
    with terminate_as_interrupt():
        s = route.run_ascent(
            st,
            _runner(st, jobs, executor, scheduler, retry_failed),
            steps,
            start,
            replicates,
            names,
            max_factors,
            beyond,
        )
    echo_result(st, s)


def ccd_options(f):
    f = click.option(
        "--drop-failed",
        is_flag=True,
        help="fit without failed piles (listed in the results) instead of refusing",
    )(f)
    f = click.option(
        "--max-rounds",
        type=click.IntRange(0, 50),
        default=3,
        show_default=True,
        help="most rounds of re-running flagged CCD points",
    )(f)
    f = click.option(
        "--outlier-rule",
        type=click.Choice(["paper", "studentized"]),
        default="paper",
        show_default=True,
        help="paper: the paper's Q–Q/KDE rule; studentized: studentised residuals, Bonferroni at 5 %",
    )(f)
    f = click.option(
        "--bounds",
        type=click.Choice(["refuse", "clip"]),
        default="refuse",
        show_default=True,
        help="axial points outside physical bounds: refuse, or clip with a warning",
    )(f)
    f = axial_option(f)
    f = click.option(
        "--centre",
        type=click.IntRange(0, 100),
        default=14,
        show_default=True,
        help="centre runs (the paper: 14)",
    )(f)
    return f


@click.command("run-ccd")
@STUDY
@ccd_options
@batch_options
def run_ccd(
    study_path,
    centre,
    axial,
    bounds,
    outlier_rule,
    max_rounds,
    drop_failed,
    jobs,
    executor,
    scheduler,
    retry_failed,
):
    """CCD over the ascent factors: quadratic, ANOVA, surfaces, and the outlier iteration with re-runs."""
    st = load(study_path)
    with terminate_as_interrupt():
        s = route.run_ccd(
            st,
            _runner(st, jobs, executor, scheduler, retry_failed),
            centre,
            axial,
            bounds,
            outlier_rule,
            max_rounds,
            drop_failed,
        )
    echo_result(st, s)


@click.command("optimize")
@STUDY
@click.option(
    "--verify",
    type=click.IntRange(0, 100),
    default=3,
    show_default=True,
    help="verification piles at the optimum",
)
@click.option(
    "--method",
    type=click.Choice(["closest", "desirability"]),
    default="closest",
    show_default=True,
    help="closest: the paper's solution nearest the centre; desirability: Derringer–Suich",
)
@click.option("--no-write", is_flag=True, help="do not write [calibrated] into the study file")
@click.option(
    "--require-target",
    is_flag=True,
    help="stop (exit 2) when the model cannot reach the target inside the box, instead of verifying the "
    "nearest setting",
)
@batch_options
def optimize(study_path, verify, method, no_write, require_target, jobs, executor, scheduler, retry_failed):
    """Solve ŷ = target, show the level set, verify with piles, write [calibrated] into the study."""
    st = load(study_path)
    with terminate_as_interrupt():
        s = route.optimize(
            st,
            _runner(st, jobs, executor, scheduler, retry_failed),
            study_file=study_file(study_path),
            verify=verify,
            method=method,
            write_back=not no_write,
            require_target=require_target,
        )
    echo_result(st, s)


@click.command("seek")
@STUDY
@click.option(
    "--parameter",
    default=None,
    help="the one parameter the target pins (default: the study's [seek] parameter, else X0)",
)
@click.option(
    "--points", type=click.IntRange(2, 50), default=5, show_default=True, help="first design values"
)
@click.option(
    "--replicates", type=click.IntRange(1, 20), default=1, show_default=True, help="piles per value"
)
@click.option(
    "--batch", type=click.IntRange(2, 50), default=4, show_default=True, help="first verification batch"
)
@click.option(
    "--tolerance-deg", type=float, default=2.0, show_default=True, help="95 % CI half-width to reach"
)
@click.option("--budget", type=click.IntRange(4, 10000), default=40, show_default=True, help="piles at most")
@click.option("--low", type=float, default=None, help="first box low (default: the study's range)")
@click.option("--high", type=float, default=None, help="first box high (default: the study's range)")
@click.option(
    "--response",
    type=click.Choice(route.SEEK_RESPONSES),
    default="sector_mean_deg",
    show_default=True,
    help="a pile's angle: sector_mean_deg (the image method on 8 exact side views, averaged: what the "
    "measurement loop compares) or mean_deg (one camera view, as the paper's route)",
)
@click.option("--no-write", is_flag=True, help="do not write [calibrated] into the study file")
@batch_options
def seek(
    study_path,
    parameter,
    points,
    replicates,
    batch,
    tolerance_deg,
    budget,
    low,
    high,
    response,
    no_write,
    **batch_kw,
):
    """The recommended route: seek the one parameter's value whose piles reach the target; verify by CI."""
    st = load(study_path)
    opts = route.SeekOptions(
        parameter=parameter,
        points=points,
        replicates=replicates,
        batch=batch,
        tolerance_deg=tolerance_deg,
        budget=budget,
        low=low,
        high=high,
        response=response,
    )
    with terminate_as_interrupt():
        s = route.seek(st, _runner(st, **batch_kw), study_file(study_path), opts, write_back=not no_write)
    echo_result(st, s)


@click.command("calibrate")
@STUDY
@click.option(
    "--route",
    "route_name",
    type=click.Choice(["seek", "paper"]),
    default="seek",
    show_default=True,
    help="seek: the recommended noise-aware route (`snowcal seek` with its defaults); paper: the paper's "
    "PB → ascent → CCD → optimize chain, which the options below shape",
)
@click.option(
    "--quick", is_flag=True, help="fewer piles: 4 centre runs, 1 outlier round, 2 verification piles"
)
@click.option(
    "--scan/--no-scan",
    default=False,
    show_default=True,
    help="scan X0 first and screen over the suggested X0 range",
)
@click.option(
    "--design",
    type=click.Choice(SCREENING_DESIGNS),
    default="pb",
    show_default=True,
    help="screening design (see run-pb --help)",
)
@click.option(
    "--steps",
    type=click.IntRange(2, 50),
    default=6,
    show_default=True,
    help="points along the steepest-ascent path",
)
@BEYOND
@ccd_options
@click.option("--verify", type=click.IntRange(0, 100), default=None, help="verification piles (default 3)")
@click.option(
    "--measurements",
    "meas_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="calibrate against this measurement set (CSV) with the surrogate calibrator instead of the "
    "classic route",
)
@doubtful_option("with --measurements: ")
@click.option(
    "--free",
    type=FreeNames(),
    default="X0",
    show_default=True,
    help="with --measurements: parameters to fit, e.g. X0,X2",
)
@click.option(
    "--replicates",
    type=click.IntRange(1, 20),
    default=2,
    show_default=True,
    help="with --measurements: piles per design point and condition",
)
@click.option(
    "--trust-rounds",
    type=click.IntRange(1, 30),
    default=8,
    show_default=True,
    help="with --measurements: at most this many rounds of moving / refitting the search box",
)
@click.option(
    "--write-anyway",
    is_flag=True,
    help="with --measurements: write [calibrated] even when the calibration did not converge",
)
@batch_options
@click.pass_context
def calibrate(
    ctx,
    study_path,
    route_name,
    quick,
    scan,
    design,
    steps,
    beyond,
    centre,
    axial,
    bounds,
    outlier_rule,
    max_rounds,
    drop_failed,
    verify,
    meas_path,
    doubtful,
    free,
    replicates,
    trust_rounds,
    write_anyway,
    jobs,
    executor,
    scheduler,
    retry_failed,
):
    """Calibrate to the target: by default the recommended route (seek); --route paper runs the whole
    paper's route, [scan] → PB → ascent → CCD + outliers → optimize + verify.

    With --measurements, fit the --free parameters to a whole measurement set at once (a quadratic
    surrogate over DEM runs at every measured condition) and write them back as [calibrated].
    """
    if meas_path:
        return _fit_to_measurements(
            study_path,
            meas_path,
            free,
            replicates,
            jobs,
            executor,
            scheduler,
            retry_failed,
            verify=2 if verify is None else verify,
            max_rounds=trust_rounds,
            write_anyway=write_anyway,
            doubtful=doubtful,
        )
    src = ctx.get_parameter_source
    if route_name == "seek":
        return _seek_route(ctx, study_path, jobs, executor, scheduler, retry_failed)
    if quick:
        centre = centre if src("centre").name == "COMMANDLINE" else 4
        max_rounds = max_rounds if src("max_rounds").name == "COMMANDLINE" else 1
        verify = 2 if verify is None else verify
    verify = 3 if verify is None else verify
    st = load(study_path)
    with terminate_as_interrupt():
        out = route.run_route(
            st,
            _runner(st, jobs, executor, scheduler, retry_failed),
            study_path,
            scan=scan,
            design=design,
            steps=steps,
            beyond=beyond,
            centre=centre,
            alpha=axial,
            bounds=bounds,
            outlier_rule=outlier_rule,
            max_rounds=max_rounds,
            verify=verify,
            drop_failed=drop_failed,
            on_stage=lambda name, s: echo_result(st, s),
        )
    echo_route(out, study_path)


PAPER_ONLY = ("quick", "scan", "design", "steps", "beyond", "centre", "axial", "bounds", "outlier_rule")
PAPER_ONLY += ("max_rounds", "drop_failed", "verify")


def _seek_route(ctx, study_path, jobs, executor, scheduler, retry_failed):
    given = [p for p in PAPER_ONLY if ctx.get_parameter_source(p).name == "COMMANDLINE"]
    if given:
        names = ", ".join("--" + p.replace("_", "-") for p in given)
        raise UserError(
            f"calibrate: {names} shape the paper's route; add --route paper (or use `snowcal seek`)"
        )
    st = load(study_path)
    with terminate_as_interrupt():
        out = route.run_seek_route(
            st,
            _runner(st, jobs, executor, scheduler, retry_failed),
            study_path,
            on_stage=lambda name, s: echo_result(st, s),
        )
    echo_route(out, study_path)


def _fit_to_measurements(
    study_path,
    meas_path,
    free,
    replicates,
    jobs,
    executor,
    scheduler,
    retry_failed,
    verify=2,
    max_rounds=8,
    write_anyway=False,
    doubtful=M.DEFAULT_DOUBTFUL,
):
    st, meas = load_measurements(study_path, meas_path, doubtful)
    with terminate_as_interrupt(), progress_bar("calibrate (measurements)") as prog:
        res = calibrate_to_measurements(
            st,
            meas,
            study_path,
            write_anyway=write_anyway,
            free=free,
            replicates=replicates,
            jobs=jobs,
            verify=verify,
            max_rounds=max_rounds,
            progress=prog,
            executor=executor,
            scheduler=scheduler,
            retry_failed=retry_failed,
        )
    click.echo(res.summary().as_text())


@click.command("report")
@STUDY
@click.option(
    "--out",
    type=click.Path(dir_okay=False),
    default=None,
    help="HTML file (default: <study>/results/report.html)",
)
def report(study_path, out):
    """One self-contained HTML page with every table and plot of the stages that exist."""
    st = load(study_path)
    path = rep.write_report(st, out)
    click.echo(f"wrote {path}")


COMMANDS = [scan_cohesion, run_pb, ascent, run_ccd, optimize, seek, calibrate, report]
