"""Result objects of the measurement loop (compare, diagnose, plan, extend): what a step found.

Each is a `calib.result.Result`: `to_json()` is the step's file (compare.json, diagnosis.json, plan.json,
extend.json), `from_json()` reads any such file this package wrote (unknown keys kept in `extra`, missing
ones left at their defaults so an older file still reads), `summary()` is what the CLI prints. The records
nested in them (compare rows and summaries, candidates, rounds, fits) are read through read-only views
(`Record` and its kinds, built here once), each field at the default an older file implies, so the report
never reads a key. RMSE, bias and SD values are in the unit of their observable (the suffix of its name:
`angle_deg`, `height_mm`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, ClassVar

from calib.fmt import fmt
from calib.result import Result, Summary
from calib.viz.plots_loop import obs_keys


def verdict_line(converged: bool, reasons: list) -> str:
    """A trust-region fit's verdict in one line (extend and calibrate --measurements print the same)."""
    if converged:
        return (
            "converged: true (interior optimum, surrogate within the pile noise, verification piles in band)"
        )
    return "converged: false: " + "; ".join(reasons)


def utc_now() -> str:
    """The time a result is written (`created_utc`: the report orders the loop's steps by it)."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass(kw_only=True)
class LoopResult(Result):
    """A measurement-loop step. created_utc: when its file was written; n_runs / n_new_runs: piles used /
    newly run (also in the accounting fields piles / dem_runs / cached_runs). TRANSIENT fields (arrays)
    are never written; KEYS maps a field to its file key where the two differ."""

    TRANSIENT: ClassVar[tuple] = ()
    KEYS: ClassVar[dict] = {}
    FILE: ClassVar[str] = ""
    created_utc: str | None = None
    n_runs: int | None = None
    n_new_runs: int | None = None

    def __post_init__(self):
        if not self.piles and self.n_runs:
            self.piles = int(self.n_runs)
            self.dem_runs = int(self.n_new_runs or 0)
            self.cached_runs = self.piles - self.dem_runs

    def to_json(self) -> dict:
        d = super().to_json()
        for k in self.TRANSIENT:
            d.pop(k, None)
        return {self.KEYS.get(k, k): v for k, v in d.items()}

    @classmethod
    def from_json(cls, d: dict) -> LoopResult:
        back = {v: k for k, v in cls.KEYS.items()}
        res = super().from_json({back.get(k, k): v for k, v in d.items() if k not in cls.TRANSIENT})
        own = {f.name for f in dataclasses.fields(cls)} - {"extra", *cls.TRANSIENT}
        res._absent = frozenset(cls.KEYS.get(k, k) for k in own) - set(d)
        return res

    def recorded(self, key: str) -> bool:
        """Whether the file this result was read from had `key` (a result made here has every key): an
        older file lacks some, and the report says "not available" for them."""
        return key not in getattr(self, "_absent", ())

    def value(self, key: str, default=None):
        """The field (or unknown key) `key` of the file, `default` when the file did not record it."""
        if not self.recorded(key):
            return default
        try:
            return self[key]
        except KeyError:
            return default

    def __getitem__(self, key: str):
        return super().__getitem__({v: k for k, v in self.KEYS.items()}.get(key, key))

    def _stamp(self) -> None:
        self.created_utc = utc_now()

    def save_in(self, folder) -> Path:
        """Write the step's file into `folder` (made if missing), stamped with the time."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self._stamp()
        return self.save(folder / self.FILE)


# ---------------------------------------------------------------------------------------------- records


