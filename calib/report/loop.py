"""The loop's sections of the report: calibrate --measurements, compare, diagnose, plan and extend per set.

Each reads its result object (`calib.report.loopdata`) and the read-only views of the records nested in
it (calib.validate.results: CompareRow, Candidate, Round, FitEntry, ...), never the file's keys; a missing
key shows as "not available", an unknown scalar key of a newer file is listed under "more", nothing raises.
"Outside the band" means |z| > 2, z = (measured - predicted) / sigma, sigma^2 = sd^2 + sem^2.
"""

from __future__ import annotations

import html
import math

import numpy as np

from calib.fmt import cell
from calib.report.loopdata import Step, embed_png
from calib.result import ACCOUNTING
from calib.validate.fit_result import FitResult
from calib.validate.results import (
    CompareResult,
    CompareRow,
    DiagnosisResult,
    ExtendResult,
    LoopResult,
    ObservableSummary,
    PlanResult,
    Round,
    records,
)
from calib.viz.plots_loop import (  # noqa: F401  (the report reads these here too)
    BAND_Z,
    fig_uri,
    num,
    obs_keys,
    plot_per_condition,
    plot_ranking,
    plot_residuals,
    plot_rmse_fall,
    row_arrays,
)

NA = "not available"
CONDITION_KEYS = (
    "platform_diameter_mm",
    "drop_height_mm",
    "particle_diameter_mm",
    "temperature_c",
    "substrate",
)


def table(rows: list[dict], cols: list[str] | None = None, heads: dict | None = None, classes=None) -> str:
    """Table rows (plain dicts the report built, or a record's `as_row()`) as an HTML table (missing
    cells –); classes: one CSS class (or '') per row."""
    if not rows:
        return f"<p class='na'>{NA}</p>"
    cols = cols or list(dict.fromkeys(k for r in rows for k in r))
    heads = heads or {}
    th = "".join(f"<th>{html.escape(heads.get(c, c))}</th>" for c in cols)
    body = []
    for i, r in enumerate(rows):
        cls = classes[i] if classes else ""
        cells = []
        for c in cols:
            v = r.get(c)
            text = cell(v) if not isinstance(v, (list, dict)) else html.escape(str(v))
            cells.append(
                f"<td class='txt'>{text}</td>" if isinstance(v, str) and len(v) > 30 else f"<td>{text}</td>"
            )
        body.append(f"<tr{f' class={cls!r}' if cls else ''}>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{th}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def kv(d: dict) -> str:
    rows = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{v if isinstance(v, Raw) else cell(v)}</td></tr>"
        for k, v in d.items()
    )
    return f"<table class='kv'>{rows}</table>"


class Raw(str):
    """Already-escaped HTML for kv()."""


_BASE_KEYS = {"stage", "plots", "warnings", *(k for k in ACCOUNTING if k != "wall_s")}


def more(res: LoopResult, known: set) -> dict:
    """Scalar keys of the result's file that this report does not show elsewhere (a newer file's unknown
    keys among them: shown, never interpreted); the fields every result has are left out."""
    return {
        k: v
        for k, v in res.to_json().items()
        if k not in known
        and k not in _BASE_KEYS
        and res.recorded(k)
        and not k.startswith("_")
        and (isinstance(v, (int, float, str, bool)) or v is None)
    }


def as_result(x, cls):
    """A loop result from a result object or a file's dict (read by `from_json`)."""
    return x if isinstance(x, cls) else cls.from_json(dict(x or {}))


# ---- observables in compare rows ------------------------------------------------------------------


def observables_of(res) -> list[str]:
    """The observables of a compare (or of an extension's compares), in their order."""
    summ = res.by_observable if isinstance(res, CompareResult) else res.summary_before
    obs = getattr(res, "observables", None) or list((summ or {}).keys())
    return [o for o in obs if isinstance(o, str)]


