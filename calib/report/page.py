"""One self-contained HTML report of a study folder: the classic route, then the loop per measurement set.

Route stages as before; for each measurement set its compare, diagnose, plan and extend results in the
order they were made, the piles (measured photograph beside the model's pile, before and after each
extension, and a 3D view) and a summary on top. Images are embedded as data URIs, so the page opens
anywhere without snowcal or the results folder.
"""

from __future__ import annotations

import html
import json
import math
import re
import time
from pathlib import Path

import jinja2
import pandas as pd

from calib.errors import UserError
from calib.fmt import cell
from calib.measure.measurements import RESERVED
from calib.model.study import PARAM_KEYS, PARAMETERS, Study, load
from calib.report import loop as L
from calib.report import loopdata as D
from calib.resources import data_dir
from calib.route import results_dir
from calib.route.results import (
    AscentResult,
    CCDResult,
    OptimumResult,
    ScanResult,
    ScreeningResult,
    SeekResult,
    StageResult,
)
from calib.route.stage import load_route, load_stage
from calib.validate.signatures import study_effects
from calib.viz import piles as P

TITLES = {
    "seek": "Recommended route: seek the target, verified by its confidence interval",
    "scan": "1. Cohesion scan (X0)",
    "pb": "2. Screening (Plackett–Burman)",
    "ascent": "3. Steepest ascent",
    "ccd": "4. Central composite design, quadratic model and outlier iteration",
    "optimize": "5. Optimum, level set and verification",
}

TABLE_DIGITS = 4  # a stage table's numbers: one digit more than the text around them
_RUN_COLS = ["status", "reason", "angle_deg", "left_deg", "right_deg", "cached"] + [
    f"{k}{PARAMETERS[k][1]}" for k in PARAM_KEYS
]


def table_html(df: pd.DataFrame, index: bool = False) -> str:
    """A DataFrame as an HTML table with compact number formatting (NaN shown as –)."""
    if index:
        df = df.reset_index()
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    rows = []
    for _, r in df.iterrows():
        cls = ""
        if "status" in df.columns and r["status"] not in ("ok", None) and isinstance(r["status"], str):
            cls = ' class="failed"'
        rows.append(
            f"<tr{cls}>"
            + "".join(
                f"<td>{cell(v.item() if hasattr(v, 'item') else v, TABLE_DIGITS)}</td>" for v in r.values
            )
            + "</tr>"
        )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _csv(folder: Path, name: str, cols=None, index=False) -> str | None:
    p = folder / name
    if not p.is_file():
        return None
    df = pd.read_csv(p, index_col=0 if index else None)
    if cols:
        df = df[[c for c in cols if c in df.columns]]
    return table_html(df, index=index)


def _img(folder: Path, name: str) -> dict | None:
    """A stage's plot as an embedded image (loopdata.embed_png)."""
    return D.embed_png(folder / name, name)


def _kv(d: dict) -> str:
    def td(v) -> str:
        return html.escape(json.dumps(v)) if isinstance(v, (list, dict)) else cell(v, TABLE_DIGITS)

    rows = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{td(v)}</td></tr>" for k, v in d.items())
    return f"<table class='kv'>{rows}</table>"


