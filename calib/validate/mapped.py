"""Fit an effect that acts through a base parameter map on one surrogate of the base response.

An effect with a `base_map` (sintering: X0 -> X0 exp(s (T - T_ref))) predicts condition c as the base
model at the mapped parameters. The base model ignores the conditions the effect reads, so every cached
pile of the base spec (calibration, diagnosis, earlier fits), and every cached pile of the effect read
through its map, samples one response F(z) per base-spec group. The fit is one weighted least-squares
problem over the piles and the measured condition means together: F's polynomial coefficients (linear,
projected out) and the free parameters with the strength. Intervals are that joint fit's profile, so
the surrogate's own uncertainty is in them. New piles run only at the mapped values the fit needs,
while the surrogate still adds more than a stated share to the strength's SD; verification piles of the
extended model at the fit (the piles `compare` then reuses) must agree with the surrogate.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from calib.measure import measurements as M
from calib.model.effects import get_effect, map_reproduces, null_strength, params_with
from calib.model.study import Study, runs_dir
from calib.sim.conditions import spec_for
from calib.sim.spec import SPEC_VERSION, RunSpec, effect_changes
from calib.validate import signatures as S
from calib.validate import structural as ST

SD_RATIO = 1.2  # new piles while the surrogate makes the strength's SD more than this x the exact-F SD
PROFILE_MARGIN = 0.5  # an interval's end may take the mapped values this far beyond the piles (scaled)
MIN_WINDOW = 0.15  # half-width of the pile window beyond the mapped values needed (scaled coordinates)
# a cubic term in the mapped coordinate where an F test on the piles asks at this level (0: never), kept
# only where it predicts left-out conditions at least as well (mapped_fit._degree)
CUBIC_P = 0.05
MISFIT_P = 0.05  # condition means further from the fit than this: the intervals widen by chi2 / dof
DESIGN_REPLICATE = 100  # design pile k of a fit uses replicate DESIGN_REPLICATE + k (a seed of its own;
#                        the replicate rule walks 3 primes per index, so indices stay small)
VERIFY_REPLICATE = 400  # verification round r > 1 uses replicates VERIFY_REPLICATE + 10 r ...


def applicable(study: Study, pred: S.Predictor, effect: str) -> bool:
    """Whether `effect` has a parameter map that stands for it at every measured row."""
    return effect in S.structural_candidates(study, pred, study.values(), S.study_effects(study), [effect])


@dataclass
class Setup:
    """What the fit needs: the box of (free parameters, strength), the measured condition means, each
    condition's spec with the effect on (for its map) and its base-spec group, the surrogate coordinates."""

    names: list
    lows: np.ndarray
    highs: np.ndarray
    free: list
    effect: str
    effect_params: dict
    base_values: dict
    base_effects: dict
    ybar: np.ndarray
    S: np.ndarray
    obs: np.ndarray
    grp: np.ndarray
    cond_specs: list  # per condition: spec with the effect on (values replaced per evaluation)
    cond_group: np.ndarray  # per condition: base-spec group index
    group_specs: list  # per group: a base spec (cache identity)
    keys: list  # surrogate coordinates: parameter names (free and mapped)
    mapped: list  # which of `keys` the effect maps
    centre: np.ndarray
    scale: np.ndarray
    logs: np.ndarray  # bool per key: log coordinate
    observables: list = field(default_factory=list)

    def coords(self, values: dict) -> np.ndarray:
        v = np.array([values[k] for k in self.keys], float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.logs, np.log(np.abs(v)), v) / self.scale - self.centre

    def shifted(self, key: str, value: float, u: float) -> float:
        """`value` of parameter `key` moved by u in its scaled coordinate."""
        if key not in self.keys:
            return value
        i = self.keys.index(key)
        return value * math.exp(u * self.scale[i]) if self.logs[i] else value + u * self.scale[i]

    def values_at(self, t) -> tuple[dict, dict]:
        vals = dict(self.base_values)
        for k, v in zip(self.free, t):
            vals[k] = float(v)
        eff = {k: dict(v) for k, v in self.base_effects.items()}
        eff[self.effect] = params_with(self.effect, float(t[-1]), **self.effect_params)
        return vals, eff

    def z_conditions(self, t) -> np.ndarray:
        """(conditions, coordinates) the mapped base values at (free parameters, strength) = t."""
        vals, eff = self.values_at(t)
        mod = get_effect(self.effect)
        out = []
        for sp in self.cond_specs:
            spv = dataclasses.replace(sp, values=vals)
            out.append(self.coords({**vals, **mod.base_map(eff[self.effect], spv)}))
        return np.array(out)


