"""`snowcal design` and `snowcal fit`: the simulation-free statistics commands."""

from __future__ import annotations

import json
from pathlib import Path

import click
import pandas as pd
from rich.console import Console
from rich.table import Table

from calib.cli.common import axial_option
from calib.errors import UserError
from calib.fmt import fmt
from calib.jsonsafe import plain
from calib.stats import design as D
from calib.stats.outliers import paper_rule, studentized_outliers
from calib.stats.rsm import QuadraticRSM, n_params
from calib.viz.plots_stats import contour_plots, qq_plot


def parse_factors(text: str) -> list[str]:
    """'A,B,C' → ['A', 'B', 'C'] (no blanks, no duplicates)."""
    names = [f.strip() for f in text.split(",") if f.strip()]
    if not names:
        raise UserError("--factors: give a comma-separated list, e.g. --factors A,B,C")
    dup = {f for f in names if names.count(f) > 1}
    if dup:
        raise UserError(f"--factors: duplicate name(s) {', '.join(sorted(dup))}")
    return names


def parse_ranges(text: str | None, factors: list[str]) -> dict[str, tuple[float, float]] | None:
    """'A=0.1:0.5,B=0:1' → {'A': (0.1, 0.5), …}; every factor needs a range, low < high."""
    if not text:
        return None
    out = {}
    for item in text.split(","):
        if not item.strip():
            continue
        try:
            name, span = item.split("=")
            lo, hi = (float(v) for v in span.split(":"))
        except ValueError:
            raise UserError(
                f"--ranges: cannot read {item.strip()!r}; write NAME=LOW:HIGH, e.g. A=0.1:0.5"
            ) from None
        name = name.strip()
        if name not in factors:
            raise UserError(f"--ranges: {name!r} is not one of --factors {', '.join(factors)}")
        if not lo < hi:
            raise UserError(f"--ranges: {name} low {lo:g} must be below high {hi:g}")
        out[name] = (lo, hi)
    missing = [f for f in factors if f not in out]
    if missing:
        raise UserError(f"--ranges: no range for {', '.join(missing)}; give NAME=LOW:HIGH for every factor")
    return out


