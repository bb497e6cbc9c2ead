"""CLI: init, check, simulate, export (the simulation core)."""

from __future__ import annotations

from pathlib import Path

import click
import pandas as pd

from calib.cli.common import (
    STUDY,
    PrimeSeed,
    batch_options,
    json_line,
    progress_bar,
    terminate_as_interrupt,
)
from calib.fmt import fmt
from calib.model import presets
from calib.model.study import load, parse_overrides, runs_dir
from calib.sim import simulate as sim
from calib.sim.runner import write_geometry
from calib.sim.spec import make_spec


@click.command()
@click.argument("folder", type=click.Path(file_okay=False))
@click.option(
    "--preset",
    type=click.Choice(sorted(presets.PRESETS)),
    default="small",
    show_default=True,
    help="tiny: seconds per pile (tests); small: the default; paper: the paper's apparatus and grains",
)
@click.option("--force", is_flag=True, help="overwrite an existing study.toml")
def init(folder, preset, force):
    """Write a commented FOLDER/study.toml from a preset."""
    path = presets.init_study(folder, preset, force)
    st = load(path)
    click.echo(
        f"wrote {path}: {st.n_grains} grains of {st.grain_diameter * 1000:.2f} mm, "
        f"time step {st.timestep:.3g} s ({st.simulation['timestep_fraction']:g} of Rayleigh)"
    )


@click.command()
@STUDY
def check(study_path):
    """Validate a study file and print its derived quantities."""
    st = load(study_path)
    for k, v in sim.derived_report(st).items():
        click.echo(f"{k:34s} {v}")


@click.command()
@STUDY
@click.option("--set", "sets", multiple=True, metavar="X2=0.3", help="override a parameter (repeatable)")
@click.option(
    "--seed", type=PrimeSeed(), default=None, help="base seed (prime > 10000); default: the study's"
)
@click.option(
    "--replicates",
    type=click.IntRange(1, 1000),
    default=1,
    show_default=True,
    help="piles with their own seeds",
)
@click.option("--json", "as_json", is_flag=True, help="one JSON object per run per line")
@batch_options
def simulate(study_path, sets, seed, replicates, as_json, jobs, executor, scheduler, retry_failed):
    """Run funnel piles for one parameter set and print their measured angles."""
    st = load(study_path)
    overrides = parse_overrides(sets)
    with terminate_as_interrupt(), progress_bar("piles", enabled=replicates > 1) as prog:
        results = sim.simulate(
            st,
            overrides,
            seed=seed,
            replicates=replicates,
            jobs=jobs,
            executor=executor,
            scheduler=scheduler,
            progress=prog,
            retry_failed=retry_failed,
        )
    rows = [sim.summary_row(r) for r in results]
    if as_json:
        for row in rows:
            click.echo(json_line(row))
        return
    # (header, field): sector_mean_deg is what compare sets against a measured angle_deg; the camera
    # view's flanks follow; the rest are at the simulated (coarse-grained) scale
    cols = [
        ("status", "status"),
        ("sector_mean_deg", "sector_mean_deg"),
        ("sector_sd_deg", "sector_sd_deg"),
        ("camera_L_deg", "left_deg"),
        ("camera_R_deg", "right_deg"),
        ("camera_mean_deg", "mean_deg"),
        ("height_sim_mm", "height_mm"),
        ("bulk_kg_m3", "bulk_density_kg_m3"),
        ("mass_sim_g", "mass_kept_g"),
        ("discharge_sim_s", "discharge_s"),
    ]
    cols = [("seed", "seed"), *cols]
    width = [max(len(c), 8) for c, _ in cols]
    click.echo("  ".join(f"{c:>{w}s}" for (c, _), w in zip(cols, width)))
    for row in rows:
        click.echo("  ".join(f"{fmt(row[k]):>{w}s}" for (_, k), w in zip(cols, width)))
        if row["status"] != "ok":
            click.echo(f"    {row['status']}: {row['reason']}")
        for w in row["warnings"]:
            click.echo(f"    warning: {w}")
        click.echo(f"    run dir: {row['run_dir']}")
    click.echo(
        "sector_mean_deg: the angle `compare` sets against a measured angle_deg (8 azimuthal views); "
        f"camera_*: one view; *_sim: at the simulated scale (lengths x{st.scaling['factor']:g}), which "
        "compare converts to real scale"
    )
    if len(rows) > 1:
        stats = sim.replicate_stats(results, "sector_mean_deg")
        click.echo(
            f"sector_mean_deg over {stats['n_ok']} ok piles: mean {fmt(stats['mean_deg'])} deg, "
            f"SD {fmt(stats['sd_deg'])}, SEM {fmt(stats['sem_deg'])}"
        )


@click.command()
@STUDY
@click.option(
    "--format",
    "fmt_",
    type=click.Choice(["liggghts", "json"]),
    default="liggghts",
    show_default=True,
    help="a LIGGGHTS deck fragment, or the values as JSON",
)
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="file to write (default: stdout)")
def export(study_path, fmt_, out):
    """Write the calibrated contact properties as a LIGGGHTS deck fragment (or JSON)."""
    st = load(study_path)
    text = sim.export_text(st, fmt_)
    if out:
        Path(out).write_text(text)
        click.echo(f"wrote {out}")
    else:
        click.echo(text, nl=False)


@click.command("geometry")
@STUDY
@click.option(
    "--out", type=click.Path(file_okay=False), required=True, help="folder for platform.stl, funnel.stl"
)
def geometry_cmd(study_path, out):
    """Write the study's simulated platform and funnel as STL files (metres), e.g. to open in ParaView."""
    Path(out).mkdir(parents=True, exist_ok=True)
    for p in write_geometry(make_spec(load(study_path)), out):
        click.echo(f"wrote {p}")


@click.command("runs")
@STUDY
@click.option(
    "--csv", "csv_out", type=click.Path(dir_okay=False), default=None, help="also write the table as CSV"
)
def runs_cmd(study_path, csv_out):
    """List every run in the study's cache with its status, reason and angle."""
    st = load(study_path)
    rows = [r.flat() for r in sim.cached_runs(st)]
    if not rows:
        click.echo(f"no runs yet in {runs_dir(st)}")
        return
    df = pd.DataFrame(rows)
    if csv_out:
        df.to_csv(csv_out, index=False)
    counts = df["status"].value_counts().to_dict()
    click.echo(f"{len(df)} runs: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    for _, r in df.iterrows():
        params = " ".join(f"{k}={r[k]:.4g}" for k in ("X0", "X1", "X2", "X3", "X4", "X5", "X6"))
        click.echo(
            f"{r['key'][:10]}  {r['status']:8s} {fmt(r['mean_deg']):>6s} deg  seed {r['seed']}  {params}"
            + (f"  ({r['reason']})" if r["reason"] else "")
        )


COMMANDS = [init, check, simulate, export, geometry_cmd, runs_cmd]