@dataclass(frozen=True)
class Record:
    """A read-only view of one record nested in a result (a compare row, a candidate, a round, ...): each
    field is the record's value, or the default an older file that lacks the key implies. `recorded` is
    the record as its file has it (every key, in the file's order: what a table of it shows)."""

    recorded: Mapping = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def of(cls, d) -> Record:
        """The view of `d` (anything not a mapping reads as an empty record)."""
        d = dict(d) if isinstance(d, Mapping) else {}
        names = {f.name for f in dataclasses.fields(cls)} - {"recorded"}
        return cls(recorded=d, **{k: v for k, v in d.items() if k in names})

    def has(self, key: str) -> bool:
        """Whether the file recorded `key` in this record (an older file lacks some)."""
        return key in self.recorded

    def as_row(self) -> dict:
        """The record as a table row: every recorded key, in the file's order (a copy)."""
        return dict(self.recorded)


def records(cls, items) -> list:
    """The views of the records in a result's list (entries that are not records are left out)."""
    return [cls.of(x) for x in items or [] if isinstance(x, Mapping)]


@dataclass(frozen=True)
class ObservableSummary(Record):
    """compare's summary of one observable: n rows, RMSE, bias, chi2, mean |z|, DEM SD, replicates K and
    target RMSE (1.5 x the noise floor); None where an older file lacks it."""

    n: int | None = None
    rmse: float | None = None
    bias: float | None = None
    chi2: float | None = None
    mean_abs_z: float | None = None
    dem_sd: float | None = None
    replicates: int | None = None
    target_rmse: float | None = None


def summary_views(d) -> dict[str, ObservableSummary]:
    """observable -> its summary view, from a compare's `summary` mapping."""
    return {o: ObservableSummary.of(v) for o, v in (d or {}).items()} if isinstance(d, Mapping) else {}


@dataclass(frozen=True)
class CompareRow(Record):
    """One measured row of a compare: its CSV line, experiment, conditions (`condition(key)`), and per
    observable measured / predicted / SEM / sigma / z (`value(observable, part)`); None where missing."""

    line: int | None = None
    experiment: str | None = None
    model_status: str | None = None
    flags: str | None = None

    def condition(self, key: str):
        """A measured condition (platform_diameter_mm, temperature_c, ...), None when the row lacks it."""
        return self.recorded[key] if key in self.recorded else None

    def value(self, observable: str, part: str):
        """measured | predicted | sem | sigma | z of `observable` in this row, None when not recorded."""
        return self.condition(obs_keys(observable)[part])

    def label(self, i: int):
        """The row's name on a plot axis: its experiment, else its line, else its index."""
        return self.experiment if self.has("experiment") else self.line if self.has("line") else i


@dataclass(frozen=True)
class Candidate(Record):
    """A ranked candidate effect of a diagnosis: name, p (raw, Holm), LR, ΔBIC, RMSE after, whether it is
    significant; None (False for significant) where an older file lacks it."""

    name: str | None = None
    p_value: float | None = None
    p_holm: float | None = None
    lr: float | None = None
    delta_bic: float | None = None
    rmse_after: float | None = None
    significant: bool = False

    def ranking_p(self):
        """The p the ranking plots: Holm's, else the raw p of an older file."""
        return self.p_holm if self.has("p_holm") else self.p_value


@dataclass(frozen=True)
class BaseFit(Record):
    """The diagnosis's base model: n rows, chi2, goodness of fit, RMSE per observable as calibrated."""

    n: int | None = None
    chi2: float | None = None
    gof: dict = field(default_factory=dict)
    rmse_now_by_observable: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Round(Record):
    """One trust-region round of extend: its number, points, new piles, search box (low / high per fitted
    parameter), verification p (None when it verified nothing) and what it did."""

    round: int | None = None
    points: int | None = None
    piles: int | None = None
    box_low: list = field(default_factory=list)
    box_high: list = field(default_factory=list)
    verification_p: float | None = None
    action: str | None = None


@dataclass(frozen=True)
class FitEntry(Record):
    """One fitted parameter of extend: value, SD, interval [low, high] (None in an older file), whether it
    sits at a bound of the search box or at its physical limit."""

    value: float | None = None
    sd: float | None = None
    interval: list | None = None
    at_bound: bool | None = None
    at_limit: bool | None = None

    def has_interval(self) -> bool:
        return isinstance(self.interval, list) and len(self.interval) == 2


