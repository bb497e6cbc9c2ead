"""Structural signatures: an effect that acts by changing a base parameter per condition has its
signature by the chain rule, d y_c / d strength = (d y / d parameter at c's base spec) x (d parameter /
d strength at c), so it needs no probe piles.

The response to the base parameter comes from the piles the study has already run (its run cache: the
calibration's piles at varied parameter values), by a local quadratic regression over the window that
gives its slope the smallest standard error (the residual variance counts a window's lack of fit, so a
window too wide for a quadratic loses), plus a small replicated design (the parameter +- a step), in
rounds, where too few such piles exist or they leave the slope's sign unknown (`resolved`). The base
prediction's own piles (at exactly the calibrated values) are left out, so the signature is independent
of the residual it is tested against. Conditions that share one base spec (they differ only in a column
the base model ignores) share one derivative: the signature's shape over them is then exact and only
its scale is uncertain.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.measure import measurements as M
from calib.model.effects import get_effect, map_reproduces
from calib.sim.spec import SPEC_VERSION, RunSpec, effect_changes

MIN_PILES = 6  # fewer usable piles than this at a base spec and a small replicated design is run
RESOLVED_REL_SE = 0.5  # a slope is resolved when its SE is at most this share of its size (any observable):
# its sign is then known (|slope| >= 2 SE)
DESIGN_ROUNDS = 4  # rounds of the small design (DESIGN_REPS piles at each of its two values) at most
DESIGN_REPS = 3
WINDOWS = (0.15, 0.25, 0.4, 0.6, 1.0, math.inf)  # half-widths tried, as fractions of a parameter's range


def parameter_derivative(name: str, spec: RunSpec) -> dict:
    """d(base parameter)/d(strength) at the effect's null strength for `spec` (a spec with the effect
    switched on, so that it carries the conditions the effect reads); {} without a base_map."""
    mod = get_effect(name)
    if mod.base_map is None:
        return {}
    null = mod.null_strength(spec)
    _, lo, hi, _ = mod.PARAMS[mod.STRENGTH]
    h = 1e-4 * (hi - lo)
    params = {k: float(v[0]) for k, v in mod.PARAMS.items()}
    up = mod.base_map({**params, mod.STRENGTH: null + h}, spec)
    dn = mod.base_map({**params, mod.STRENGTH: null - h}, spec)
    return {k: (up[k] - dn[k]) / (2 * h) for k in up}


def structural_ok(name: str, spec: RunSpec) -> bool:
    """Whether the effect's map stands for it at this spec, given the other effects switched on."""
    mod = get_effect(name)
    if mod.base_map is None or name not in spec.effects:
        return False
    others = [(n, c) for n, c in effect_changes(spec) if n != name]
    for s in (mod.null_strength(spec), float(mod.PROBE)):
        params = {**spec.effects[name], mod.STRENGTH: s}
        if not map_reproduces(name, params, spec, others):
            return False
    return True


def _rest(d: dict) -> str:
    """A spec's identity apart from its parameter values and seed (what a base spec group shares)."""
    out = {k: v for k, v in d.items() if k not in ("values", "seed", "timeout_s", "study_name")}
    out["spec_version"] = d.get("spec_version", 1)
    return json.dumps(out, sort_keys=True, default=float)


def spec_identity(spec: RunSpec) -> str:
    return _rest(spec.to_dict())


@dataclass
class CachedPiles:
    """Finished piles of one base spec group: parameter values (n, d) and observables (n, m)."""

    names: list
    X: np.ndarray
    Y: np.ndarray
    n_failed: int = 0
    keys: list = field(default_factory=list)


def cached_piles(folder: Path, like: RunSpec, observables, factor: float, exclude_values=None) -> CachedPiles:
    """Every ok pile under `folder` (the run cache) whose spec equals `like` except for parameter values
    and seed; piles at exactly `exclude_values` are left out. Observables on the real scale."""
    want = spec_identity(like)
    names = sorted(like.values)
    X, Y, keys, failed = [], [], [], 0
    for d in sorted(Path(folder).glob("*")) if Path(folder).is_dir() else []:
        try:
            s = json.loads((d / "spec.json").read_text())
            r = json.loads((d / "result.json").read_text())
        except (OSError, ValueError):
            continue
        if s.get("spec_version", 1) != SPEC_VERSION or _rest(s) != want:
            continue
        vals = s.get("values", {})
        if exclude_values is not None and all(
            math.isclose(float(vals.get(k, np.nan)), float(v), rel_tol=1e-12)
            for k, v in exclude_values.items()
        ):
            continue
        if r.get("status") != "ok":
            failed += 1
            continue
        o = r.get("observables", {})
        y = []
        for col in observables:
            v = o.get(M.OBSERVABLES[col][0])
            y.append(M.to_real(col, float(v), factor) if isinstance(v, (int, float)) else np.nan)
        X.append([float(vals.get(k, np.nan)) for k in names])
        Y.append(y)
        keys.append(d.name)
    m = len(list(observables))
    return CachedPiles(
        names, np.array(X, float).reshape(-1, len(names)), np.array(Y, float).reshape(-1, m), failed, keys
    )