@click.command()
@click.argument("kind", type=click.Choice([*D.SCREENING_DESIGNS, "ccd"]))
@click.option("--factors", required=True, help="Comma-separated factor names, in order.")
@click.option(
    "--centre",
    type=click.IntRange(0, 100),
    default=14,
    show_default=True,
    help="CCD centre runs (the paper used 14).",
)
@axial_option
@click.option(
    "--ranges", default=None, help='Actual ranges "A=LOW:HIGH,B=…" (coded −1/+1); without, write coded units.'
)
@click.option("--seed", type=click.IntRange(0), default=None, help="Randomise run_order with this seed.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="CSV file to write.")
def design(kind, factors, centre, axial, ranges, seed, out):
    """Write a PB12, foldover PB24, definitive screening or central composite design as CSV."""
    names = parse_factors(factors)
    rng = parse_ranges(ranges, names)
    if kind in D.SCREENING_DESIGNS:
        df = D.screening_design(kind, names, seed)
    else:
        df = D.central_composite(names, n_centre=centre, alpha=axial, seed=seed)
    if rng:
        df = D.to_actual(df, rng)
    df.to_csv(out, index=False)
    click.echo(f"wrote {len(df)} runs to {out}")


def _read(path: str) -> pd.DataFrame:
    p = Path(path)
    if not p.is_file():
        raise UserError(f"data file {path} not found; give the CSV of design settings and responses")
    try:
        return pd.read_csv(p)
    except Exception as err:  # pandas raises many kinds
        raise UserError(
            f"data file {path}: cannot read as CSV ({type(err).__name__}); save it as comma-separated text"
        ) from None


def fit_report(
    data: pd.DataFrame,
    factors: list[str],
    response: str,
    ranges=None,
    weights: str | None = None,
    source: str = "data",
) -> tuple[QuadraticRSM, dict, object]:
    """Validate, fit the quadratic, run both outlier checks once; return (model, JSON-ready dict,
    QQResult)."""
    missing = [c for c in [*factors, response, *([weights] if weights else [])] if c not in data.columns]
    if missing:
        raise UserError(
            f"{source}: column(s) {', '.join(missing)} missing; "
            f"columns are {', '.join(map(str, data.columns))}"
        )
    for c in [*factors, response]:
        if not pd.api.types.is_numeric_dtype(data[c]) or data[c].isna().any():
            raise UserError(f"{source}: column {c!r} must be numeric with no blanks; fill or drop those rows")
    need = n_params(len(factors)) + 1
    if len(data) < need:
        raise UserError(
            f"{source}: {len(data)} rows is too few to fit the quadratic in {len(factors)} factors; "
            f"at least {need} needed"
        )
    X = D.to_coded(data, ranges) if ranges else data
    model = QuadraticRSM(factors).fit(
        X[factors], data[response].to_numpy(float), data[weights].to_numpy(float) if weights else None
    )
    qq = paper_rule(model.resid_)
    st = studentized_outliers(model)
    s = model.summary_dict(ranges, response)
    s["outliers"] = qq.flagged
    s["studentized_outliers"] = st.flagged
    s["outlier_rule"] = {
        "paper": "Q–Q/KDE, Z=Φ⁻¹((i−0.5)/n), Scott bandwidth, Δq at KDE-CDF 0.95",
        "studentized": f"externally studentised, Bonferroni |t| > {st.bound:.4g} (α=0.05)",
    }
    s["response"] = response
    s = plain(s)
    return model, s, qq


def _print_tables(model: QuadraticRSM, s: dict, response: str) -> None:
    con = Console()
    letters = ", ".join(f"{k}={v}" for k, v in s["factor_letters"].items())
    con.print(f"[bold]Quadratic model for {response}[/bold]  ({letters}; coded units; ANOVA type III)")
    t = Table("term", "coefficient", "std error")
    for k, v in s["coefficients"].items():
        t.add_row(k, f"{v:.5g}", f"{s['std_errors'][k]:.3g}")
    con.print(t)
    a = Table("source", "sum sq", "df", "mean sq", "F", "p")
    for src, row in s["anova"].items():
        a.add_row(
            src,
            fmt(row["sum_sq"], 5, sig=True, missing=""),
            str(int(row["df"])),
            fmt(row["mean_sq"], 4, sig=True, missing=""),
            fmt(row["F"], 4, sig=True, missing=""),
            fmt(row["p"], 4, sig=True, missing=""),
        )
    con.print(a)
    con.print(
        f"R² {s['r2']:.4f}  adj R² {s['adj_r2']:.4f}  pred R² {s['pred_r2']:.4f}  "
        f"adeq precision {s['adeq_precision']:.3g}  CV {s['cv_pct']:.3g} %  std dev {s['std_dev']:.4g}"
    )
    con.print(f"coded: {s['coded_equation']}")
    if "actual_equation" in s:
        con.print(f"actual: {s['actual_equation']}")
    con.print(
        f"paper-rule outliers (0-based rows): {s['outliers'] or 'none'}; "
        f"studentised (Bonferroni) outliers: {s['studentized_outliers'] or 'none'}"
    )


@click.command()
@click.argument("data_file", metavar="DATA.csv")
@click.option(
    "--factors", required=True, help="Comma-separated factor columns, in order (letters A, B, … follow it)."
)
@click.option("--response", required=True, help="Response column.")
@click.option(
    "--ranges", default=None, help='Actual ranges "A=LOW:HIGH,…"; without, factor columns are coded units.'
)
@click.option("--weights", default=None, help="Column of replicate counts when rows are averages (WLS).")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary instead of tables.")
@click.option(
    "--plots", type=click.Path(file_okay=False), default=None, help="Write Q–Q and contour plots here."
)
def fit(data_file, factors, response, ranges, weights, as_json, plots):
    """Fit the full quadratic with ANOVA and a first-pass outlier check (no simulation)."""
    names = parse_factors(factors)
    rng = parse_ranges(ranges, names)
    data = _read(data_file)
    model, s, qq = fit_report(data, names, response, rng, weights, source=data_file)
    if plots:
        s["plots"] = [
            str(qq_plot(qq, Path(plots) / "qq.png")),
            str(contour_plots(model, Path(plots) / "contours.png", rng, label=f"predicted {response}")),
        ]
    if as_json:
        click.echo(json.dumps(s, indent=2))
    else:
        _print_tables(model, s, response)


COMMANDS = [design, fit]