def out_of_band(rows: list[CompareRow], observables: list[str]) -> list[str]:
    """'experiment: observable z' for every row and observable with |z| > BAND_Z."""
    out = []
    for col in observables:
        a = row_arrays(rows, col)
        for r, z in zip(rows, a["z"]):
            if np.isfinite(z) and abs(z) > BAND_Z:
                out.append(f"{r.experiment if r.has('experiment') else '?'}: {col} z = {z:+.1f}")
    return out


def varied_columns(rows: list[CompareRow], covariates: dict[int, dict]) -> dict[str, list]:
    """Every condition and covariate (the CSV's extra columns by line) that takes more than one value over
    the rows: name -> values."""
    cols = {}
    for c in CONDITION_KEYS:
        cols[c] = [r.condition(c) for r in rows]
    names = list(dict.fromkeys(k for cv in covariates.values() for k in cv))
    for c in names:
        cols[c] = [covariates.get(r.line, {}).get(c) for r in rows]
    out = {}
    for c, v in cols.items():
        vals = {repr(x) for x in v if x not in (None, "") and not (isinstance(x, float) and math.isnan(x))}
        if len(vals) > 1:
            out[c] = v
    return out


def _img(uri, caption):
    return {"uri": uri, "caption": caption} if uri else None


def _row_class(r: CompareRow, observables) -> str:
    """'failed' when some observable of the row is outside the band, else ''."""
    for o in observables:
        z = num(r.value(o, "z"))
        if math.isfinite(z) and abs(z) > BAND_Z:
            return "failed"
    return ""


def compare_section(step: Step, covariates: dict, after: list[tuple[str, list[CompareRow]]]) -> dict:
    d = as_result(step.result, CompareResult)
    rows = d.row_records()
    obs = observables_of(d)
    summ = d.summaries()
    facts = {
        "study": step.study_label,
        "rows": len(rows) or NA,
        "observables": ", ".join(obs) or NA,
        "model runs (new)": f"{d.value('n_runs', '–')} ({d.value('n_new_runs', '–')})",
        "values": ", ".join(f"{k}={cell(v)}" for k, v in (d.values or {}).items()) or NA,
        "effects in the model": ", ".join(f"{k} {v}" for k, v in (d.effects or {}).items()) or "none",
    }
    facts.update(
        more(
            d,
            {
                "rows",
                "summary",
                "experiments",
                "values",
                "effects",
                "n_runs",
                "created_utc",
                "n_new_runs",
                "observables",
                "measurements",
                "wall_s",
            },
        )
    )
    tables = [("Summary per observable", table([{"observable": o, **s.as_row()} for o, s in summ.items()]))]
    cols = ["line", "experiment"] + [
        c for c in CONDITION_KEYS if any(r.condition(c) not in (None, "") for r in rows)
    ]
    for o in obs:
        k = obs_keys(o)
        cols += [k["measured"], k["predicted"], k["sem"], k["z"]]
    tables.append(
        (
            f"Every row (red: |z| > {BAND_Z:g} in some observable)",
            table(
                [r.as_row() for r in rows],
                cols + ["model_status", "flags"],
                classes=[_row_class(r, obs) for r in rows],
            ),
        )
    )
    images = []
    if rows and obs:
        images.append(
            _img(
                plot_per_condition(rows, obs, after),
                "measured vs predicted per condition and observable (error bars: measured SD, model SEM)",
            )
        )
        images.append(
            _img(
                plot_residuals(rows, obs, varied_columns(rows, covariates), after),
                f"z against every varied condition and covariate; green band |z| ≤ {BAND_Z:g}",
            )
        )
    bad = out_of_band(rows, obs)
    notes = [f"outside the band: {', '.join(bad)}"] if bad else ["every row within |z| ≤ 2"] if rows else [NA]
    return {
        "kind": "compare",
        "title": f"Comparison: {step.set} on {step.study_label}",
        "facts": kv(facts),
        "tables": tables,
        "images": [i for i in images if i],
        "notes": notes,
    }