@dataclass(frozen=True)
class FitFile(Record):
    """extend-fit.json beside extend.json: fit {parameter: value}, sd {parameter: SD}, converged, reasons,
    effects, measurements (what an older extend.json lacks is read here)."""

    fit: dict = field(default_factory=dict)
    sd: dict = field(default_factory=dict)
    converged: bool | None = None
    reasons: list = field(default_factory=list)
    effects: dict = field(default_factory=dict)
    measurements: str | None = None


class LoopSummary(Summary):
    """A loop step's summary: as text its lines exactly as written (the CLI's output, no title line)."""

    def as_text(self) -> str:
        out = []
        for kind, p in self.parts:
            if kind == "line":
                out.append(str(p))
                continue
            one = Summary("")
            one.parts.append((kind, p))
            out += one.as_text().splitlines()[1:]  # a table as the base renders it
        return "\n".join(out)


# ---------------------------------------------------------------------------------------------- compare


@dataclass(kw_only=True)
class CompareResult(LoopResult):
    """Measured vs predicted at every measured row. rows: one dict per row (`<base>_measured<unit>`,
    `_predicted`, `_predicted_sem`, `_sigma`, `_z`, model_status, flags); by_observable (file key
    'summary'): {observable: n, rmse, bias, chi2, mean_abs_z, dem_sd, replicates, target_rmse};
    experiments: {experiment: rows, n, rms_z}; values / effects: the model compared; observables;
    arrays: the evaluation's numpy arrays (y, sd, f, sem, sigma, dem_sd, K, statuses; not written)."""

    STAGE: ClassVar[str] = "compare"
    FILE: ClassVar[str] = "compare.json"
    TRANSIENT: ClassVar[tuple] = ("arrays",)
    KEYS: ClassVar[dict] = {"by_observable": "summary"}
    rows: list[dict] = field(default_factory=list)
    by_observable: dict = field(default_factory=dict)
    experiments: dict = field(default_factory=dict)
    values: dict = field(default_factory=dict)
    effects: dict = field(default_factory=dict)
    observables: list[str] = field(default_factory=list)
    arrays: dict | None = field(default=None, repr=False, compare=False)

    def row_records(self) -> list[CompareRow]:
        """The rows as read-only views (entries that are not records left out)."""
        return records(CompareRow, self.rows)

    def summaries(self) -> dict[str, ObservableSummary]:
        """The per-observable summary (file key 'summary') as read-only views."""
        return summary_views(self.by_observable)

    def shown_columns(self) -> list[str]:
        """The row columns the text summary shows: measured values and z-scores."""
        if not self.rows:
            return []
        return [
            k
            for k in self.rows[0]
            if k.endswith("_z") or "_measured" in k or "_predicted_" not in k and "_predicted" in k
        ]

    def summary(self) -> Summary:
        s = LoopSummary(f"compare: {self.accounting_text()}")
        for o, v in self.by_observable.items():
            s.line(
                f"{o}: n={v['n']} RMSE {fmt(v['rmse'])} bias {fmt(v['bias'], 2)} mean|z| "
                f"{fmt(v['mean_abs_z'])} (DEM SD {fmt(v['dem_sd'])}, K={v['replicates']})"
            )
        keys = self.shown_columns()
        s.line("line experiment " + " ".join(keys) + " flags")
        for r in self.rows:
            s.line(f"{r['line']} {r['experiment']} " + " ".join(fmt(r[k]) for k in keys) + f" {r['flags']}")
        for p in self.plots:
            s.line(f"plot: {p}")
        return s


# ---------------------------------------------------------------------------------------------- diagnose


