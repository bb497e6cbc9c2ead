"""Predictions of a study at measured conditions, and signatures: d(prediction)/d(strength).

Seeds. Replicate r of a spec uses study.replicate_seed(seed, r). Base predictions (the model's mean at
each condition) use replicates 0..K-1; probe pairs (with and without a change) use replicates K.. so a
signature shares its seeds within the pair (scatter partly cancels) but not with the base prediction
it is compared against (a signature is then independent of the base prediction's noise, which keeps
the likelihood-ratio test honest). Runs are cached by calib.sim.runner, so compare, diagnose and extend
share every run they have in common.
"""

from __future__ import annotations

import contextlib
import json
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from calib.measure import measurements as M
from calib.model.effects import get_effect, null_strength, params_with
from calib.model.study import PARAMETERS, Study, runs_dir
from calib.sim.batch import RunFn, batch_runner
from calib.sim.conditions import spec_for
from calib.validate import structural as ST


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
        runner=None,
        run: RunFn | None = None,
        **batch,
    ):
        """run: the run function `run(specs, label)` the route's stages take too (default:
        `batch_runner` on the study's cache, jobs and the `batch` options, a pile whose run or measurement
        raises recorded as 'crashed' with its reason; `progress` its callback). runner: a stand-in
        `runner(specs)` in place of `run` (tests and benches)."""
        self.study, self.meas = study, meas
        self.observables = observables or meas.observables
        if runner is not None:
            run = _labelless(runner)
        if run is None:
            bar = (lambda label: contextlib.nullcontext(progress)) if progress else None
            run = batch_runner(runs_dir(study), bar, jobs=jobs, on_failure="record", **batch)
        self.run_fn: RunFn = run
        self._specs: list = []
        self._index: dict = {}
        self._results: list = []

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
        """Run every requested pile not run yet (one batch)."""
        todo = self._specs[len(self._results) :]
        if todo:
            self._results.extend(self.run_fn(todo, "model piles"))

    def run_specs(self, specs: list, label: str = "model piles") -> list:
        """Run specs outside the requests (their results are not indexed) through the same run function."""
        return self.run_fn(specs, label)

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


def _labelless(runner):
    """A stand-in `runner(specs)` as a run function `run(specs, label)`."""
    return lambda specs, label: runner(specs)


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
    source: str = "probe"  # "probe": probe pairs; "structural": chain rule through a base parameter
    se: np.ndarray | None = None  # (rows, observables) SE of a structural signature
    info: dict = field(default_factory=dict)  # piles spent, stopping rule, pair correlation, derivative


def parameter_step(study: Study, key: str, value: float) -> float:
    p = study.parameters[key]
    h = 0.25 * (p.high - p.low)
    return h if value + h <= p.high * 1.5 else -h


@dataclass
class EffectProbe:
    """The probe requests of one candidate: its reference (the base at the pair's replicates), the probe
    (req1) and for an alternative model its own base point (req0)."""

    name: str
    null: float
    step: float
    req0: Request | None
    req1: Request
    ref: Request
    reps: tuple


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
    eff_reqs = [probe_request(study, pred, base_values, base_effects, name, reps) for name in candidates]
    pred.run()
    return {"base": base_req, "ref": ref_req, "params": par_reqs, "effects": eff_reqs}


def probe_request(study, pred: Predictor, base_values, base_effects, name: str, reps: tuple) -> EffectProbe:
    """The probe pair requests of one candidate at replicates `reps` (not run yet)."""
    mod = get_effect(name)
    null = null_strength(name, spec_for(study, {}, base_values, base_effects))
    probe = float(mod.PROBE)
    ref = pred.request(base_values, base_effects, reps)
    if mod.NESTED:
        step = probe - null
        if step == 0:
            step = 0.5 * (mod.PARAMS[mod.STRENGTH][2] - null)
        eff = {**base_effects, name: params_with(name, null + step)}
        return EffectProbe(name, null, step, None, pred.request(base_values, eff, reps), ref, reps)
    step = 0.5 * probe
    e0 = {**base_effects, name: params_with(name, probe)}
    e1 = {**base_effects, name: params_with(name, probe + step)}
    return EffectProbe(
        name, probe, step, pred.request(base_values, e0, reps), pred.request(base_values, e1, reps), ref, reps
    )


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
    return params, [effect_signature(pred, ep) for ep in reqs["effects"]]