_EFFECT_COLS = [
    "name",
    "p_value",
    "p_holm",
    "lr",
    "delta_bic",
    "rmse_after",
    "loo_rmse_after",
    "cos_base_span",
    "strength_estimate",
    "significant",
    "p_given_best",
    "significant_given_best",
    "explanation",
]


def diagnose_section(step: Step) -> dict:
    d = as_result(step.result, DiagnosisResult)
    eff = d.candidates()
    base = d.base_model()
    facts = {
        "study": step.study_label,
        "rows": d.value("n_rows", NA),
        "free parameters": ", ".join(d.free_parameters or []) or NA,
        "replicates": d.value("replicates", NA),
        "base χ²": base.chi2 if base.has("chi2") else NA,
        "base RMSE": ", ".join(f"{k} {cell(v)}" for k, v in (base.rmse_now_by_observable or {}).items())
        or NA,
        "probe runs (new)": f"{d.value('n_runs', '–')} ({d.value('n_new_runs', '–')})",
    }
    facts.update(
        more(
            d,
            {
                "study",
                "measurements",
                "n_rows",
                "observables",
                "free_parameters",
                "replicates",
                "base",
                "dem_sd",
                "parameter_signatures",
                "effects",
                "skipped",
                "residual_patterns",
                "unexplained",
                "n_runs",
                "created_utc",
                "n_new_runs",
                "wall_s",
                "rows",
                "residual_z",
            },
        )
    )
    tables = [
        (
            "Ranking (best first; Holm-corrected p for nested candidates, ΔBIC = BIC_with − BIC_base)",
            table(
                [{"rank": i + 1, **e.as_row()} for i, e in enumerate(eff)],
                ["rank"] + _EFFECT_COLS,
                classes=["hit" if e.significant else "" for e in eff],
            ),
        )
    ]
    pats = [p for p in d.residual_patterns or [] if isinstance(p, dict)]
    if pats:
        tables.append(
            (
                "Residual patterns of the base model (GLS F tests; p_adjusted: Westfall-Young, family-wise)",
                table(pats),
            )
        )
    if d.skipped:
        tables.append(("Not evaluated", table([s for s in d.skipped if isinstance(s, dict)])))
    notes = diagnosis_verdict(d)
    images = [_img(plot_ranking(eff), "diagnosis ranking")]
    return {
        "kind": "diagnose",
        "title": f"Diagnosis: {step.set} on {step.study_label}",
        "facts": kv(facts),
        "tables": tables,
        "images": [i for i in images if i],
        "notes": notes,
    }


def diagnosis_verdict(d) -> list[str]:
    """What the diagnosis leaves unexplained, in the words the summary repeats (one source, one text)."""
    d = as_result(d, DiagnosisResult)
    items = unexplained_items(d)
    if items:
        return [f"diagnosis: still unexplained: {u}" for u in items]
    if not d.recorded("unexplained"):
        return [f"diagnosis: unexplained: {NA}"]
    best = d.best
    return [
        "diagnosis of the base model: nothing left unexplained by the catalogue"
        + (f" once {best} is added (its likelihood-ratio tests)" if best else "")
    ]


def extension_verdict(d, effect: str) -> str | None:
    """Rows outside the |z| band after an extension, with how many chance alone would put there."""
    d = as_result(d, ExtendResult)
    rows = d.rows_after_records()
    if not rows:
        return None
    obs = observables_of(d)
    bad = out_of_band(rows, obs)
    n = sum(int(np.isfinite(row_arrays(rows, o)["z"]).sum()) for o in obs)
    if not bad:
        return f"after +{effect}: every row within |z| ≤ {BAND_Z:g}"
    chance = n * math.erfc(BAND_Z / math.sqrt(2))
    return (
        f"after +{effect}: {len(bad)} of {n} row-observables outside |z| ≤ {BAND_Z:g} ({', '.join(bad)}; "
        f"chance alone puts {chance:.1f} there)"
    )