def _section(study: Study, stage: str) -> dict | None:
    """A route stage's section; a stage.json this code cannot read is shown as not available, not a crash."""
    try:
        return _route_section(study, stage)
    except (UserError, KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
        return {
            "id": stage,
            "title": TITLES[stage],
            "facts": "",
            "accounting": "",
            "tables": [],
            "images": [],
            "equations": [],
            "notes": [f"stage.json not readable by this report ({type(err).__name__}: {err}): not available"],
        }


def _seek_part(r: SeekResult, folder: Path, tables: list, notes: list, equations: list) -> dict:
    """The recommended route's stage: target, value found, its verification, every pile."""
    v = r.verified()
    facts = {
        "target (°)": r.target_deg,
        "target reached": "yes" if r.target_reached else "NO",
        f"value found, {r.parameter} ({r.unit})": r.value,
        "verification piles": v.piles,
        "verification mean (°)": v.mean_deg,
        "95 % CI (°)": " … ".join(f"{x:.2f}" for x in v.ci95_deg or []) or None,
        f"half-width (°), asked ≤ {r.tolerance_deg:g}": v.half_width_deg,
        "piles spent / budget": f"{r.piles} / {r.budget}",
    }
    notes += [ln.strip() for ln in r.summary().as_text().splitlines()[1:]]
    cols = ["step", "phase", "x", "replicate"] + _RUN_COLS
    tables.append(("Every pile (x: the value of the parameter sought)", _csv(folder, "runs.csv", cols)))
    return facts


def _scan_part(r: ScanResult, folder: Path, tables: list, notes: list, equations: list) -> dict:
    """The X0 scan: its range, the suggested range off the cliffs, the points and piles."""
    facts = {
        "scan range X0 (J/m3)": f"{r.low_J_m3:.4g} – {r.high_J_m3:.4g}",
        "points": r.points,
        "suggested X0 low (J/m3)": r.suggested_low_J_m3,
        "suggested X0 high (J/m3)": r.suggested_high_J_m3,
        "failure below the range": r.cliffs["low_side"],
        "failure above the range": r.cliffs["high_side"],
    }
    tables.append(("Scan points", _csv(folder, "points.csv")))
    tables.append(
        ("Every pile", _csv(folder, "runs.csv", ["point", "replicate", "X0_J_m3_scan"] + _RUN_COLS[:6]))
    )
    return facts


def _pb_part(r: ScreeningResult, folder: Path, tables: list, notes: list, equations: list) -> dict:
    """Screening: the design, its error estimate, the significant factors, effects, piles and ranges."""
    facts = {
        "design": r.design,
        "design runs × replicates": f"{r.n_design_runs} × {r.replicates}",
        "error estimate": f"{r.error_source} ({r.error_df} df)",
        "significance level": r.alpha,
        "significant factors": ", ".join(r.significant) or "none",
        "mean angle (°)": r.mean_angle_deg,
        "target (°)": r.target_deg,
    }
    if r.resolution_note:
        notes.append(r.resolution_note)
    notes += r.notes
    tables.append(
        (
            "Effects (contribution % = SS / total SS; t and p from the error estimate above)",
            _csv(folder, "effects.csv", index=True),
        )
    )
    tables.append(("Design and piles", _csv(folder, "runs.csv", ["run", "replicate"] + _RUN_COLS)))
    tables.append(
        (
            "Ranges (−1 / +1)",
            table_html(
                pd.DataFrame(
                    [
                        {"factor": k, "parameter": PARAMETERS[k][0], "low": v[0], "high": v[1]}
                        for k, v in r.ranges.items()
                    ]
                )
            ),
        )
    )
    return facts


def _ascent_part(r: AscentResult, folder: Path, tables: list, notes: list, equations: list) -> dict:
    """Steepest ascent: direction, best step, the path and the CCD ranges chosen around it."""
    ccd = r.ccd_setup()
    facts = {
        "factors": ", ".join(r.factors),
        "start angle (PB mean, °)": r.current_angle_deg,
        "target (°)": r.target_deg,
        "best step": r.best_step,
        "best angle (°)": r.best_angle_deg,
        "direction (+1 up, −1 down)": ", ".join(f"{f} {d:+d}" for f, d in r.direction.items()),
    }
    tables.append(("Path", _csv(folder, "path.csv")))
    tables.append(
        (
            "CCD ranges chosen (neighbours of the best step)",
            table_html(
                pd.DataFrame(
                    [
                        {"factor": f, "low": lo, "high": hi, "centre": ccd.centre[f]}
                        for f, (lo, hi) in ccd.ranges.items()
                    ]
                )
            ),
        )
    )
    if ccd.fixed:
        tables.append(
            (
                "Held at the middle level",
                table_html(pd.DataFrame([{"factor": f, "value": v} for f, v in ccd.fixed.items()])),
            )
        )
    return facts


def _outlier_groups(r: CCDResult) -> str:
    """The CCD's outlier groups as a table: fit, flagged rows under both rules, the group's equation."""
    return table_html(
        pd.DataFrame(
            [
                {
                    "group": g["group"],
                    "piles": g["n_piles"],
                    "R²": g["stats"]["r2"],
                    f"flagged ({r.outlier_rule})": ", ".join(map(str, g["flagged_rows"])) or "none",
                    "paper rule Δq": g["paper_threshold_deg"],
                    "paper rule rows": ", ".join(map(str, g["paper_rule_rows"])) or "none",
                    "Bonferroni bound": g["studentized_bound"],
                    "max |t|": g["max_abs_studentized_t"],
                    "studentised rows": ", ".join(map(str, g["studentized_rows"])) or "none",
                    "equation": g["equation"],
                }
                for g in r.groups
            ]
        )
    )


def _ccd_part(r: CCDResult, folder: Path, tables: list, notes: list, equations: list) -> dict:
    """The CCD: the quadratic model's statistics and equations, ANOVA, coefficients, outlier groups."""
    m = r.fit()
    facts = {
        "factors (letters)": ", ".join(f"{L} = {f}" for L, f in r.letters.items()),
        "design": f"{r.n_design_runs} runs, α = {r.alpha_value:.4g} ({r.alpha}), {r.centre} centre",
        "R²": m.r2,
        "adjusted R²": m.adj_r2,
        "predicted R²": m.pred_r2,
        "adequate precision": m.adeq_precision,
        "CV %": m.cv_pct,
        "std dev (°)": m.std_dev,
        "model p": m.model_p,
        "lack-of-fit p": m.lack_of_fit_p,
        "fit": r.weights,
        "outlier rule": r.outlier_rule,
        "outlier iteration": r.outlier_stop,
    }
    equations += [("coded", m.coded_equation), ("actual", m.actual_equation)]
    notes += r.bounds_warnings
    notes.append(r.outlier_note)
    for d in r.dropped_failed_runs:
        notes.append(f"dropped failed row {d['row']} ({d['point_type']}, {d['status']}: {d['reason']})")
    tables.append(("ANOVA (type III partial sums of squares)", _csv(folder, "anova.csv", index=True)))
    tables.append(("Coefficients", _csv(folder, "coefficients.csv")))
    tables.append(("Outlier groups (rows are 1-based design rows)", _outlier_groups(r)))
    tables.append(("Response per group (θg = mean angle of the row in group g)", _csv(folder, "groups.csv")))
    tables.append(
        (
            "Every pile (design and re-runs)",
            _csv(folder, "runs.csv", ["row", "point_type", "replicate", "round"] + _RUN_COLS),
        )
    )
    return facts


def _verification_facts(v) -> dict:
    """The optimum's verification piles as facts (none when no pile was run)."""
    if not v.piles:
        return {}
    return {
        "verification piles (ok)": f"{v.n_ok} of {v.piles}",
        "simulated mean (°)": v.mean_deg,
        "left / right (°)": " / ".join(cell(x, TABLE_DIGITS) for x in (v.left_mean_deg, v.right_mean_deg)),
        "left − right (°)": v.left_minus_right_deg,
        "SEM (°)": v.sem_deg,
        "error to target (°)": v.error_deg,
        "error 95 % CI (°)": " … ".join(f"{x:.2f}" for x in v.error_ci95_deg) if v.error_ci95_deg else None,
        "relative error %": v.relative_error_pct,
    }


def _optimize_part(r: OptimumResult, folder: Path, tables: list, notes: list, equations: list) -> dict:
    """The optimum: prediction, verification piles, the calibrated (or nearest) set, the level set."""
    reached = r.target_reached
    facts = {
        "target (°)": r.target_deg,
        "target reached inside the box": "yes"
        if reached
        else "NO: the nearest setting is shown and was not written",
        "method": r.method,
        "predicted (°)": r.predicted_deg,
        "95 % prediction interval (°)": " – ".join(f"{x:.2f}" for x in r.prediction_interval_deg),
        **_verification_facts(r.verified()),
    }
    if reached:
        notes.append(r.non_uniqueness_note)
    tables.append(
        (
            "Calibrated parameter set" if reached else "Nearest setting to the target (not calibrated)",
            table_html(
                pd.DataFrame(
                    [
                        {
                            "key": k,
                            "parameter": PARAMETERS[k.removesuffix("_J_m3")][0],
                            "value": val,
                            "from": "optimum"
                            if k.removesuffix("_J_m3") in r.factors
                            else "middle level / study value",
                        }
                        for k, val in r.calibrated.items()
                    ]
                )
            ),
        )
    )
    tables.append(
        (
            "Solutions (closest to centre = the paper's; desirability)"
            if reached
            else "Solution: the box point whose ŷ is nearest the target (not reached)",
            _csv(folder, "solutions.csv"),
        )
    )
    tables.append(
        (
            "Level set ŷ = target and prediction-interval band: extent per parameter",
            _csv(folder, "level_set_extents.csv", index=True),
        )
    )
    tables.append(
        (
            "Verification piles",
            _csv(folder, "verification.csv", ["pile", "left_minus_right_deg"] + _RUN_COLS),
        )
    )
    return facts


_PARTS = {
    "seek": _seek_part,
    "scan": _scan_part,
    "pb": _pb_part,
    "ascent": _ascent_part,
    "ccd": _ccd_part,
    "optimize": _optimize_part,
}


def _route_section(study: Study, stage: str) -> dict | None:
    """A route stage's section (facts, accounting, tables, plots, notes), None when it has not run."""
    folder = results_dir(study, stage)
    r = load_stage(study, stage)
    if r is None:
        return None
    tables, notes, equations = [], list(r.warnings or []), []
    acct = {
        "piles": r.piles,
        "new DEM runs": r.dem_runs,
        "cached runs": r.cached_runs,
        "wall time (s)": r.wall_s,
    }
    facts = _PARTS[stage](r, folder, tables, notes, equations)
    images = [i for i in (_img(folder, n) for n in r.plots) if i]
    return {
        "id": stage,
        "title": TITLES[stage],
        "facts": _kv(facts),
        "accounting": _kv(acct),
        "tables": [(t, h) for t, h in tables if h],
        "images": images,
        "notes": notes,
        "equations": equations,
    }


# ---- the loop: measurement sets, their steps and their piles -----------------------------------------


def _load_study(path: Path):
    try:
        return load(path)
    except Exception:  # an extended study this code cannot read: its piles are not available
        return None


def _covariates(csv_rows: list[dict]) -> dict[int, dict]:
    """line number -> covariate columns of the measurement CSV (anything not a known column)."""
    out = {}
    for i, r in enumerate(csv_rows, start=2):
        cv = {}
        for k, v in r.items():
            if k in RESERVED or k.startswith("sd_") or v == "":
                continue
            try:
                cv[k] = float(v)
            except ValueError:
                cv[k] = v
        out[i] = cv
    return out


def _cond_key(row) -> tuple:
    """The measured conditions of a compare row (CompareRow), as a sortable key."""
    return tuple(sorted((k, repr(v)) for k, v in P.given(_conditions(row)).items()))


def _conditions(row) -> dict:
    return {k: row.condition(k) for k in L.CONDITION_KEYS}


def _pile_cell(index, st, cond, values, effects, label) -> dict:
    if st is None:
        return {"label": label, "uri": None, "note": "study not readable: not available"}
    run = P.find_pile(index, st, cond, values, effects)
    if run is None:
        return {"label": label, "uri": None, "note": "no recorded run of this model at this condition"}
    f = P.run_facts(run)
    note = (
        f"{f.get('status')}; this pile: sector angle {cell(L.num(f.get('sector_mean_deg')))}°, height "
        f"{cell(L.num(f.get('height_mm')))} mm (simulated scale), run {run.name[:10]}"
    )
    return {
        "label": label,
        "uri": P.pile_overlay(run),
        "note": note,
        "run": str(run),
        "vtk": str(run / "final.vtk") if (run / "final.vtk").is_file() else None,
    }


def _piles(study: Study, set_name: str, steps: list, csv_path: Path | None, render_3d: bool) -> dict | None:
    """Per measured condition: photo with overlay | model pile before | after each extension; a 3D view."""
    base = next((s for s in steps if s.kind == "compare" and s.root == study.root), None)
    if base is None:
        return None
    comp = base.result
    rows = comp.row_records()
    exts = [s for s in steps if s.kind == "extend" and s.root == study.root]
    index = P.RunIndex([study.root / "runs", *[s.folder / "runs" for s in exts]])
    csv_rows = D.read_csv_rows(csv_path) if csv_path else []
    by_line = {i: r for i, r in enumerate(csv_rows, start=2)}
    ext_models = []
    for s in exts:
        est = _load_study(s.folder / "study.toml")
        ext_models.append(
            (
                s.result.effect or s.folder.name,
                est,
                est.values() if est else None,
                study_effects(est) if est else None,
            )
        )
    obs = L.observables_of(comp)
    groups: dict = {}
    for r in rows:
        groups.setdefault(_cond_key(r), []).append(r)
    cards = []
    worst, worst_z = None, -1.0
    for key, rs in groups.items():
        cond = _conditions(rs[0])
        label = ", ".join(f"{k} {v.strip(chr(39))}" for k, v in key) or "the study's conditions"
        photo = {"label": "measured photograph", "uri": None, "note": "no photograph in the measurements"}
        for r in rs:
            img = (by_line.get(r.line) or {}).get("image")  # the CSV row of this line
            if img and csv_path and (csv_path.parent / img).is_file():
                uri, m = P.photo_overlay(csv_path.parent / img, L.num(cond["platform_diameter_mm"]))
                photo = {
                    "label": f"measured: {r.experiment}",
                    "uri": uri,
                    "image": str(csv_path.parent / img),
                    "note": _photo_note(r, m),
                }
                break
        cells = [
            photo,
            _pile_cell(index, study, cond, comp.values, comp.effects, "model as compared"),
        ]
        for name, est, vals, eff in ext_models:
            cells.append(_pile_cell(index, est, cond, vals, eff, f"model with {name}"))
        zs = [abs(L.num(r.value(o, "z"))) for r in rs for o in obs]
        zmax = max([z for z in zs if math.isfinite(z)], default=math.nan)
        bad = math.isfinite(zmax) and zmax > L.BAND_Z
        cards.append(
            {
                "label": label,
                "cells": cells,
                "bad": bad,
                "note": f"largest |z| {cell(zmax)}" + (" (outside the band)" if bad else ""),
            }
        )
        if math.isfinite(zmax) and zmax > worst_z:
            worst, worst_z = cards[-1], zmax
    views = []
    if worst is not None and render_3d:
        for c in worst["cells"][1:]:
            if c.get("vtk"):
                uri, how = P.view_3d(Path(c["vtk"]))
                views.append(
                    {"label": f"{c['label']} at {worst['label']}", "uri": uri, "how": how, "vtk": c["vtk"]}
                )
    return {"cards": cards, "views": views}


def _base_compare(steps: list, root: Path) -> L.CompareResult | None:
    """The compare of the study at `root` against this set (the last one): the one source of the base
    model's RMSE and target on the page."""
    comps = [s for s in steps if s.kind == "compare" and s.root == root]
    return comps[-1].result if comps else None


def _photo_note(row, m: dict) -> str:
    """The photo's angle as compare used it (the row's, a CompareRow: one number on the page); the
    overlay's own reading (m, the image measurement) is named only when it differs by more than 0.5°."""
    used = L.num(row.value("angle_deg", "measured"))
    again = L.num(m.get("mean_deg"))
    if not math.isfinite(used):
        return m.get("error") or f"image method {cell(again)}° (no angle in the measurement set)"
    note = f"angle {cell(used)}° (the measurement set's, as compared)"
    if math.isfinite(again) and abs(again - used) > 0.5:
        note += f"; the image method now reads {cell(again)}° on this photo"
    elif m.get("error"):
        note += f"; overlay: {m['error']}"
    return note


def _loop_groups(study: Study, render_3d: bool) -> list[dict]:
    steps = D.discover(study.root)
    paths = D.measurement_paths(study.root, steps)
    # a plan over a conditions file that is no measurement set belongs to the set worked on just before it
    measured = {s.set for s in steps if s.kind != "plan"}
    group_of, last = {}, None
    for s in steps:
        group_of[id(s)] = s.set if s.set in measured or last is None else last
        last = group_of[id(s)]
    order = list(dict.fromkeys(group_of[id(s)] for s in steps))
    groups = []
    for k, name in enumerate(order):
        mine = [s for s in steps if group_of[id(s)] == name]
        csv_path = paths.get(name)
        cov = _covariates(D.read_csv_rows(csv_path)) if csv_path else {}
        after = [
            (
                s.result.effect or s.folder.name,
                s.result.rows_after_records(),
            )
            for s in mine
            if s.kind == "extend" and s.root == study.root
        ]
        sections = []
        for i, s in enumerate(mine):
            try:
                if s.kind == "compare":
                    sec = L.compare_section(s, cov, after if s.root == study.root else [])
                elif s.kind == "extend":
                    sec = L.extend_section(s, _base_compare(mine, s.root))
                else:
                    sec = L.SECTIONS[s.kind](s)
            except Exception as err:  # a file of a shape this code does not know: say so, keep the page
                sec = {
                    "kind": s.kind,
                    "title": f"{s.kind}: {name}",
                    "facts": "",
                    "tables": [],
                    "images": [],
                    "notes": [f"{s.folder}: not readable by this report ({type(err).__name__}: {err})"],
                }
            sec["id"] = f"m{k}-{i}-{s.kind}"
            sec["when"] = (
                time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(s.when))
                if s.when is not None
                else "(the file records no time)"
            )
            sec["folder"] = str(s.folder)
            sections.append(sec)
        groups.append(
            {
                "id": f"m{k}",
                "name": name,
                "csv": str(csv_path) if csv_path else "not found",
                "sections": sections,
                "timed": all(s.when is not None for s in steps),  # the order the loop's files record
                "piles": _piles(study, name, mine, csv_path, render_3d),
                "steps": mine,
            }
        )
    return groups