def local_gradient(X, Y, at, spans, target: int, min_piles: int = MIN_PILES) -> dict:
    """d Y / d X[:, target] at `at` by least squares within a window (a fraction of `spans`, every
    parameter that varies); quadratic in the target where it has 3 or more distinct values. Of the
    windows that can be fitted, the one whose slope of the first observable has the smallest standard
    error (a calibration clusters its piles near its optimum; the smallest window would fit the slope to
    them alone). Returns grad (m,), cov (m, m), n, dof, window, distinct; grad NaN if too few piles."""
    X, Y = np.atleast_2d(np.asarray(X, float)), np.atleast_2d(np.asarray(Y, float))
    m = Y.shape[1]
    out = {"grad": np.full(m, np.nan), "cov": np.full((m, m), np.nan), "n": 0, "dof": 0, "window": None}
    ok = np.all(np.isfinite(Y), axis=1) & np.all(np.isfinite(X), axis=1)
    U = (X[ok] - np.asarray(at, float)) / np.asarray(spans, float)
    Yo = Y[ok]
    out["distinct"] = int(len(np.unique(np.round(U[:, target], 9)))) if len(U) else 0
    best, seen = None, -1
    for win in WINDOWS:
        inside = np.all(np.abs(U) <= win, axis=1)
        if int(inside.sum()) == seen:
            continue  # the same piles as the narrower window: the same fit
        seen = int(inside.sum())
        fit = _window_fit(U[inside], Yo[inside], target, min_piles)
        if fit is not None and (best is None or fit["se0"] < best["se0"]):
            best = {**fit, "window": win}
    if best is None:
        return out
    span = float(np.asarray(spans, float)[target])
    out.update(
        grad=best["coef"] / span,
        cov=best["cov"] / span**2,
        n=best["n"],
        dof=best["dof"],
        window=best["window"],
        distinct=best["distinct"],
        quadratic=best["quadratic"],
        residual_sd=best["residual_sd"],
    )
    return out


def _window_fit(u, yy, target: int, min_piles: int) -> dict | None:
    """The local fit of one window in coded units: slope of the target (m,), its covariance, the first
    observable's slope SE (`se0`), n, dof; None when the window cannot be fitted."""
    vary = [j for j in range(u.shape[1]) if np.ptp(u[:, j]) > 1e-12] if len(u) else []
    if target not in vary:
        return None
    distinct = len(np.unique(np.round(u[:, target], 9)))
    cols = [np.ones(len(u))] + [u[:, j] for j in vary]
    if distinct >= 3:
        cols.append(u[:, target] ** 2)
    A = np.column_stack(cols)
    dof = len(u) - A.shape[1]
    if len(u) < min_piles or dof < 2 or np.linalg.matrix_rank(A) < A.shape[1]:
        return None
    coef, *_ = np.linalg.lstsq(A, yy, rcond=None)
    e = yy - A @ coef
    S = e.T @ e / dof
    j = 1 + vary.index(target)
    cov = np.linalg.inv(A.T @ A)[j, j] * S
    return {
        "coef": coef[j],
        "cov": cov,
        "se0": float(np.sqrt(cov[0, 0])),
        "n": int(len(u)),
        "dof": int(dof),
        "distinct": int(distinct),
        "quadratic": bool(distinct >= 3),
        "residual_sd": np.sqrt(np.diag(S)),
    }


def resolved(g: dict) -> bool:
    """Whether a local_gradient result pins the slope: finite, and for some observable its SE is at
    most RESOLVED_REL_SE of its size. An unresolved slope's sign is a coin toss, and a signature built
    on it can call a real effect "at or below its null"."""
    grad = np.asarray(g["grad"], float)
    se = np.sqrt(np.abs(np.diag(np.asarray(g["cov"], float))))
    if not np.all(np.isfinite(grad)):
        return False
    return bool(np.any(se <= RESOLVED_REL_SE * np.abs(grad)))


def chain_signature(grads: dict, groups, dmap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signature (C, m) and its SE by the chain rule: grads {group: local_gradient result} of the base
    parameter's response, groups (C,) each condition's base spec group, dmap (C,) d parameter/d strength."""
    C = len(groups)
    m = len(next(iter(grads.values()))["grad"])
    s, se = np.zeros((C, m)), np.zeros((C, m))
    for c, g in enumerate(groups):
        if dmap[c] == 0:
            continue  # the parameter does not change here: no response needed
        gr = grads[g]
        s[c] = gr["grad"] * dmap[c]
        se[c] = np.sqrt(np.diag(gr["cov"])) * abs(dmap[c])
    return s, se


def design_points(value: float, low: float, high: float, reps: int = 3) -> list[tuple[float, int]]:
    """The small replicated design of a base parameter where too few cached piles exist: value +- a
    quarter of its range (inside [low, high] where possible), `reps` replicates each: (value, replicate)."""
    h = 0.25 * (high - low)
    lo_v = value - h if value - h >= low else value + 2 * h
    return [(v, r) for v in (lo_v, value + h) for r in range(reps)]
