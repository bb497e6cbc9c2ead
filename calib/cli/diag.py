"""`snowcal effects | synth | compare | diagnose | plan | extend`: parse, call, print."""

from __future__ import annotations

from pathlib import Path

import click

from calib.cli.common import (
    STUDY,
    Finite,
    FreeNames,
    batch_options,
    doubtful_option,
    json_line,
    load_measurements,
    progress_bar,
    terminate_as_interrupt,
)
from calib.datasets.synth import load_conditions, synth
from calib.fmt import fmt
from calib.measure import measurements as M
from calib.measure.measurements import OBSERVABLES
from calib.model import study as S
from calib.model.effects import describe, get_effect, parse_effect_option
from calib.stats.trust import VERIFY_MAX
from calib.validate.compare import compare
from calib.validate.diagnose import plan, run_diagnosis
from calib.validate.extend import extend


def _batch(jobs, executor, scheduler, retry_failed):
    return {"jobs": jobs, "executor": executor, "scheduler": scheduler, "retry_failed": retry_failed}


JSON = click.option("--json", "as_json", is_flag=True, help="print the result as one JSON object")
_MEASUREMENTS_CSV = click.option(
    "--measurements",
    "meas_path",
    required=True,
    type=click.Path(),
    help="measurements CSV (one row per measured pile and its conditions)",
)
DOUBTFUL = doubtful_option()


def MEASUREMENTS(f):
    """--measurements CSV and --doubtful (what to do with rows whose photograph is doubtful)."""
    return _MEASUREMENTS_CSV(DOUBTFUL(f))


def _replicates(low: int, default: int, what: str = "model piles per measured condition"):
    return click.option(
        "--replicates", type=click.IntRange(low, 50), default=default, show_default=True, help=what
    )


def _free_option(help_text: str, allow_none: bool = False):
    return click.option("--free", type=FreeNames(allow_none), default="X0", show_default=True, help=help_text)


@click.command("effects")
@JSON
def effects_cmd(as_json):
    """List the catalogued effects, their parameters and the physics each adds."""
    rows = describe()
    if as_json:
        click.echo(json_line(rows))
        return
    for r in rows:
        ps = ", ".join(
            f"{k}={v['default']:g} [{v['low']:g}, {v['high']:g}] {v['unit']}" for k, v in r["params"].items()
        )
        click.echo(
            f"{r['name']:<18} {'nested' if r['nested'] else 'replaces contact law'}; strength {r['strength']}"
        )
        click.echo(f"    {r['explanation']}")
        click.echo(
            f"    parameters: {ps}" + (f"; reads {', '.join(r['conditions'])}" if r["conditions"] else "")
        )


@click.command("synth")
@STUDY
@click.option(
    "--effect",
    "effect_opts",
    multiple=True,
    callback=lambda ctx, param, v: dict(parse_effect_option(e) for e in v),
    help="NAME=strength or NAME:param=v,... (truth only)",
)
@click.option(
    "--conditions",
    "cond_path",
    required=True,
    type=click.Path(),
    help="CSV of the conditions to make measurements at (experiment plus condition columns)",
)
@click.option("--out", "out", required=True, type=click.Path(), help="measurements CSV to write")
@click.option(
    "--noise-deg", type=Finite(0), default=0.5, show_default=True, help="reading noise added to each angle"
)
@click.option(
    "--replicates", type=click.IntRange(1, 50), default=2, show_default=True, help="truth piles per condition"
)
@click.option("--seed", type=click.IntRange(0), default=0, help="seed of the image degradation and noise")
@click.option(
    "--pile-seed",
    type=click.IntRange(0, 10000),
    default=0,
    show_default=True,
    help="which truth piles: 0 the first replicates, another value an independent set (fresh repeats)",
)
@click.option(
    "--observables",
    default="angle_deg,height_mm",
    show_default=True,
    help="measured columns: angle_deg plus any of height_mm, mass_g, bulk_density_kg_m3, discharge_s "
    "(a truth pile's value) and angle_traditional_deg (read from the photo: atan(2 height / base width))",
)
@JSON
@batch_options
def synth_cmd(
    study_path, effect_opts, cond_path, out, noise_deg, replicates, seed, pile_seed, observables, as_json, **b
):
    """Measurements from a truth model with an effect the model under test lacks."""
    st = S.load(study_path)
    effects = effect_opts
    conds = load_conditions(cond_path, st)
    with terminate_as_interrupt(), progress_bar("truth piles", not as_json) as cb:
        res = synth(
            st,
            effects,
            conds,
            out,
            noise_deg=noise_deg,
            replicates=replicates,
            seed=seed,
            pile_seed=pile_seed,
            observables=[o.strip() for o in observables.split(",") if o.strip()],
            progress=cb,
            **_batch(**b),
        )
    if as_json:
        click.echo(json_line(res))
    else:
        click.echo(
            f"wrote {res['out']}: {res['rows']} rows from {res['runs']} piles ({res['new_runs']} new); "
            f"pile-to-pile SD {fmt(res['pile_sd_deg'])} deg"
        )
        for f in res["failed"]:
            click.echo(f"  {f['experiment']}: {f['note']}")


@click.command("compare")
@STUDY
@MEASUREMENTS
@_replicates(1, 2)
@JSON
@click.option("--plots/--no-plots", default=True, help="write the measured-vs-predicted plots")
@batch_options
def compare_cmd(study_path, meas_path, doubtful, replicates, as_json, plots, **b):
    """Measured vs predicted at every measured condition: RMSE, bias, z, failures."""
    st, meas = load_measurements(study_path, meas_path, doubtful)
    with terminate_as_interrupt(), progress_bar("model piles", not as_json) as cb:
        res = compare(st, meas, replicates=replicates, progress=cb, write=True, plots=plots, **_batch(**b))
    _echo(res, as_json)