def unexplained_items(d) -> list[str]:
    """The diagnosis's unexplained findings: the `unexplained` list and any newer `unexplained*` part."""
    d = as_result(d, DiagnosisResult)
    out = []
    for k, v in d.to_json().items():
        if not k.startswith("unexplained") or not d.recorded(k):
            continue
        if isinstance(v, list):
            out += [
                x
                if isinstance(x, str)
                else ", ".join(f"{a}: {cell(b)}" for a, b in x.items())
                if isinstance(x, dict)
                else str(x)
                for x in v
            ]
        elif isinstance(v, dict):
            out.append(
                f"{k}: "
                + ", ".join(
                    f"{a} {cell(b) if not isinstance(b, (list, dict)) else '…'}" for a, b in v.items()
                )
            )
        elif isinstance(v, str) and v:
            out.append(v)
    return out


def plan_section(step: Step) -> dict:
    d = as_result(step.result, PlanResult)
    cands = [c for c in d.candidates or [] if isinstance(c, dict)]
    facts = {
        "study": step.study_label,
        "observables": ", ".join(d.observables or []) or NA,
        "probe runs": d.value("n_runs", NA),
    }
    tables = [
        (
            "What a refit of the base parameters cannot absorb, per candidate",
            table(
                cands,
                ["name", "cos_base_span", "best_experiment", "best_observable", "best_change_sd", "note"],
                {"best_change_sd": "largest change beyond a refit (SD)"},
            ),
        ),
        ("Cosines between candidates", table([p for p in d.pairs or [] if isinstance(p, dict)])),
    ]
    return {
        "kind": "plan",
        "title": f"Plan: {step.set} on {step.study_label}",
        "facts": kv(facts),
        "tables": tables,
        "images": [],
        "notes": [],
    }


def fit_rows(d) -> tuple[list[dict], str, str]:
    """Fitted values with SD and interval; the interval's level ("90 %") and how it was made.

    The interval extend recorded (t-based, at its `level`); for an older file without one, value ±
    1.96 SD at 95 % (Laplace approximation)."""
    d = as_result(d, ExtendResult)
    fits = d.fit_entries()
    recorded = bool(fits) and all(f.has_interval() for f in fits.values())
    level = num(d.level) if recorded else 0.95
    if not math.isfinite(level):
        level, recorded = 0.95, False
    out = []
    for n, f in fits.items():
        v, s = num(f.value), num(f.sd)
        lo, hi = (num(f.interval[0]), num(f.interval[1])) if recorded else (v - 1.96 * s, v + 1.96 * s)
        out.append(
            {
                "parameter": n,
                "value": v,
                "sd": s,
                "low": lo,
                "high": hi,
                "at bound": f.at_bound,
                "at physical limit": f.at_limit,
            }
        )
    how = "t-based, from the trust region's last surrogate" if recorded else "value ± 1.96 SD"
    return out, f"{100 * level:.0f} %", how


def convergence(d) -> str:
    """extend's verdict in words: "converged", "did not converge: <reasons>", or not available."""
    d = as_result(d, ExtendResult)
    ff = d.fit_file_record()
    c = d.converged
    if c is None:
        c = ff.converged
    if c is None:
        return f"{NA} (older extend.json)"
    reasons = [str(r) for r in d.reasons or ff.reasons or []]
    return "converged" if c else "did not converge" + (": " + "; ".join(reasons) if reasons else "")


def round_rows(d: ExtendResult) -> list[dict]:
    """extend's trust-region rounds: search box per parameter, points, new piles, what it did."""
    names = list((d.fit or {}).keys())
    out = []
    for r in d.round_records():
        lo, hi = r.box_low or [], r.box_high or []
        row = {"round": r.round, "points": r.points, "new piles": r.piles}
        for i, (a, b) in enumerate(zip(lo, hi)):
            row[f"box {names[i] if i < len(names) else i}"] = f"{cell(num(a))} … {cell(num(b))}"
        row["verification p"] = num(r.verification_p) if r.verification_p is not None else None
        row["action"] = r.action
        out.append(row)
    return out


