"""The measurements CSV: one row per measured pile, its conditions, covariates and observations.

Schema (docs/diagnosis.md): `experiment` (required, a label); conditions `platform_diameter_mm`,
`drop_height_mm`, `particle_diameter_mm`, `temperature_c`, `substrate` (each optional; blank = the
study's value); observations `angle_deg` and/or `image` (path relative to the CSV's folder, measured
with calib.repose.measure_image), optional `angle_left_deg`, `angle_right_deg`, `angle_traditional_deg`
(a blank cell of a row with an image is measured from the photo), `height_mm`, `mass_g`,
`bulk_density_kg_m3`, `discharge_s`, `clogged`; uncertainties `sd_deg` (SD of one measured flank angle
about its condition's true mean: pile-to-pile plus reading) and `sd_<observable>` for the others. Any
other column is kept as a covariate (numeric if it parses).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

from calib.errors import UserError
from calib.model.conditions import CONDITION_COLUMNS, check_conditions

# observation column -> (RunResult observable, how the simulated value maps to real scale)
# scale: "angle" unchanged, "length" / factor, "mass" / factor^3, "time" / sqrt(factor), "none"
# A measured angle_deg is one photograph; its prediction is the same method on 8 exact views of each
# simulated pile (sector_mean_deg): the same expected value with less scatter (bench/dem_outline.md).
# surface_deg (line fits of each side's exact outlines over one band: under half the side-to-side SD on
# the small preset) is reported beside it but not used: its bias against the camera route is larger than
# its SE at some pile sizes (bench/surface.md, docs/measurement.md).
OBSERVABLES: dict[str, tuple[str, str]] = {
    "angle_deg": ("sector_mean_deg", "angle"),
    "angle_left_deg": ("left_deg", "angle"),
    "angle_right_deg": ("right_deg", "angle"),
    # atan(2 H / base width) of the same side view: the photo's height against its width, scale-free.
    # On a 13-grain pile it scatters 1.5-2.3 deg where the flank angle scatters 3-4 (docs/diagnosis.md).
    "angle_traditional_deg": ("traditional_deg", "angle"),
    "height_mm": ("height_mm", "length"),
    "mass_g": ("mass_kept_g", "mass"),
    "bulk_density_kg_m3": ("bulk_density_kg_m3", "none"),
    "discharge_s": ("discharge_s", "time"),
}
RESERVED = (
    {"experiment", "image", "clogged", "sd_deg"}
    | set(CONDITION_COLUMNS)
    | set(OBSERVABLES)
    | {f"sd_{k}" for k in OBSERVABLES}
)
FLANK_ANGLES = ("angle_deg", "angle_left_deg", "angle_right_deg")  # their SD is `sd_deg`
# measured from a row's image where its column is present and blank: column -> repose.PileAngles field
FROM_PHOTO = {"angle_traditional_deg": "traditional_deg"}
ANGLES = tuple(c for c, (_, kind) in OBSERVABLES.items() if kind == "angle")  # each must lie in (0, 90)
DEFAULT_REL_SD = 0.05  # relative SD assumed for non-angle observables without an sd_ column
# What to do with a row whose photograph the image method doubts (repose.doubt_reasons): keep it as it
# is (default, with a warning naming it), down-weight it (its angle SDs times DOUBT_SD_FACTOR, a weight
# of 1/9), or drop it. Why keep: the prediction is the same paper method on simulated outlines, so a gap
# between the paper angle and a line on a rough pile is part of what is compared (docs/measurement.md).
DOUBTFUL_CHOICES = ("keep", "downweight", "drop")
DEFAULT_DOUBTFUL = "keep"
DOUBT_SD_FACTOR = 3.0


@dataclass
class Row:
    line: int  # line number in the CSV (header = 1)
    experiment: str
    conditions: dict  # real-scale condition values (NaN / "" when blank)
    covariates: dict
    obs: dict  # observation column -> value
    sd: dict  # observation column -> SD (as given; NaN = use the default)
    clogged: bool | None = None
    image: str = ""
    image_warnings: list = field(default_factory=list)
    doubtful: str = ""  # why the row's photograph is to doubt ("" = not doubtful)


@dataclass
class Measurements:
    path: Path
    rows: list[Row]
    columns: list[str]
    doubtful: str = DEFAULT_DOUBTFUL  # what was done with doubtful rows (DOUBTFUL_CHOICES)
    doubtful_rows: list = field(default_factory=list)  # (experiment, reason) of every doubtful row
    warnings: list = field(default_factory=list)  # one line each, for the CLI to print

    @property
    def observables(self) -> list[str]:
        """Observation columns with at least one value, in schema order."""
        return [k for k in OBSERVABLES if any(k in r.obs for r in self.rows)]

    @property
    def covariate_names(self) -> list[str]:
        return [c for c in self.columns if c not in RESERVED]

    def varied_columns(self) -> list[str]:
        """Conditions and covariates that take more than one value over the rows."""
        out = []
        for c in list(CONDITION_COLUMNS) + self.covariate_names:
            vals = {repr(r.conditions.get(c, r.covariates.get(c))) for r in self.rows}
            if len(vals) > 1:
                out.append(c)
        return out

    def column_values(self, col: str) -> list:
        return [r.conditions[col] if col in r.conditions else r.covariates.get(col) for r in self.rows]


def _num(text: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UserError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise UserError(f"{where}: must be finite")
    return v


def _bool(text: str, where: str) -> bool:
    t = text.strip().lower()
    if t in ("1", "true", "yes", "y"):
        return True
    if t in ("0", "false", "no", "n"):
        return False
    raise UserError(f"{where}: {text!r} is not yes/no (use 1/0, true/false or yes/no)")


def _read_csv(p: Path) -> tuple[list, list]:
    """(columns, rows as dicts of stripped text) of a measurements CSV whose header names a label column and
    an observation column, and an SD column only for a known observable."""
    with open(p, newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None:
            raise UserError(f"{p}: empty file; the first line must be a header with `experiment`")
        cols = [c.strip() for c in reader.fieldnames]
        raw_rows = [{(k or "").strip(): (v or "").strip() for k, v in rec.items()} for rec in reader]
    if "experiment" not in cols:
        raise UserError(f"{p}: column `experiment` is missing (one label per measured pile)")
    if not any(c in cols for c in list(OBSERVABLES) + ["image"]):
        raise UserError(
            f"{p}: no usable observation column; give `angle_deg` or `image` "
            f"(or one of {', '.join(OBSERVABLES)})"
        )
    for c in cols:
        if c.startswith("sd_") and c != "sd_deg" and c[3:] not in OBSERVABLES:
            raise UserError(f"{p}: column {c}: no observable {c[3:]!r} to attach an SD to")
    if not raw_rows:
        raise UserError(f"{p}: no data rows")
    return cols, raw_rows


def _observations(rec: dict, where: str) -> tuple[dict, dict]:
    """(observables, their SDs) of one CSV row: numbers, SDs positive, angles in (0, 90) degrees."""
    obs, sd = {}, {}
    for c in OBSERVABLES:
        t = rec.get(c, "")
        if t:
            obs[c] = _num(t, f"{where} {c}")
    for c in OBSERVABLES:
        key = "sd_deg" if c in FLANK_ANGLES else f"sd_{c}"
        t = rec.get(key, "")
        if t:
            v = _num(t, f"{where} {key}")
            if v <= 0:
                raise UserError(f"{where} {key}: must be positive")
            sd[c] = v
    for c in ANGLES:
        if c in obs and not 0 < obs[c] < 90:
            raise UserError(f"{where} {c}: {obs[c]:g} is not an angle in (0, 90) degrees")
    return obs, sd


def _row(rec: dict, i: int, p: Path, cols: list, study, measure_images: bool) -> Row:
    """CSV line i (the header is line 1) as a checked Row: conditions, observables and their SDs,
    clogged, covariates (every other column), the photo measured."""
    where = f"{p.name} line {i}"
    exp = rec.get("experiment", "")
    if not exp:
        raise UserError(f"{where} experiment: blank; every row needs a label")
    cond = {}
    for c in CONDITION_COLUMNS:
        t = rec.get(c, "")
        if c == "substrate":
            cond[c] = t
        else:
            cond[c] = _num(t, f"{where} {c}") if t else math.nan
    obs, sd = _observations(rec, where)
    row = Row(
        line=i, experiment=exp, conditions=cond, covariates={}, obs=obs, sd=sd, image=rec.get("image", "")
    )
    if rec.get("clogged", ""):
        row.clogged = _bool(rec["clogged"], f"{where} clogged")
    for c in cols:
        if c not in RESERVED:
            t = rec.get(c, "")
            try:
                row.covariates[c] = float(t)
            except ValueError:
                row.covariates[c] = t
    if row.image and measure_images:
        _measure_row_image(row, p.parent, where, [c for c in FROM_PHOTO if c in cols])
    if not row.obs and not row.clogged:
        raise UserError(f"{where}: no observation (angle_deg, image or another observable column is blank)")
    if study is not None:
        check_conditions(study, {k: v for k, v in cond.items() if v == v and v != ""}, where)
    return row


def load(path, study=None, measure_images: bool = True, doubtful: str = DEFAULT_DOUBTFUL) -> Measurements:
    """Read and validate a measurements CSV; images are measured with calib.repose.measure_image.

    With `study` given, each row's conditions are checked against what the apparatus can represent.
    doubtful: keep | downweight | drop the rows whose photograph the image method doubts (`apply_doubt`).
    """
    if doubtful not in DOUBTFUL_CHOICES:
        raise UserError(f"doubtful rows: {doubtful!r}; use one of {', '.join(DOUBTFUL_CHOICES)}")
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: measurements file not found")
    cols, raw_rows = _read_csv(p)
    rows = [_row(rec, i, p, cols, study, measure_images) for i, rec in enumerate(raw_rows, start=2)]
    return apply_doubt(Measurements(path=p, rows=rows, columns=cols), doubtful, study)


def apply_doubt(meas: Measurements, choice: str, study=None) -> Measurements:
    """Keep, down-weight (angle SDs x DOUBT_SD_FACTOR) or drop the doubtful rows; one warning names them."""
    bad = [r for r in meas.rows if r.doubtful]
    meas.doubtful = choice
    meas.doubtful_rows = [(r.experiment, r.doubtful) for r in bad]
    if not bad:
        return meas
    if choice == "drop" and len(bad) == len(meas.rows):
        raise UserError(
            f"{meas.path.name}: every row's photo is doubtful ({', '.join(r.experiment for r in bad)}); "
            "nothing left after dropping them: use doubtful rows keep or downweight"
        )
    if choice == "drop":
        meas.rows = [r for r in meas.rows if not r.doubtful]
    elif choice == "downweight":
        for r in bad:
            for c in FLANK_ANGLES:  # the doubt is about a flank's fit, not the pile's height and width
                if c in r.obs:
                    base = r.sd.get(c, math.nan)
                    if not math.isfinite(base):
                        base = default_sd(c, r.obs[c], study)
                    r.sd[c] = DOUBT_SD_FACTOR * base
    done = {"keep": "kept at full weight", "downweight": f"down-weighted (SD x {DOUBT_SD_FACTOR:g})"}
    meas.warnings.append(
        f"{meas.path.name}: doubtful photo(s) {done.get(choice, 'dropped')}: "
        + "; ".join(f"{r.experiment} ({r.doubtful})" for r in bad)
    )
    return meas


def _measure_row_image(row: Row, folder: Path, where: str, from_photo: list | tuple = ()) -> None:
    """The row's photo measured: its angles unless `angle_deg` is given, and each `from_photo` column
    left blank (a given value wins)."""
    from calib.measure import repose

    img = folder / row.image
    if not img.is_file():
        raise UserError(f"{where} image: {row.image} not found (paths are relative to the CSV's folder)")
    width = row.conditions.get("platform_diameter_mm", math.nan)
    kw = {"platform_width_mm": width} if math.isfinite(width) else {}
    try:
        res = repose.measure_image(str(img), **kw)
    except UserError:
        raise
    except Exception as err:
        raise UserError(f"{where} image: {row.image} could not be read ({err})") from None
    ok = getattr(res, "ok", False) and res.mean_deg is not None and math.isfinite(res.mean_deg)
    if not ok:
        why = "; ".join(res.warnings) or "no pile outline found"
        raise UserError(f"{where} image: {row.image} is unmeasurable ({why})")
    row.image_warnings = list(res.warnings)
    row.doubtful = res.doubtful
    for c in from_photo:
        if c in row.obs:
            continue
        v = from_photo_value(res, c)
        if not math.isfinite(v):
            raise UserError(
                f"{where} {c}: blank, and the image {row.image} does not give it; "
                "fill it in or drop the column"
            )
        row.obs[c] = v
    if "angle_deg" in row.obs:  # a given angle wins; the image is then only checked to be measurable
        return
    row.obs["angle_deg"] = float(res.mean_deg)
    if res.left_deg is not None and math.isfinite(res.left_deg):
        row.obs.setdefault("angle_left_deg", float(res.left_deg))
    if res.right_deg is not None and math.isfinite(res.right_deg):
        row.obs.setdefault("angle_right_deg", float(res.right_deg))


def from_photo_value(res, column: str) -> float:
    """The FROM_PHOTO `column`'s value in one measured photo (repose.PileAngles), NaN where it gives none."""
    v = getattr(res, FROM_PHOTO[column], None)
    return float(v) if v is not None and math.isfinite(v) else math.nan


def default_sd(column: str, value: float, study=None) -> float:
    """The SD used for an observation without an sd column."""
    if column.startswith("angle"):  # the flank angle's SD: an upper bound for the traditional angle's
        return float(study.target["sd_deg"]) if study is not None else 2.5
    return max(abs(value) * DEFAULT_REL_SD, 1e-9)


def to_real(column: str, sim_value: float, factor: float) -> float:
    """A simulated observable mapped to the real (unscaled) apparatus."""
    kind = OBSERVABLES[column][1]
    if kind == "length":
        return sim_value / factor
    if kind == "mass":
        return sim_value / factor**3
    if kind == "time":
        return sim_value / math.sqrt(factor)
    return sim_value


def write_csv(path, rows: list[dict], columns: list[str] | None = None) -> Path:
    """Write dict rows as a measurements CSV (columns in the given order, then the rest)."""
    path = Path(path)
    cols = list(columns or [])
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow(
                {
                    k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                    for k, v in r.items()
                }
            )
    return path