def _readable(study: Study, stage: str) -> StageResult | None:
    """A finished stage's result, or None when it has not run or its stage.json cannot be read (its section
    says so)."""
    try:
        return load_stage(study, stage)
    except (UserError, TypeError, ValueError):
        return None


def _ran(study: Study, stage: str) -> bool:
    """Whether the stage left a stage.json object (readable or not: an unreadable one is reported)."""
    try:
        return load_stage(study, stage) is not None
    except (UserError, TypeError, ValueError):
        return True


def _route_lines(study: Study, route_sections: list) -> list[str]:
    """The summary's lines on the routes: the recommended route's title and verification, the optimum of the
    classic route (what it calibrated, or the nearest setting when the target was not reached)."""
    lines = []
    sk = _readable(study, "seek")
    if sk:  # the recommended route's result first: its title and the verification line
        lines += [ln.strip() for ln in sk.summary().as_text().splitlines()[:3]]
    opt = _readable(study, "optimize")
    if opt:
        cal = ", ".join(f"{k} = {cell(L.num(v))}" for k, v in (opt.calibrated or {}).items())
        v = opt.verified()
        head = (
            f"Classic route: calibrated to the target angle of repose {study.target.get('angle_deg')}° "
            if opt.target_reached
            else f"Classic route: the target angle of repose {study.target.get('angle_deg')}° was NOT "
            "reached inside the box (nothing written); nearest setting "
        )
        lines.append(
            f"{head}(SD {study.target.get('sd_deg')}°); {cal}; "
            f"verification mean {cell(L.num(v.mean_deg))}° over {'–' if v.n_ok is None else v.n_ok} piles."
        )
    elif _ran(study, "optimize"):
        lines.append("Classic route: the optimum's stage.json is not readable by this report.")
    elif paper := [s for s in route_sections if s["id"] != "seek"]:
        lines.append("Classic route: " + ", ".join(s["title"] for s in paper) + " (no optimum yet).")
    return lines