def effect_signature(pred: Predictor, ep: EffectProbe) -> Signature:
    """A candidate's signature from its finished probe pairs (pair r shares replicate r's seeds)."""
    mod = get_effect(ep.name)
    unit = mod.PARAMS[mod.STRENGTH][3]
    ref_reps = pred.values(ep.ref)
    v1_reps = pred.values(ep.req1)
    v0_reps = ref_reps if ep.req0 is None else pred.values(ep.req0)
    pair = (v1_reps - v0_reps) / ep.step
    values = (nanmean(v1_reps, axis=2) - nanmean(v0_reps, axis=2)) / ep.step
    info = {
        "probe_replicates": len(ep.reps),
        "probe_piles": _new_piles(pred, [ep.req1] + ([ep.req0] if ep.req0 is not None else [])),
        "pair_correlation": pair_correlation(v1_reps, v0_reps, ep.req1),
    }
    if ep.req0 is None:
        return Signature(
            ep.name,
            "effect",
            ep.step,
            ep.null,
            values,
            explanation=mod.EXPLANATION,
            unit=unit,
            bounded=mod.bounded,
            failures=_fails(pred, ep.req1),
            per_replicate=pair,
            info=info,
        )
    return Signature(
        ep.name,
        "alternative",
        ep.step,
        ep.null,
        values,
        shift=nanmean(v0_reps, axis=2) - nanmean(ref_reps, axis=2),
        explanation=mod.EXPLANATION,
        unit=unit,
        bounded=False,
        failures=_fails(pred, ep.req0) + _fails(pred, ep.req1),
        info=info,
    )


def _distinct_rows(req: Request) -> list[int]:
    """The first row of every distinct set of piles of a request (rows with the same spec share them)."""
    seen, out = set(), []
    for i, ids in enumerate(req.idx):
        if tuple(ids) not in seen:
            seen.add(tuple(ids))
            out.append(i)
    return out


def _new_piles(pred: Predictor, reqs: list) -> int:
    """Distinct piles these requests name (shared piles counted once)."""
    return len({j for rq in reqs for ids in rq.idx for j in ids})


def pair_correlation(a: np.ndarray, b: np.ndarray, req: Request) -> float:
    """Correlation of the paired piles (probe and reference of one replicate share seeds), pooled over
    distinct specs, of the first observable: Var(difference) = 2 sigma^2 (1 - rho)."""
    rows = _distinct_rows(req)
    x, y = a[rows, 0, :], b[rows, 0, :]
    x = x - nanmean(x, 1)[:, None]
    y = y - nanmean(y, 1)[:, None]
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or a.shape[2] < 2:
        return float("nan")
    den = math.sqrt(float(np.sum(x[ok] ** 2) * np.sum(y[ok] ** 2)))
    return float(np.sum(x[ok] * y[ok]) / den) if den > 0 else float("nan")


