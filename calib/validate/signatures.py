"""Predictions of a study at measured conditions, and signatures: d(prediction)/d(strength).

Seeds. Replicate r of a spec uses study.replicate_seed(seed, r). Base predictions (the model's mean at
each condition) use replicates 0..K-1; probe pairs (with and without a change) use replicates K.. so a
signature shares its seeds within the pair (scatter partly cancels) but not with the base prediction
it is compared against (a signature is then independent of the base prediction's noise, which keeps
the likelihood-ratio test honest). Runs are cached by calib.runner, so compare, diagnose and extend
share every run they have in common.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from calib.measure import measurements as M
from calib.model.effects import get_effect, null_strength, params_with
from calib.model.study import PARAMETERS, Study, runs_dir
from calib.sim.batch import run_batch
from calib.sim.conditions import spec_for


def nanmean(a, axis):
    """nanmean without the warning for all-NaN slices (failed runs): those give NaN."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(a, axis=axis)


def study_effects(study: Study) -> dict:
    """Effects the study already has: its [effects.NAME] tables (and an older sidecar effects.json)."""
    out = {}
    p = study.root / "effects.json"
    if p.is_file():
        out = {k: dict(v) for k, v in json.loads(p.read_text()).get("effects", {}).items()}
    out.update({k: dict(v) for k, v in (getattr(study, "effects", None) or {}).items()})  # [effects.NAME]
    return out


@dataclass
class Request:
    overrides: dict
    effects: dict
    replicates: tuple
    idx: list = field(default_factory=list)  # per row, per replicate: index into the batch


class Predictor:
    """Collects requested predictions, runs them in one batch, returns real-scale observables."""

    def __init__(
        self,
        study: Study,
        meas: M.Measurements,
        observables: list[str] | None = None,
        jobs: int | None = None,
        progress=None,
        **batch,
    ):
        self.study, self.meas = study, meas
        self.observables = observables or meas.observables
        self.jobs, self.progress, self.batch = jobs, progress, batch
        self._specs: list = []
        self._index: dict = {}
        self._results: list = []
        self.n_runs_requested = 0

    def request(self, overrides: dict | None = None, effects: dict | None = None, replicates=(0,)) -> Request:
        req = Request(dict(overrides or {}), dict(effects or {}), tuple(replicates))
        for row in self.meas.rows:
            ids = []
            for r in req.replicates:
                spec = spec_for(
                    self.study,
                    _given(row.conditions),
                    req.overrides,
                    req.effects,
                    replicate=r,
                    where=f"{self.meas.path.name} line {row.line}",
                )
                key = spec.key_payload()
                h = json.dumps(key, sort_keys=True, default=float)
                if h not in self._index:
                    self._index[h] = len(self._specs)
                    self._specs.append(spec)
                ids.append(self._index[h])
            req.idx.append(ids)
        return req

    def run(self) -> None:
        todo = self._specs[len(self._results) :]
        if todo:
            self.n_runs_requested += len(todo)
            self._results.extend(
                resilient_batch(
                    todo, runs_dir(self.study), jobs=self.jobs, progress=self.progress, **self.batch
                )
            )

    def results(self, req: Request) -> list[list]:
        self.run()
        return [[self._results[j] for j in ids] for ids in req.idx]

    def values(self, req: Request) -> np.ndarray:
        """Array (rows, observables, replicates) of real-scale predictions; NaN where a run failed."""
        f = self.study.scaling["factor"]
        res = self.results(req)
        out = np.full((len(self.meas.rows), len(self.observables), len(req.replicates)), np.nan)
        for i, row_res in enumerate(res):
            for k, r in enumerate(row_res):
                if r.status != "ok":
                    continue
                for j, col in enumerate(self.observables):
                    v = r.observables.get(M.OBSERVABLES[col][0])
                    if v is not None and np.isfinite(v):
                        out[i, j, k] = M.to_real(col, float(v), f)
        return out

    def statuses(self, req: Request) -> list[list[str]]:
        return [[r.status for r in rr] for rr in self.results(req)]

    @property
    def n_runs(self) -> int:
        return len(self._specs)

    @property
    def n_new_runs(self) -> int:
        return sum(1 for r in self._results if not r.cached)


def resilient_batch(specs, folder, jobs=None, progress=None, executor: str = "local", **batch):
    """run_batch, except that a run whose measurement raises becomes a 'crashed' result, not an abort.

    (calib.runner.measure can raise on a degenerate silhouette; one bad probe must not lose a diagnosis.)
    """
    return run_batch(
        specs, folder, jobs=jobs, progress=progress, executor=executor, record_errors=True, **batch
    )


def _given(cond: dict) -> dict:
    return {k: v for k, v in cond.items() if not (isinstance(v, float) and math.isnan(v)) and v != ""}