def _summary(study: Study, route_sections: list, groups: list) -> dict:
    """What was calibrated against what, RMSE before/after, the effect added, what is still unexplained."""
    lines = _route_lines(study, route_sections)
    m = re.search(r"#\s*written by (snowcal [^\n]*)", study.source or "")
    if study.calibrated:
        lines.append(
            f"Study [calibrated]: {', '.join(f'{k} = {cell(v)}' for k, v in study.calibrated.items())}"
            + (f" ({m.group(1)})" if m else "")
        )
    sets = []
    for g in groups:
        st = g["steps"]
        comp = next((s for s in st if s.kind == "compare" and s.root == study.root), None)
        diag = [s for s in st if s.kind == "diagnose"]
        exts = [s for s in st if s.kind == "extend"]
        item = {"name": g["name"], "id": g["id"], "facts": []}
        if comp:
            c = comp.result
            item["facts"].append(
                f"{len(c.rows or [])} measured rows; RMSE as calibrated: "
                + (", ".join(f"{o} {cell(L.num(v.rmse))}" for o, v in c.summaries().items()) or L.NA)
            )
        for s in (s for s in st if s.kind == D.FIT and s.root == study.root):
            item["facts"].append("calibrate --measurements: " + L.fit_fact(s.result))
        if diag:
            eff = diag[0].result.candidates()
            if eff:
                b = eff[0]
                item["facts"].append(
                    f"diagnosis: best candidate {b.name} (Holm p {cell(L.num(b.p_holm))}, "
                    f"ΔBIC {cell(L.num(b.delta_bic))}; "
                    f"{'significant' if b.significant else 'not significant'})"
                )
        for s in exts:
            d = s.result
            rows, pct, _ = L.fit_rows(d)
            fits = "; ".join(
                f"{r['parameter']} = {cell(r['value'])} ± {cell(r['sd'])} "
                f"({pct} {cell(r['low'])} … {cell(r['high'])})"
                for r in rows
            )
            rm = (
                ", ".join(
                    f"{r['observable']} {cell(L.num(r['RMSE before']))} → {cell(L.num(r['RMSE after']))}"
                    for r in L.rmse_rows(d, _base_compare(st, s.root))
                )
                or L.NA
            )
            item["facts"].append(
                f"added {d.value('effect', s.folder.name)} on {s.root.name}: {fits or L.NA}; RMSE {rm}; "
                f"calibration {L.convergence(d)}"
            )
        left = L.diagnosis_verdict(diag[-1].result) if diag else []
        if exts:
            d = exts[-1].result
            left.append(L.extension_verdict(d, str(d.value("effect", exts[-1].folder.name))) or "")
        elif comp:
            bad = L.out_of_band(comp.result.row_records(), L.observables_of(comp.result))
            left.append(
                "as compared, outside |z| ≤ 2: " + ", ".join(bad)
                if bad
                else "as compared, every row within |z| ≤ 2"
            )
        item["unexplained"] = [x for x in left if x] or [L.NA]
        sets.append(item)
    return {"lines": lines, "sets": sets}


