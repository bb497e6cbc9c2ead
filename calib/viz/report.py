"""One self-contained HTML report of the calibration route: every table and plot of the stages that exist.

Images are embedded as base64, so the page opens anywhere without snowcal or the results folder.
"""

from __future__ import annotations

import base64
import html
import json
import math
import time
from pathlib import Path

import jinja2
import pandas as pd

from calib.resources import data_dir
from calib.route import results_dir
from calib.model.study import PARAM_KEYS, PARAMETERS, Study

TITLES = {"scan": "1. Cohesion scan (X0)", "pb": "2. Screening (Plackett–Burman)", "ascent": "3. Steepest ascent",
          "ccd": "4. Central composite design, quadratic model and outlier iteration",
          "optimize": "5. Optimum, level set and verification"}

_RUN_COLS = ["status", "reason", "angle_deg", "left_deg", "right_deg", "cached"] + \
    [f"{k}{PARAMETERS[k][1]}" for k in PARAM_KEYS]


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else ""
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        a = abs(v)
        if a != 0 and (a >= 1e5 or a < 1e-3):
            return f"{v:.4g}"
        return f"{v:.4g}" if a >= 100 else f"{v:.4f}".rstrip("0").rstrip(".") if a < 1 else f"{v:.3f}"
    return html.escape(str(v))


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
        rows.append(f"<tr{cls}>" + "".join(f"<td>{_fmt(v.item() if hasattr(v, 'item') else v)}</td>"
                                            for v in r.values) + "</tr>")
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
    p = folder / name
    if not p.is_file():
        return None
    return {"name": name, "data": base64.b64encode(p.read_bytes()).decode("ascii")}


def _kv(d: dict) -> str:
    rows = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{_fmt(v) if not isinstance(v, (list, dict)) else html.escape(json.dumps(v))}</td></tr>"
                   for k, v in d.items())
    return f"<table class='kv'>{rows}</table>"