def before_summary(d, base=None) -> tuple[dict[str, ObservableSummary], str]:
    """The base model's numbers per observable and their source: the standalone compare of the same study
    and set when there is one (so the page shows one RMSE and one target for it), else the extension's
    own compare before the fit."""
    d = as_result(d, ExtendResult)
    base = as_result(base, CompareResult) if base else None
    if base and isinstance(base.by_observable, dict) and base.by_observable:
        summ = base.summaries()
        k = {v.replicates for v in summ.values()} - {None}
        return summ, f"`compare` ({'K = ' + str(min(k)) if k else 'its'} piles per condition)"
    return d.summaries("before"), "the extension's own compare before the fit"


def rmse_rows(d, base=None) -> list[dict]:
    """RMSE, target and mean |z| per observable, before (see before_summary) and after the extension."""
    d = as_result(d, ExtendResult)
    b, _ = before_summary(d, base)
    a = d.summaries("after")
    return [
        {
            "observable": o,
            "n": a[o].n,
            "RMSE before": b[o].rmse,
            "RMSE after": a[o].rmse,
            "target (1.5 × floor)": b[o].target_rmse if b[o].has("target_rmse") else a[o].target_rmse,
            "mean |z| before": b[o].mean_abs_z,
            "mean |z| after": a[o].mean_abs_z,
        }
        for o in b
        if o in a
    ]


def extend_section(step: Step, base: CompareResult | None = None) -> dict:
    """An extension; `base` is the compare of the same study and set, the one source of "before"."""
    d = as_result(step.result, ExtendResult)
    before, source = before_summary(d, base)
    ob = d.value("observable", "")
    after_k = {v.replicates for v in d.summaries("after").values()} - {None}
    eff = d.effect or next(iter(d.fit_file_record().effects or {}), NA)
    written = d.value("written", True)  # an older extend.json always wrote it; a path of when it ran
    facts = {
        "effect added": eff,
        "calibration": convergence(d),
        "new study": str(step.folder / "study.toml")
        if written
        else "not written (the calibration did not converge)",
        f"RMSE {ob} (all rows)": Raw(
            f"{cell(num(before[ob].rmse if ob in before and before[ob].has('rmse') else d.rmse_before))} → "
            f"{cell(num(d.rmse_after))}"
        ),
        "leave-one-condition-out RMSE": Raw(
            f"{cell(num(d.loo_rmse_before))} → {cell(num(d.loo_rmse_after))}"
        ),
        "overdispersion": d.value("overdispersion", NA),
        "method": d.value("method", "trust"),
        "rounds": len(d.rounds) if d.recorded("rounds") and isinstance(d.rounds, list) else NA,
        "runs": d.value("n_runs", NA),
    }
    facts.update(
        more(
            d,
            {
                "study",
                "effect",
                "observable",
                "rmse_before",
                "rmse_after",
                "loo_rmse_before",
                "loo_rmse_after",
                "fit",
                "target_rmse",
                "overdispersion",
                "summary_before",
                "summary_after",
                "rows_before",
                "rows_after",
                "n_runs",
                "created_utc",
                "measurements",
                "converged",
                "reasons",
                "written",
                "level",
                "method",
            },
        )
    )
    rows, pct, how = fit_rows(d)
    tables = [
        (
            f"Fitted ({pct} interval, {how})",
            table(rows, heads={"low": f"{pct} low", "high": f"{pct} high"}),
        ),
        ("RMSE per observable", table(rmse_rows(d, base))),
    ]
    if round_rows(d):
        tables.append(("Trust-region rounds", table(round_rows(d))))
    verdict = extension_verdict(d, str(eff))
    notes = [verdict] if verdict else []
    notes.append(
        f"before: the base model as measured by {source}; after: the extension's compare at the fitted "
        f"values ({'K = ' + str(min(after_k)) if after_k else 'its'} piles per condition)"
    )
    notes += [str(n) for n in d.limit_notes or []]
    if not d.summary_before:
        notes.append(f"RMSE per observable: {NA} (older extend.json)")
    images = [
        _img(
            plot_rmse_fall(before, d.summaries("after"), str(eff)),
            "RMSE fall per observable",
        )
    ]
    return {
        "kind": "extend",
        "title": f"Extension: +{eff} against {step.set}",
        "facts": kv(facts),
        "tables": tables,
        "images": [i for i in images if i],
        "notes": notes,
    }