def relative_se(pair: np.ndarray) -> float:
    """The SE of a mean signature relative to its size: ||SE|| / ||mean||, over conditions and
    observables, each observable in units of its pooled pair scatter (so the figure has no units)."""
    pair = np.asarray(pair, float)
    if pair.shape[2] < 2:
        return float("inf")
    mean = nanmean(pair, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        var = np.nanmean(np.nanvar(pair, axis=2, ddof=1), axis=0)  # (m,) pooled over conditions
    n = np.sum(np.isfinite(pair), axis=2)
    ok = np.isfinite(mean) & (n >= 1) & (var[None, :] > 0)
    if not ok.any():
        return float("inf")
    t = (mean / np.sqrt(var)[None, :])[ok]
    se = np.sqrt(1.0 / n[ok])
    size = float(np.linalg.norm(t))
    return float(np.linalg.norm(se) / size) if size > 0 else float("inf")


def adaptive_probes(
    study, pred: Predictor, reqs: dict, base_values, base_effects, rel_se: float, budget: int, add: int = 2
) -> dict:
    """Add probe pairs (`add` replicates a round) to every probe-based candidate until its signature's
    SE is at most rel_se of its size (relative_se) or it has `budget` replicates, or new pairs fail.
    Replaces the candidates' requests in reqs; returns {name: {"stop": "se"|"budget"|"failed", ...}}."""
    out = {}
    for i, ep in enumerate(reqs["effects"]):
        while True:
            sig = effect_signature(pred, ep)
            pair = sig.per_replicate if sig.per_replicate is not None else _alt_pairs(pred, ep)
            r = relative_se(pair)
            if r <= rel_se:
                stop = "se"
            elif sig.failures:
                stop = "failed"
            elif len(ep.reps) >= budget:
                stop = "budget"
            else:
                reps = tuple(range(ep.reps[0], ep.reps[-1] + 1 + min(add, budget - len(ep.reps))))
                ep = probe_request(study, pred, base_values, base_effects, ep.name, reps)
                pred.run()
                continue
            out[ep.name] = {"stop": stop, "relative_se": r, "target_relative_se": rel_se, "budget": budget}
            break
        reqs["effects"][i] = ep
    return out


def _effect_specs(study, pred: Predictor, base_values, base_effects, name: str) -> list:
    """Per measured row, the spec with the candidate switched on at its null (it carries the conditions
    the effect reads)."""
    eff = {**base_effects, name: params_with(name, null_strength(name, spec_for(study, {}, base_values)))}
    return [
        spec_for(study, _given(r.conditions), base_values, eff, where=f"{pred.meas.path.name} line {r.line}")
        for r in pred.meas.rows
    ]


def structural_candidates(study, pred: Predictor, base_values, base_effects, names) -> list[str]:
    """The candidates whose parameter map stands for them at every measured row (structural signature)."""
    out = []
    for name in names:
        if get_effect(name).base_map is None:
            continue
        if all(
            ST.structural_ok(name, sp) for sp in _effect_specs(study, pred, base_values, base_effects, name)
        ):
            out.append(name)
    return out


def structural_signature(
    study, pred: Predictor, base_values, base_effects, name: str, K: int = 2
) -> Signature:
    """The chain-rule signature of a candidate with a parameter map (structural module): the response to
    each mapped base parameter per base-spec group from the run cache (a small replicated design, on the
    parameter probes' seeds, where too few piles exist or the slope is not resolved: its SE above
    ST.RESOLVED_REL_SE of its size, up to ST.DESIGN_ROUNDS rounds), times d parameter / d strength per
    row."""
    mod = get_effect(name)
    rows = pred.meas.rows
    specs_b = [
        spec_for(study, _given(r.conditions), base_values, base_effects, where=f"line {r.line}") for r in rows
    ]
    dmaps = [
        ST.parameter_derivative(name, sp)
        for sp in _effect_specs(study, pred, base_values, base_effects, name)
    ]
    keys = sorted(set().union(*dmaps))
    groups = [ST.spec_identity(sp) for sp in specs_b]
    first = {g: i for i, g in reversed(list(enumerate(groups)))}
    m = len(pred.observables)
    values, var = np.zeros((len(rows), m)), np.zeros((len(rows), m))
    n_before = pred.n_runs
    grads, stops, design_rounds = {}, {}, {}
    for key in keys:
        dm = np.array([d.get(key, 0.0) for d in dmaps])
        if not np.any(dm != 0):  # nothing it reads varies here: the signature is exactly 0, no piles
            grads[key] = {}
            continue
        live = {g: i for g, i in first.items() if np.any(dm[[j for j, g2 in enumerate(groups) if g2 == g]])}
        grads[key] = _gradients(study, pred, specs_b, live, key)
        p, reps, rounds = study.parameters[key], ST.DESIGN_REPS, 0
        while not (ok := all(ST.resolved(g) for g in grads[key].values())) and rounds < ST.DESIGN_ROUNDS:
            for v, r in ST.design_points(base_values[key], p.low, p.high, reps):
                pred.request({**base_values, key: v}, base_effects, (K + reps * rounds + r,))
            pred.run()
            grads[key] = _gradients(study, pred, specs_b, live, key)
            rounds += 1
        stops[key] = "resolved" if ok else "budget"
        design_rounds[key] = rounds
        s, se = ST.chain_signature(grads[key], groups, dm)
        values += s
        var += se**2
    info = {
        "probe_replicates": 0,
        "probe_piles": 0,
        "design_piles": pred.n_runs - n_before,
        "design_rounds": design_rounds,
        "design_stop": stops,
        "base_spec_groups": len(first),
        "parameters": keys,
        "response": {
            k: [
                {
                    "rows": [rows[i].line for i, g2 in enumerate(groups) if g2 == g],
                    "per_unit": dict(zip(pred.observables, np.asarray(gr["grad"], float).tolist())),
                    "se": dict(zip(pred.observables, np.sqrt(np.diag(gr["cov"])).tolist())),
                    "piles": gr["n"],
                    "dof": gr["dof"],
                }
                for g, gr in grads[k].items()
            ]
            for k in keys
        },
        "d_parameter_d_strength": [d for d in dmaps],
    }
    return Signature(
        name,
        "effect",
        float("nan"),
        null_strength(name, specs_b[0]),
        values,
        explanation=mod.EXPLANATION,
        unit=mod.PARAMS[mod.STRENGTH][3],
        bounded=mod.bounded,
        source="structural",
        se=np.sqrt(var),
        info=info,
    )


def _gradients(study, pred: Predictor, specs_b, first: dict, key: str) -> dict:
    """local_gradient of every base-spec group's cached piles (the base piles themselves left out)."""
    out = {}
    for g, i in first.items():
        sp = specs_b[i]
        cp = ST.cached_piles(
            runs_dir(study), sp, pred.observables, study.scaling["factor"], exclude_values=sp.values
        )
        spans = [study.parameters[k].high - study.parameters[k].low for k in cp.names]
        at = [sp.values[k] for k in cp.names]
        out[g] = ST.local_gradient(cp.X, cp.Y, at, spans, cp.names.index(key))
        out[g]["cached_failed"] = cp.n_failed
    return out


def _alt_pairs(pred: Predictor, ep: EffectProbe) -> np.ndarray:
    return (pred.values(ep.req1) - pred.values(ep.req0)) / ep.step


def _fails(pred: Predictor, req: Request) -> list[str]:
    out = []
    for row, rr in zip(pred.meas.rows, pred.results(req)):
        for r in rr:
            if r.status != "ok":
                out.append(f"line {row.line}: {r.status} ({r.reason[:120]})")
    return out