def make_setup(study: Study, meas, pred, free, effect, effect_params, ybar, Smat, obs, grp, groups, box):
    """The Setup of a study, its measurements (their condition means) and the search box (names, lows,
    highs) of the free parameters and the strength."""
    names, lows, highs = box
    base_vals, base_eff = study.values(), S.study_effects(study)
    null = null_strength(effect, spec_for(study, {}, base_vals))
    eff_on = {**base_eff, effect: params_with(effect, null, **(effect_params or {}))}
    first = [int(np.flatnonzero(groups == g)[0]) for g in range(int(groups.max()) + 1)]
    rows = meas.rows
    cspecs = [spec_for(study, given_conditions(rows[i].conditions), base_vals, eff_on) for i in first]
    bspecs = [spec_for(study, given_conditions(rows[i].conditions), base_vals, base_eff) for i in first]
    ids, gspecs, cgroup = {}, [], []
    for sp in bspecs:
        k = ST.spec_identity(sp)
        if k not in ids:
            ids[k] = len(gspecs)
            gspecs.append(sp)
        cgroup.append(ids[k])
    mod = get_effect(effect)
    mapped = sorted(mod.base_map(eff_on[effect], cspecs[0]))
    keys = list(free) + [k for k in mapped if k not in free]
    logs, centre, scale = [], [], []
    for k in keys:
        p = study.parameters[k]
        lg = k in mapped and p.low > 0 and base_vals[k] > 0
        logs.append(lg)
        scale.append(math.log(p.high / p.low) if lg else p.high - p.low)
        centre.append((math.log(base_vals[k]) if lg else base_vals[k]) / scale[-1])
    return Setup(
        list(names), np.asarray(lows, float), np.asarray(highs, float), list(free), effect,
        dict(effect_params or {}), base_vals, base_eff, ybar, np.asarray(Smat, float), obs, grp, cspecs,
        np.array(cgroup), gspecs, keys, [k in mapped for k in keys], np.array(centre), np.array(scale),
        np.array(logs, bool), list(pred.observables),
    )  # fmt: skip


# ---- the piles: every cached pile of a base-spec group, and the effect's piles through its map ----


@dataclass
class Piles:
    z: np.ndarray  # (n, coordinates)
    Y: np.ndarray  # (n, observables) real scale
    g: np.ndarray  # (n,) base-spec group
    n_failed: int = 0
    n_mapped: int = 0  # piles of the effect read through its map


def _read_cache(folder: Path) -> list:
    out = []
    for d in sorted(Path(folder).glob("*")) if Path(folder).is_dir() else []:
        try:
            out.append(
                (json.loads((d / "spec.json").read_text()), json.loads((d / "result.json").read_text()))
            )
        except (OSError, ValueError):
            continue
    return out


def _as_base(setup: Setup, s: dict):
    """(base identity, mapped values) of a cached spec of the effect, or None where its map does not
    stand for it (other effects differ, or the map does not reproduce the contact table)."""
    eff = dict(s.get("effects") or {})
    if setup.effect not in eff:
        return None
    try:
        spec = RunSpec.from_dict(s)
    except TypeError:
        return None
    params = eff.pop(setup.effect)
    keep = set().union(*[get_effect(n).CONDITIONS for n in eff]) if eff else set()
    conds = {k: v for k, v in (s.get("conditions") or {}).items() if k in keep}
    others = [(n, c) for n, c in effect_changes(spec) if n != setup.effect]
    if not map_reproduces(setup.effect, params, spec, others):
        return None
    base = dataclasses.replace(spec, effects=eff, conditions=conds)
    mapped = get_effect(setup.effect).base_map(params, spec)
    return ST.spec_identity(base), {**spec.values, **mapped}