@dataclass(kw_only=True)
class DiagnosisResult(LoopResult):
    """Which catalogued effect explains the misfit. study: its name; measurements: the CSV; n_rows;
    observables; free_parameters; replicates; method (unit, refit, p_values, covariance, nu); base (n,
    chi2, gof, rmse_now_by_observable, …); conditions; dem_sd: {observable: SD}; parameter_signatures;
    effects: one dict per candidate, ranked (name, p_holm, lr, delta_bic, rmse_after, strength_*, …);
    skipped; residual_patterns; patterns_unexplained; unexplained; gof_after(_exact_signature); best;
    cannot_decide; notes; would_decide; piles_by_candidate; rows; residual_z (rows x observables)."""

    STAGE: ClassVar[str] = "diagnose"
    FILE: ClassVar[str] = "diagnosis.json"
    study: str | None = None
    measurements: str | None = None
    n_rows: int | None = None
    observables: list[str] = field(default_factory=list)
    free_parameters: list[str] = field(default_factory=list)
    replicates: int | None = None
    method: dict = field(default_factory=dict)
    base: dict = field(default_factory=dict)
    conditions: list = field(default_factory=list)
    dem_sd: dict = field(default_factory=dict)
    parameter_signatures: dict = field(default_factory=dict)
    effects: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    residual_patterns: list[dict] = field(default_factory=list)
    patterns_unexplained: Any = None
    unexplained: list[dict] = field(default_factory=list)
    gof_after: dict | None = None
    gof_after_exact_signature: dict | None = None
    best: str | None = None
    cannot_decide: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    would_decide: Any = None
    piles_by_candidate: dict = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)
    residual_z: list = field(default_factory=list)

    def candidates(self) -> list[Candidate]:
        """The ranked candidate effects (`effects`) as read-only views, best first."""
        return records(Candidate, self.effects)

    def base_model(self) -> BaseFit:
        """The base model's fit (`base`) as a read-only view (empty when an older file lacks it)."""
        return BaseFit.of(self.base)

    def summary(self) -> Summary:
        s = LoopSummary(f"diagnosis of {Path(str(self.measurements)).name}: {self.accounting_text()}")
        bs = self.base
        by = ", ".join(f"{k} {fmt(v)}" for k, v in bs["rmse_now_by_observable"].items())
        s.line(
            f"base model: n={bs['n']} chi2 {bs['chi2']:.1f}; RMSE {by}; "
            f"{self.n_runs} runs ({self.n_new_runs} new)"
        )
        s.line(
            f"{'rank':<5}{'effect':<19}{'p_holm':>9}{'LR':>8}{'dBIC':>8}"
            f"{'RMSE_' + self.observables[0]:>18}{'cos_base':>9}  explanation"
        )
        for i, e in enumerate(self.effects, 1):
            s.line(
                f"{i:<5}{e['name']:<19}{fmt(e['p_holm'], 4):>9}{fmt(e['lr'], 1):>8}"
                f"{fmt(e['delta_bic'], 1):>8}{fmt(e['rmse_after']):>18}{fmt(e['cos_base_span']):>9}  "
                f"{'*' if e['significant'] else ' '} {e['explanation']}"
            )
        for e in self.effects:
            if "p_given_best" in e:
                if e["significant_given_best"]:
                    verdict = "still needed"
                elif e.get("distinguishable", True):
                    verdict = "not needed"
                else:  # its column lies in the base refit's span: its p, small or not, decides nothing
                    verdict = "cannot tell it from the base"
                s.line(f"given {e['given_best']}: {e['name']} p_holm {fmt(e['p_given_best'], 4)} ({verdict})")
        for x in self.skipped:
            s.line(f"not evaluated: {x['name']}: {x['reason']}")
        self._fit_lines(s)
        for p in self.plots:
            s.line(f"wrote {Path(p).parent / self.FILE}, plot {p}")
        return s

    def _fit_lines(self, s: Summary) -> None:
        g = self.base["gof"]
        s.line(
            f"fit of the base (condition means vs replicate scatter; {self.method['p_values']}): "
            f"F {fmt(g['F'])} on {g['dof']} dof, p {fmt(g['p_value'], 4)}"
            + (f"; with {self.best}: p {fmt(self.gof_after['p_value'], 4)}" if self.best else "")
        )
        for u in self.unexplained:
            s.line(
                f"unexplained: {u['what']} (after {u['after']}: p {fmt(u['p_value'], 4)}); conditions: "
                f"{'; '.join(u['conditions'])}"
                + (f"; patterns: {', '.join(u['patterns'])}" if u["patterns"] else "")
            )
        for c in self.cannot_decide:
            s.line(f"cannot decide: {c}")
        for c in self.notes:
            s.line(f"note: {c}")