def _echo(res, as_json: bool) -> None:
    """The result as one JSON object (--json) or its text summary."""
    click.echo(json_line(res.to_json()) if as_json else res.summary().as_text())


@click.command("diagnose")
@STUDY
@MEASUREMENTS
@_free_option("base parameters refitted alongside each candidate, e.g. X0,X2")
@_replicates(2, 2, "model piles per probe and measured condition (2 or more: the scatter is needed)")
@click.option(
    "--effects",
    "only",
    default="",
    callback=lambda ctx, param, v: [get_effect(c).NAME for c in v.split(",") if c.strip()],
    help="comma-separated candidates (default: all the study lacks)",
)
@click.option(
    "--alpha",
    type=click.FloatRange(0, 1, min_open=True, max_open=True),
    default=0.01,
    show_default=True,
    help="significance level of the likelihood-ratio tests (Holm-corrected)",
)
@click.option("--curvature", is_flag=True, help="one more probe per free parameter: Gauss-Newton base refit")
@JSON
@batch_options
def diagnose_cmd(study_path, meas_path, doubtful, free, replicates, only, alpha, curvature, as_json, **b):
    """Which catalogued effect explains the misfit: signatures, LR tests (Holm), BIC, residual patterns."""
    st, meas = load_measurements(study_path, meas_path, doubtful)
    cands = only or None
    with terminate_as_interrupt(), progress_bar("probe piles", not as_json) as cb:
        res = run_diagnosis(
            st,
            meas,
            free=free,
            replicates=replicates,
            candidates=cands,
            alpha=alpha,
            curvature=curvature,
            progress=cb,
            write=True,
            **_batch(**b),
        )
    _echo(res, as_json)


@click.command("plan")
@STUDY
@click.option(
    "--conditions",
    "cond_path",
    required=True,
    type=click.Path(),
    help="CSV of candidate conditions (a measurements CSV also works)",
)
@_free_option("base parameters refitted before a candidate's change is judged, e.g. X0,X2")
@JSON
@batch_options
def plan_cmd(study_path, cond_path, free, as_json, **b):
    """Which conditions and observables would separate the candidate effects (from probe signatures)."""
    st = S.load(study_path)
    meas = (
        M.load(cond_path, study=st, measure_images=False)
        if _has_obs(cond_path)
        else _cond_only(cond_path, st)
    )
    with terminate_as_interrupt(), progress_bar("probe piles", not as_json) as cb:
        res = plan(st, meas, free=free, progress=cb, write=True, **_batch(**b))
    _echo(res, as_json)


def _has_obs(path) -> bool:
    head = Path(path).read_text().splitlines()[0].split(",") if Path(path).is_file() else []
    return any(h.strip() in OBSERVABLES or h.strip() == "image" for h in head)


def _cond_only(path, st):
    """A conditions CSV read as measurements without observations (for plan)."""
    conds = load_conditions(path, st)
    rows = []
    for i, c in enumerate(conds, start=2):
        rows.append(
            M.Row(
                line=i,
                experiment=c["experiment"],
                conditions={
                    k: c.get(k, float("nan") if k != "substrate" else "") for k in M.CONDITION_COLUMNS
                },
                covariates={},
                obs={},
                sd={},
            )
        )
    return M.Measurements(path=Path(path), rows=rows, columns=["experiment", *M.CONDITION_COLUMNS])


@click.command("extend")
@STUDY
@click.option(
    "--add",
    "effect",
    required=True,
    callback=lambda ctx, param, v: get_effect(v).NAME,
    help="catalogued effect to add (see `snowcal effects`)",
)
@MEASUREMENTS
@_free_option("base parameters recalibrated with the effect, e.g. X0,X2 ('none': the strength alone)", True)
@_replicates(1, 2)
@click.option("--hint", type=Finite(), default=None, help="expected strength (e.g. diagnose's estimate)")
@click.option(
    "--verify",
    type=click.IntRange(0, VERIFY_MAX),
    default=2,
    show_default=True,
    help="verification piles at the optimum per condition (each round's piles have seeds of their own)",
)
@click.option(
    "--trust-rounds",
    type=click.IntRange(1, 30),
    default=8,
    show_default=True,
    help="at most this many rounds of moving / refitting the search box",
)
@click.option(
    "--method",
    type=click.Choice(["auto", "mapped", "trust"]),
    default="auto",
    show_default=True,
    help="mapped: fit through the effect's parameter map on every cached pile (effects that act by a "
    "base parameter per condition, e.g. sintering); trust: the trust region over new piles; auto: mapped "
    "where the map stands for the effect",
)
@click.option(
    "--write-anyway", is_flag=True, help="write the extended study even when the fit did not converge"
)
@JSON
@batch_options
def extend_cmd(
    study_path,
    effect,
    meas_path,
    doubtful,
    free,
    replicates,
    hint,
    verify,
    trust_rounds,
    method,
    write_anyway,
    as_json,
    **b,
):
    """A new study with the effect, recalibrated against all measurements; RMSE before/after."""
    st, meas = load_measurements(study_path, meas_path, doubtful)
    name = effect
    with terminate_as_interrupt(), progress_bar("calibration piles", not as_json) as cb:
        res = extend(
            st,
            meas,
            name,
            free=free,
            replicates=replicates,
            hint=hint,
            verify=verify,
            max_rounds=trust_rounds,
            write_anyway=write_anyway,
            method=method,
            progress=cb,
            **_batch(**b),
        )
    _echo(res, as_json)


COMMANDS = [effects_cmd, synth_cmd, compare_cmd, diagnose_cmd, plan_cmd, extend_cmd]