def collect_piles(setup: Setup, study: Study) -> Piles:
    """Every ok pile in the run cache that samples a group's base response at the study's values of the
    parameters that are not coordinates (failed ones counted)."""
    ident = {ST.spec_identity(sp): i for i, sp in enumerate(setup.group_specs)}
    fixed = {k: v for k, v in setup.base_values.items() if k not in setup.keys}
    factor = study.scaling["factor"]
    z, Y, g, failed, n_mapped = [], [], [], 0, 0
    for s, r in _read_cache(runs_dir(study)):
        if s.get("spec_version") != SPEC_VERSION:
            continue
        try:
            key = ST.spec_identity(RunSpec.from_dict(s))
        except TypeError:
            continue
        vals, through = s.get("values", {}), False
        if key not in ident:
            b = _as_base(setup, s)
            if b is None or b[0] not in ident:
                continue
            key, vals, through = b[0], b[1], True
        if not all(math.isclose(float(vals.get(k, np.nan)), v, rel_tol=1e-9) for k, v in fixed.items()):
            continue
        if r.get("status") != "ok":
            failed += 1
            continue
        o = r.get("observables", {})
        Y.append([observable_value(c, o, factor) for c in setup.observables])
        z.append(setup.coords(vals))
        g.append(ident[key])
        n_mapped += through
    q, m = len(setup.keys), len(setup.observables)
    return Piles(np.array(z, float).reshape(-1, q), np.array(Y, float).reshape(-1, m), np.array(g, int),
                 failed, n_mapped)  # fmt: skip


# ---- the joint fit: piles and measured means, the surrogate's coefficients projected out ----


def features(z: np.ndarray, mapped, cubic: bool) -> np.ndarray:
    """[1, z_i, z_i z_j (i <= j)] (+ z_k^3 of the mapped coordinates when `cubic`)."""
    z = np.atleast_2d(z)
    n, q = z.shape
    cols = [np.ones(n)] + [z[:, i] for i in range(q)]
    cols += [z[:, i] * z[:, j] for i, j in itertools.combinations_with_replacement(range(q), 2)]
    if cubic:
        cols += [z[:, i] ** 3 for i in range(q) if mapped[i]]
    return np.column_stack(cols)


@dataclass
class Joint:
    """The stacked weighted system of one round: rows of piles (1 / sigma_j) and of the whitened
    measured means; columns: the polynomial coefficients of every (group, observable)."""

    setup: Setup
    piles: Piles
    sigma: np.ndarray  # (observables,) one pile's SD about the surrogate
    sigma_dof: int
    cubic: bool
    ok: np.ndarray  # outputs with a measured mean
    Wh: np.ndarray  # whitening of the measured means' covariance
    Ap: np.ndarray
    bp: np.ndarray
    P: int  # coefficients per (group, observable)
    exclude: np.ndarray | None = None  # outputs left out (leave-one-condition-out)
    support: tuple | None = None  # per group (lows, highs) of the piles' coordinates
    margin: float = MIN_WINDOW  # how far beyond them a mapped value may go before the penalty rises

    def penalty(self, Z) -> float:
        """A steep rise where a mapped value leaves its group's piles by more than MIN_WINDOW: a
        polynomial far outside its piles could otherwise fit the means anywhere."""
        if self.support is None:
            return 0.0
        lo, hi = self.support
        g = self.setup.cond_group
        ex = np.maximum(0.0, Z - hi[g] - self.margin) + np.maximum(0.0, lo[g] - self.margin - Z)
        return float(1e4 * np.sum(ex**2))

    def _block(self, g, j):
        m = len(self.setup.observables)
        return (g * m + j) * self.P

    def mean_design(self, t) -> np.ndarray:
        st = self.setup
        Z = st.z_conditions(t)
        F = features(Z, st.mapped, self.cubic)
        m = len(st.observables)
        A = np.zeros((len(st.ybar), len(st.group_specs) * m * self.P))
        for o in range(len(st.ybar)):
            c, j = st.grp[o], st.obs[o]
            b = self._block(st.cond_group[c], j)
            A[o, b : b + self.P] = F[c]
        return A

    def solve(self, t):
        """(weighted RSS, coefficients, stacked A, stacked b) at t."""
        keep = self.ok if self.exclude is None else self.ok & ~self.exclude
        Am = self.mean_design(t)[keep]
        W = self.Wh if self.exclude is None else whitening(self.setup.S, keep)
        A = np.vstack([self.Ap, W @ Am])
        b = np.concatenate([self.bp, W @ self.setup.ybar[keep]])
        if not np.all(np.isfinite(A)):  # a mapped value the coordinates cannot hold (log of <= 0)
            return math.inf, np.zeros(A.shape[1]), A, b
        beta, *_ = np.linalg.lstsq(A, b, rcond=None)
        r = b - A @ beta
        return float(r @ r) + self.penalty(self.setup.z_conditions(t)), beta, A, b

    def rss(self, t) -> float:
        return self.solve(t)[0]