# ---------------------------------------------------------------------------------------------- plan


@dataclass(kw_only=True)
class PlanResult(LoopResult):
    """Which conditions / observables separate the candidates. candidates: one dict per candidate (name,
    cos_base_span, cos_base_span_by_observable, unexplained_change_sd, best_row, best_experiment,
    best_observable, best_change_sd in SDs; or a note); pairs: {a, b, cosine}; observables."""

    STAGE: ClassVar[str] = "plan"
    FILE: ClassVar[str] = "plan.json"
    candidates: list[dict] = field(default_factory=list)
    pairs: list[dict] = field(default_factory=list)
    observables: list[str] = field(default_factory=list)

    def summary(self) -> Summary:
        s = LoopSummary(f"plan: {self.n_runs} probe piles")
        for c in self.candidates:
            if "note" in c:
                s.line(f"{c['name']:<18} {c['note']}")
                continue
            by = ", ".join(f"{o} {fmt(v)}" for o, v in c["cos_base_span_by_observable"].items())
            s.line(
                f"{c['name']:<18} cos to base span {fmt(c['cos_base_span'])} (alone: {by}); most telling: "
                f"line {c['best_row']} ({c['best_experiment']}) {c['best_observable']} "
                f"{c['best_change_sd']:+.2f} SD beyond a refit"
            )
        for p in self.pairs:
            s.line(f"  {p['a']} vs {p['b']}: cosine {fmt(p['cosine'])}")
        return s


# ---------------------------------------------------------------------------------------------- extend