def _section(study: Study, stage: str) -> dict | None:
    folder = results_dir(study, stage)
    p = folder / "stage.json"
    if not p.is_file():
        return None
    s = json.loads(p.read_text())
    tables, notes, equations = [], list(s.get("warnings", []) or []), []
    acct = {"piles": s.get("piles"), "new DEM runs": s.get("dem_runs"), "cached runs": s.get("cached_runs"),
            "wall time (s)": s.get("wall_s")}
    if stage == "scan":
        facts = {"scan range X0 (J/m3)": f"{s['low_J_m3']:.4g} – {s['high_J_m3']:.4g}", "points": s["points"],
                 "suggested X0 low (J/m3)": s["suggested_low_J_m3"], "suggested X0 high (J/m3)": s["suggested_high_J_m3"],
                 "failure below the range": s["cliffs"]["low_side"], "failure above the range": s["cliffs"]["high_side"]}
        tables.append(("Scan points", _csv(folder, "points.csv")))
        tables.append(("Every pile", _csv(folder, "runs.csv", ["point", "replicate", "X0_J_m3_scan"] + _RUN_COLS[:6])))
    elif stage == "pb":
        facts = {"design": s["design"], "design runs × replicates": f"{s['n_design_runs']} × {s['replicates']}",
                 "error estimate": f"{s['error_source']} ({s['error_df']} df)", "significance level": s["alpha"],
                 "significant factors": ", ".join(s["significant"]) or "none",
                 "mean angle (°)": s["mean_angle_deg"], "target (°)": s["target_deg"]}
        if s.get("resolution_note"):
            notes.append(s["resolution_note"])
        notes += s.get("notes", [])
        tables.append(("Effects (contribution % = SS / total SS; t and p from the error estimate above)",
                       _csv(folder, "effects.csv", index=True)))
        tables.append(("Design and piles", _csv(folder, "runs.csv", ["run", "replicate"] + _RUN_COLS)))
        tables.append(("Ranges (−1 / +1)", table_html(pd.DataFrame(
            [{"factor": k, "parameter": PARAMETERS[k][0], "low": v[0], "high": v[1]} for k, v in s["ranges"].items()]))))
    elif stage == "ascent":
        facts = {"factors": ", ".join(s["factors"]), "start angle (PB mean, °)": s["current_angle_deg"],
                 "target (°)": s["target_deg"], "best step": s["best_step"], "best angle (°)": s["best_angle_deg"],
                 "direction (+1 up, −1 down)": ", ".join(f"{f} {d:+d}" for f, d in s["direction"].items())}
        tables.append(("Path", _csv(folder, "path.csv")))
        tables.append(("CCD ranges chosen (neighbours of the best step)", table_html(pd.DataFrame(
            [{"factor": f, "low": lo, "high": hi, "centre": s["ccd"]["centre"][f]} for f, (lo, hi) in s["ccd"]["ranges"].items()]))))
        if s["ccd"]["fixed"]:
            tables.append(("Held at the middle level", table_html(pd.DataFrame(
                [{"factor": f, "value": v} for f, v in s["ccd"]["fixed"].items()]))))
    elif stage == "ccd":
        m = s["model"]
        facts = {"factors (letters)": ", ".join(f"{L} = {f}" for L, f in s["letters"].items()),
                 "design": f"{s['n_design_runs']} runs, α = {s['alpha_value']:.4g} ({s['alpha']}), {s['centre']} centre",
                 "R²": m["r2"], "adjusted R²": m["adj_r2"], "predicted R²": m["pred_r2"],
                 "adequate precision": m["adeq_precision"], "CV %": m["cv_pct"], "std dev (°)": m["std_dev"],
                 "model p": m["model_p"], "lack-of-fit p": m["lack_of_fit_p"], "fit": s["weights"],
                 "outlier rule": s["outlier_rule"], "outlier iteration": s["outlier_stop"]}
        equations = [("coded", m["coded_equation"]), ("actual", m.get("actual_equation", ""))]
        notes += s.get("bounds_warnings", [])
        notes.append(s["outlier_note"])
        for d in s.get("dropped_failed_runs", []):
            notes.append(f"dropped failed row {d['row']} ({d['point_type']}, {d['status']}: {d['reason']})")
        tables.append(("ANOVA (type III partial sums of squares)", _csv(folder, "anova.csv", index=True)))
        tables.append(("Coefficients", _csv(folder, "coefficients.csv")))
        tables.append(("Outlier groups (rows are 1-based design rows)", table_html(pd.DataFrame([
            {"group": g["group"], "piles": g["n_piles"], "R²": g["stats"]["r2"],
             f"flagged ({s['outlier_rule']})": ", ".join(map(str, g["flagged_rows"])) or "none",
             "paper rule Δq": g["paper_threshold_deg"],
             "paper rule rows": ", ".join(map(str, g["paper_rule_rows"])) or "none",
             "Bonferroni bound": g["studentized_bound"], "max |t|": g["max_abs_studentized_t"],
             "studentised rows": ", ".join(map(str, g["studentized_rows"])) or "none",
             "equation": g["equation"]} for g in s["groups"]]))))
        tables.append(("Response per group (θg = mean angle of the row in group g)", _csv(folder, "groups.csv")))
        tables.append(("Every pile (design and re-runs)", _csv(folder, "runs.csv",
                                                            ["row", "point_type", "replicate", "round"] + _RUN_COLS)))
    else:  # optimize
        v = s["verification"]
        facts = {"target (°)": s["target_deg"], "method": s["method"], "predicted (°)": s["predicted_deg"],
                 "95 % prediction interval (°)": " – ".join(f"{x:.2f}" for x in s["prediction_interval_deg"])}
        if v.get("piles"):
            facts.update({"verification piles (ok)": f"{v['n_ok']} of {v['piles']}", "simulated mean (°)": v["mean_deg"],
                          "left / right (°)": f"{_fmt(v['left_mean_deg'])} / {_fmt(v['right_mean_deg'])}",
                          "left − right (°)": v["left_minus_right_deg"], "SEM (°)": v["sem_deg"],
                          "error to target (°)": v["error_deg"],
                          "error 95 % CI (°)": " … ".join(f"{x:.2f}" for x in v["error_ci95_deg"]) if v.get("error_ci95_deg") else None,
                          "relative error %": v["relative_error_pct"]})
        notes.append(s["non_uniqueness_note"])
        tables.append(("Calibrated parameter set", table_html(pd.DataFrame(
            [{"key": k, "parameter": PARAMETERS[k.removesuffix('_J_m3')][0], "value": val,
              "from": "optimum" if k.removesuffix("_J_m3") in s["factors"] else "middle level / study value"}
             for k, val in s["calibrated"].items()]))))
        tables.append(("Solutions (closest to centre = the paper's; desirability)", _csv(folder, "solutions.csv")))
        tables.append(("Level set ŷ = target and prediction-interval band: extent per parameter",
                       _csv(folder, "level_set_extents.csv", index=True)))
        tables.append(("Verification piles", _csv(folder, "verification.csv",
                                                  ["pile", "left_minus_right_deg"] + _RUN_COLS)))
    images = [i for i in (_img(folder, n) for n in s.get("plots", [])) if i]
    return {"id": stage, "title": TITLES[stage], "facts": _kv(facts), "accounting": _kv(acct),
            "tables": [(t, h) for t, h in tables if h], "images": images, "notes": notes, "equations": equations}


def build_context(study: Study) -> dict:
    sections = [s for s in (_section(study, st) for st in TITLES) if s]
    params = pd.DataFrame([{"key": k, "parameter": p.name, "unit": p.unit, "value": p.value, "low": p.low,
                            "high": p.high, "calibrated": study.calibrated.get(k)} for k, p in study.parameters.items()])
    cal = results_dir(study) / "calibrate.json"
    return {"study": study.name, "root": str(study.root), "target": study.target, "sections": sections,
            "parameters": table_html(params), "generated": time.strftime("%Y-%m-%d %H:%M"),
            "route": json.loads(cal.read_text()) if cal.is_file() else None}


def render_report(study: Study) -> str:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(data_dir("templates"))),
                             autoescape=jinja2.select_autoescape(["html", "j2"]), undefined=jinja2.StrictUndefined)
    return env.get_template("report.html.j2").render(**build_context(study))


def write_report(study: Study, out=None) -> Path:
    """Write the report (default `<study>/results/report.html`); returns its path."""
    from calib.errors import UserError

    ctx_sections = [st for st in TITLES if (results_dir(study, st) / "stage.json").is_file()]
    if not ctx_sections:
        raise UserError(f"report: no finished stage under {results_dir(study)}; run `snowcal calibrate` "
                        "(or `snowcal run-pb`) first")
    path = Path(out) if out else results_dir(study) / "report.html"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_report(study))
    return path