def whitening(Smat: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """V^-1/2 of the measured means' covariance (a rank-deficient one on its range)."""
    V = Smat[np.ix_(ok, ok)]
    w, U = np.linalg.eigh(0.5 * (V + V.T))
    keep = w > 1e-10 * max(w.max(), 1e-300)
    return (U[:, keep] / np.sqrt(w[keep])).T


def pile_fit(piles: Piles, setup: Setup, window: tuple | None):
    """The piles inside the window of the mapped coordinates; per (group, observable) least squares:
    whether a cubic term is wanted (F test), each observable's pooled residual SD and its dof."""
    inside = np.ones(len(piles.z), bool)
    if window is not None:
        for i in np.flatnonzero(setup.mapped):
            inside &= (piles.z[:, i] >= window[0][i]) & (piles.z[:, i] <= window[1][i])
    sub = Piles(piles.z[inside], piles.Y[inside], piles.g[inside], piles.n_failed, piles.n_mapped)
    m, G = len(setup.observables), len(setup.group_specs)
    Fq, Fc = features(sub.z, setup.mapped, False), features(sub.z, setup.mapped, True)
    k = Fc.shape[1] - Fq.shape[1]
    ss, df, cubic = np.zeros(m), np.zeros(m), False
    for g, j in itertools.product(range(G), range(m)):
        sel = (sub.g == g) & np.isfinite(sub.Y[:, j])
        distinct = len(np.unique(np.round(sub.z[sel], 9), axis=0))
        if distinct < Fq.shape[1] + 1 or sel.sum() < Fq.shape[1] + 2:
            continue
        e_q = _rss(Fq[sel], sub.Y[sel, j])
        ss[j] += e_q
        df[j] += sel.sum() - Fq.shape[1]
        d2 = sel.sum() - Fc.shape[1]
        if k and distinct >= Fc.shape[1] + 2 and d2 > 0:
            e_c = _rss(Fc[sel], sub.Y[sel, j])
            if e_c > 0 and stats.f.sf(max(e_q - e_c, 0.0) / k / (e_c / d2), k, d2) < CUBIC_P:
                cubic = True
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = np.sqrt(np.where(df > 0, ss / np.maximum(df, 1), np.nan))
    return sub, cubic, sigma, int(df.min()) if len(df) else 0


def _rss(F, y) -> float:
    c, *_ = np.linalg.lstsq(F, y, rcond=None)
    return float(np.sum((y - F @ c) ** 2))


def given_conditions(cond: dict) -> dict:
    """A row's conditions without the blank ones."""
    return {k: v for k, v in cond.items() if not (isinstance(v, float) and math.isnan(v)) and v != ""}


def observable_value(col: str, observables: dict, factor: float) -> float:
    """One measurement column's value of a pile (real scale), NaN where the pile lacks it."""
    v = observables.get(M.OBSERVABLES[col][0])
    return M.to_real(col, float(v), factor) if isinstance(v, (int, float)) else math.nan