def build_context(study: Study, render_3d: bool = True) -> dict:
    sections = [s for s in (_section(study, st) for st in TITLES) if s]
    params = pd.DataFrame(
        [
            {
                "key": k,
                "parameter": p.name,
                "unit": p.unit,
                "value": p.value,
                "low": p.low,
                "high": p.high,
                "calibrated": study.calibrated.get(k),
            }
            for k, p in study.parameters.items()
        ]
    )
    groups = _loop_groups(study, render_3d)
    return {
        "study": study.name,
        "root": str(study.root),
        "target": study.target,
        "sections": sections,
        "parameters": table_html(params),
        "generated": time.strftime("%Y-%m-%d %H:%M"),
        "route": load_route(study),
        "groups": groups,
        "summary": _summary(study, sections, groups),
        "band_z": L.BAND_Z,
    }


def render_report(study: Study, render_3d: bool = True) -> str:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(data_dir("templates"))),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
        undefined=jinja2.StrictUndefined,
    )
    return env.get_template("report.html.j2").render(**build_context(study, render_3d))


def write_report(study: Study, out=None, render_3d: bool = True) -> Path:
    """Write the report (default `<study>/results/report.html`); returns its path."""
    has_route = any(_ran(study, st) for st in TITLES)
    if not has_route and not D.discover(study.root):
        raise UserError(
            f"report: nothing to report under {results_dir(study)}; run `snowcal calibrate` "
            "(or `snowcal run-pb`, `snowcal compare`) first"
        )
    path = Path(out) if out else results_dir(study) / "report.html"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_report(study, render_3d))
    return path