def observed(meas: M.Measurements, observables: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(values, given SDs) arrays (rows, observables); NaN where not measured / not given."""
    y = np.full((len(meas.rows), len(observables)), np.nan)
    sd = np.full_like(y, np.nan)
    for i, row in enumerate(meas.rows):
        for j, c in enumerate(observables):
            if c in row.obs:
                y[i, j] = row.obs[c]
                sd[i, j] = row.sd.get(c, np.nan)
    return y, sd


def dem_scatter(pred: np.ndarray, groups: list) -> np.ndarray:
    """Pooled SD of replicate predictions per observable over distinct specs (groups: row -> spec id)."""
    seen, dev, dof = set(), [], []
    for i, g in enumerate(groups):
        if g in seen:
            continue
        seen.add(g)
        dev.append(pred[i])
    if not dev:
        return np.full(pred.shape[1], np.nan)
    d = np.stack(dev)  # (groups, obs, K)
    n = np.sum(np.isfinite(d), axis=2)
    mean = nanmean(d, 2)[..., None]
    ss = np.nansum((d - mean) ** 2, axis=(0, 2))
    dof = np.sum(np.maximum(n - 1, 0), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(dof > 0, np.sqrt(ss / np.maximum(dof, 1)), np.nan)


@dataclass
class Signature:
    name: str  # base parameter key or effect name
    kind: str  # "parameter" | "effect" | "alternative"
    step: float  # change in the strength between the probe pair
    base_value: float  # strength at the base (null) point
    values: np.ndarray  # (rows, observables) d prediction / d strength
    shift: np.ndarray | None = None  # alternative models: prediction(alt at base_value) - base
    failures: list = field(default_factory=list)
    explanation: str = ""
    unit: str = ""
    bounded: bool = True
    per_replicate: np.ndarray | None = None  # (rows, observables, R): each probe pair's own signature


def parameter_step(study: Study, key: str, value: float) -> float:
    p = study.parameters[key]
    h = 0.25 * (p.high - p.low)
    return h if value + h <= p.high * 1.5 else -h


def compute(
    study: Study,
    pred: Predictor,
    base_values: dict,
    base_effects: dict,
    free: list[str],
    candidates: list[str],
    probe_replicates: tuple = (0,),
    K: int = 2,
) -> dict:
    """Request and run every probe pair; returns {"base": Request, "params": [...], "effects": [...]}."""
    reps = tuple(K + r for r in probe_replicates)
    base_req = pred.request(base_values, base_effects, range(K))
    ref_req = pred.request(base_values, base_effects, reps)
    par_reqs = []
    for key in free:
        h = parameter_step(study, key, base_values[key])
        par_reqs.append(
            (key, h, pred.request({**base_values, key: base_values[key] + h}, base_effects, reps))
        )
    eff_reqs = []
    spec0 = None
    for name in candidates:
        mod = get_effect(name)
        if spec0 is None:
            spec0 = spec_for(study, {}, base_values, base_effects)
        null = null_strength(name, spec0)
        probe = float(mod.PROBE)
        if mod.NESTED:
            step = probe - null
            if step == 0:
                step = 0.5 * (mod.PARAMS[mod.STRENGTH][2] - null)
            eff = {**base_effects, name: params_with(name, null + step)}
            eff_reqs.append((name, null, step, None, pred.request(base_values, eff, reps)))
        else:
            step = 0.5 * probe
            e0 = {**base_effects, name: params_with(name, probe)}
            e1 = {**base_effects, name: params_with(name, probe + step)}
            eff_reqs.append(
                (name, probe, step, pred.request(base_values, e0, reps), pred.request(base_values, e1, reps))
            )
    pred.run()
    return {"base": base_req, "ref": ref_req, "params": par_reqs, "effects": eff_reqs}


def signatures(study: Study, pred: Predictor, reqs: dict) -> tuple[list[Signature], list[Signature]]:
    """Base-parameter and candidate signatures from finished probe runs (mean over probe replicates)."""
    ref_reps = pred.values(reqs["ref"])
    ref = nanmean(ref_reps, axis=2)
    params = []
    for key, h, req in reqs["params"]:
        v = (nanmean(pred.values(req), axis=2) - ref) / h
        params.append(
            Signature(
                key,
                "parameter",
                h,
                0.0,
                v,
                unit=study.parameters[key].unit,
                explanation=PARAMETERS[key][2],
                failures=_fails(pred, req),
            )
        )
    cands = []
    for name, null, step, req0, req1 in reqs["effects"]:
        mod = get_effect(name)
        unit = mod.PARAMS[mod.STRENGTH][3]
        bounded = mod.bounded
        v1_reps = pred.values(req1)
        v1 = nanmean(v1_reps, axis=2)
        if req0 is None:
            cands.append(
                Signature(
                    name,
                    "effect",
                    step,
                    null,
                    (v1 - ref) / step,
                    explanation=mod.EXPLANATION,
                    unit=unit,
                    bounded=bounded,
                    failures=_fails(pred, req1),
                    per_replicate=(v1_reps - ref_reps) / step,  # pair r shares replicate r's seed
                )
            )
        else:
            v0 = nanmean(pred.values(req0), axis=2)
            cands.append(
                Signature(
                    name,
                    "alternative",
                    step,
                    null,
                    (v1 - v0) / step,
                    shift=v0 - ref,
                    explanation=mod.EXPLANATION,
                    unit=unit,
                    bounded=False,
                    failures=_fails(pred, req0) + _fails(pred, req1),
                )
            )
    return params, cands


def _fails(pred: Predictor, req: Request) -> list[str]:
    out = []
    for row, rr in zip(pred.meas.rows, pred.results(req)):
        for r in rr:
            if r.status != "ok":
                out.append(f"line {row.line}: {r.status} ({r.reason[:120]})")
    return out