@dataclass(kw_only=True)
class ExtendResult(LoopResult):
    """A study extended by an effect and recalibrated. study: the new study.toml; written: its path when
    written, else None; effect; method (mapped | trust); observable: the headline one; converged, reasons,
    limit_notes, rounds, verification, level (of the intervals); rmse_before / rmse_after / noise_floor /
    target_rmse / loo_rmse_*: in the headline observable's unit; fit: {parameter: value, sd, interval,
    at_bound, at_limit}; base_refit; overdispersion; summary_/rows_ before/after: compare's; piles_used;
    notes; fit_file: extend-fit.json's dict (read beside extend.json; not written into it)."""

    STAGE: ClassVar[str] = "extend"
    FILE: ClassVar[str] = "extend.json"
    TRANSIENT: ClassVar[tuple] = ("fit_file",)
    study: str | None = None
    written: str | None = None
    effect: str | None = None
    method: str | None = None
    observable: str | None = None
    converged: bool | None = None
    reasons: list[str] = field(default_factory=list)
    limit_notes: list[str] = field(default_factory=list)
    rounds: list[dict] = field(default_factory=list)
    verification: dict | None = None
    level: float | None = None
    rmse_before: float | None = None
    rmse_after: float | None = None
    noise_floor: float | None = None
    loo_rmse_before: float | None = None
    loo_rmse_after: float | None = None
    loo_rmse_before_by_observable: dict = field(default_factory=dict)
    loo_rmse_after_by_observable: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)
    base_refit: dict | None = None
    target_rmse: float | None = None
    overdispersion: float | None = None
    summary_before: dict = field(default_factory=dict)
    summary_after: dict = field(default_factory=dict)
    rows_before: list[dict] = field(default_factory=list)
    rows_after: list[dict] = field(default_factory=list)
    piles_used: int | None = None
    notes: list[str] = field(default_factory=list)
    fit_file: dict = field(default_factory=dict, repr=False, compare=False)

    def fit_file_record(self) -> FitFile:
        """extend-fit.json (read beside extend.json) as a read-only view."""
        return FitFile.of(self.fit_file)

    def fit_entries(self) -> dict[str, FitEntry]:
        """parameter -> its fit: extend.json's `fit`, or for an older file without one extend-fit.json's
        values and SDs (no interval)."""
        fit = self.fit if self.recorded("fit") else None
        if not isinstance(fit, dict):
            ff = self.fit_file_record()
            sd = ff.sd or {}
            fit = {k: {"value": v, "sd": sd[k] if k in sd else None} for k, v in (ff.fit or {}).items()}
        return {n: FitEntry.of(f if isinstance(f, Mapping) else {"value": f}) for n, f in fit.items()}

    def round_records(self) -> list[Round]:
        """The trust-region rounds as read-only views."""
        return records(Round, self.rounds)

    def summaries(self, when: str) -> dict[str, ObservableSummary]:
        """The extension's own compare summary per observable, `when` "before" or "after" the fit."""
        return summary_views(self.summary_before if when == "before" else self.summary_after)

    def rows_after_records(self) -> list[CompareRow]:
        """The extension's compare rows at the fitted values, as read-only views."""
        return records(CompareRow, self.rows_after)

    def summary(self) -> Summary:
        s = LoopSummary(f"extension by {self.effect}: {self.accounting_text()}")
        s.line(f"method: {self.method}; {self.n_new_runs} new piles")
        for r in self.rounds:
            s.line(f"  round {r['round']}: {r['points']} points, {r['piles']} new piles; {r['action']}")
        pct = round(100 * self.level)
        for n, f in self.fit.items():
            tag = (
                " (at its physical limit)"
                if f["at_limit"]
                else " (at a bound of the search box)"
                if f["at_bound"]
                else ""
            )
            s.line(
                f"  {n} = {f['value']:.4g} +- {f['sd']:.2g} ({pct} % interval {f['interval'][0]:.4g} .. "
                f"{f['interval'][1]:.4g}){tag}"
            )
        for note in self.limit_notes + list(self.notes):
            s.line(f"  note: {note}")
        self._verdict(s)
        return s

    def _verdict(self, s: Summary) -> None:
        s.line(verdict_line(self.converged, self.reasons))
        folder = Path(self.study).parent
        s.line(
            f"wrote {self.written}"
            if self.written
            else "extended study NOT written (the calibration did not converge; --write-anyway writes it); "
            f"fit in {folder / 'extend-fit.json'}"
        )
        s.line(
            f"{self.observable} RMSE {self.rmse_before:.2f} -> {self.rmse_after:.2f}; "
            f"target <= {fmt(self.target_rmse)}"
        )
        for ob, a in self.summary_after.items():
            floor = a.get("noise_floor")
            if ob != self.observable and ob in self.summary_before and floor:
                before = self.summary_before[ob]["rmse"]
                s.line(
                    f"{ob} RMSE {before:.2f} -> {a['rmse']:.2f} ({a['rmse'] / floor:.2f}x its noise floor "
                    f"{floor:.2f}); target <= {fmt(a['target_rmse'])}"
                )
        for ob in self.loo_rmse_after_by_observable:
            s.line(
                f"  leave-one-condition-out RMSE {ob}: {self.loo_rmse_before_by_observable[ob]:.3g} -> "
                f"{self.loo_rmse_after_by_observable[ob]:.3g}"
            )
        for p in self.plots:
            s.line(f"plot {p}")


RESULTS = {c.STAGE: c for c in (CompareResult, DiagnosisResult, PlanResult, ExtendResult)}