def fit_param_rows(d: FitResult) -> list[dict]:
    """One row per fitted parameter: value, SD and interval when identified; when not, no SD and its
    range along the level set (never a '±' for a parameter the measurements do not pin)."""
    ident = d.identified or [True] * len(d.names)
    out = []
    for i, (n, t) in enumerate(zip(d.names, d.theta)):
        sd = d.sd[i] if i < len(d.sd) else None
        iv = d.interval[i] if i < len(d.interval) else None
        row = {"parameter": n, "value": num(t)}
        if ident[i] and sd is not None and math.isfinite(num(sd)) and iv:
            row |= {"sd": num(sd), "low": num(iv[0]), "high": num(iv[1]), "identified": "yes"}
        else:
            lo, hi = d.level_set_range(n) or (None, None)
            row |= {"sd": None, "low": lo, "high": hi, "identified": "no: range along the level set"}
        row["at bound"] = bool(d.at_bound[i]) if i < len(d.at_bound) else False
        row["at physical limit"] = bool(d.at_limit[i]) if i < len(d.at_limit) else False
        out.append(row)
    return out


def fit_round_rows(d: FitResult) -> list[dict]:
    """The trust region's rounds: search box per parameter, points, new piles, what it did."""
    out = []
    for r in records(Round, d.rounds):
        row = {"round": r.round, "points": r.points, "new piles": r.piles}
        for n, a, b in zip(d.names, r.box_low or [], r.box_high or []):
            row[f"box {n}"] = f"{cell(num(a))} … {cell(num(b))}"
        row["action"] = r.action
        out.append(row)
    return out


def fit_fact(d: FitResult) -> str:
    """The fit in one line: each parameter (value ± SD, or 'not identified'), and the verdict."""
    d = as_result(d, FitResult)
    parts = [
        f"{r['parameter']} = {cell(r['value'])}"
        + (f" ± {cell(r['sd'])}" if r["sd"] is not None else " (not identified: a level set)")
        for r in fit_param_rows(d)
    ]
    return "; ".join(parts) + ("; converged" if d.converged else "; did not converge")


def fit_section(step: Step) -> dict:
    """`calibrate --measurements`: the fitted parameters (or the level set), the rounds, the verdict."""
    d = as_result(step.result, FitResult)
    pct = f"{100 * num(d.level):.0f} %"
    verdict = "converged" if d.converged else "did not converge: " + "; ".join(map(str, d.reasons or []))
    facts = {
        "study": step.study_label,
        "measurements": d.measurements or step.set,
        "verdict": verdict,
        "chi2 / dof": f"{cell(num(d.chi2))} / {d.dof}",
        "overdispersion": num(d.overdispersion),
        "piles (new)": f"{d.n_runs} ({d.n_new_runs})",
        "[calibrated] written": d.study_file_written or "no",
    }
    tables = [
        (f"Fitted parameters ({pct} interval)", table(fit_param_rows(d))),
        ("Trust-region rounds", table(fit_round_rows(d))),
    ]
    notes = [f"note: {n}" for n in d.limit_notes or []]
    images = [embed_png(p, p.stem.replace("_", " ")) for p in step.images]  # the plots the step wrote
    return {
        "kind": FitResult.STAGE,
        "title": f"Calibration to {step.set} on {step.study_label}",
        "facts": kv(facts),
        "tables": tables,
        "images": [i for i in images if i],
        "notes": notes,
    }


SECTIONS = {
    FitResult.STAGE: fit_section,
    "compare": compare_section,
    "diagnose": diagnose_section,
    "plan": plan_section,
    "extend": extend_section,
}
