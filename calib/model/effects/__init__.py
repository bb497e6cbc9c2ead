"""Catalogue of physical effects a study can switch on: each a plugin module in this package.

An effect module defines EFFECT = Effect(...) (calib.model.effects.base): its name, parameters
{param: (default, low, high, unit)}, strength, probe, explanation, nested flag, the measured conditions
it reads, and changes(params, spec) -> Changes (calib.model.effects.changes: named per-pair values,
grains, contact law). calib.sim.spec applies every effect's changes and then derives the run settings.
To add an effect: write the module, add it to _MODULES below.
"""

from __future__ import annotations

import importlib
import math

from calib.errors import UserError
from calib.model.effects.base import Effect
from calib.model.effects.changes import NONE, Changes, Clump, ExtraProperty, Sphere, apply_table, base_table

_MODULES = ("sintering", "polydisperse", "clumps", "membrane_adhesion", "thornton_ning")
REGISTRY: dict[str, Effect] = {
    m: importlib.import_module(f"calib.model.effects.{m}").EFFECT for m in _MODULES
}
CATALOGUE: tuple[str, ...] = tuple(REGISTRY)

__all__ = [
    "CATALOGUE",
    "REGISTRY",
    "Changes",
    "Clump",
    "Effect",
    "ExtraProperty",
    "NONE",
    "Sphere",
    "describe",
    "get_effect",
    "map_reproduces",
    "null_strength",
    "parse_effect_option",
    "params_with",
    "validate_params",
]


def get_effect(name: str) -> Effect:
    """The registered Effect `name` (dashes become underscores)."""
    key = name.replace("-", "_")
    if key not in REGISTRY:
        raise UserError(
            f"effect {name!r}: unknown (known: {', '.join(CATALOGUE) or 'none yet'}); see `snowcal effects`"
        )
    return REGISTRY[key]


def null_strength(name: str, spec=None) -> float:
    """The strength at which the effect reproduces the base model (nested effects only)."""
    return get_effect(name).null_strength(spec)


def params_with(name: str, strength: float | None = None, **others) -> dict:
    """Full parameter dict of an effect: defaults, then `others`, then the strength."""
    mod = get_effect(name)
    out = {k: float(v[0]) for k, v in mod.PARAMS.items()}
    for k, v in others.items():
        if k not in mod.PARAMS:
            raise UserError(f"effect {name}: unknown parameter {k!r} (known: {', '.join(mod.PARAMS)})")
        out[k] = float(v)
    if strength is not None:
        out[mod.STRENGTH] = float(strength)
    return out


def validate_params(name: str, params: dict, spec=None) -> dict:
    """Check names and ranges of an effect's parameters; UserError naming the bad one."""
    mod = get_effect(name)
    out = {}
    for k, v in params.items():
        if k not in mod.PARAMS:
            raise UserError(f"effect {name}: unknown parameter {k!r} (known: {', '.join(mod.PARAMS)})")
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise UserError(f"effect {name}: parameter {k}={v!r} is not a number") from None
        if not math.isfinite(v):
            raise UserError(f"effect {name}: parameter {k} must be finite")
        _, lo, hi, unit = mod.PARAMS[k]
        if not lo <= v <= hi:
            raise UserError(f"effect {name}: parameter {k}={v:g} {unit} lies outside [{lo:g}, {hi:g}]")
        out[k] = v
    full = params_with(name, **out)
    if spec is not None:
        mod.check(full, spec)
    return full


def parse_effect_option(text: str) -> tuple[str, dict]:
    """`NAME=strength` or `NAME:param=v,param=v` (CLI) -> (name, full params)."""
    name, sep, rest = text.partition("=") if ":" not in text else text.partition(":")
    name = name.strip()
    mod = get_effect(name)
    if not sep:
        return mod.NAME, params_with(mod.NAME)
    if ":" in text:
        kv = {}
        for item in rest.split(","):
            k, s2, v = item.partition("=")
            if not s2:
                raise UserError(f"--effect {text}: expected NAME:param=value,...")
            kv[k.strip()] = v
        return mod.NAME, validate_params(mod.NAME, kv)
    return mod.NAME, validate_params(mod.NAME, {mod.STRENGTH: rest})


def map_reproduces(name: str, params: dict, spec, others=(), rel: float = 1e-9) -> bool:
    """Whether effect `name`'s base_map stands for it at `spec`: the contact table after `others`
    ((name, Changes) of the effects switched on with it, in order) and its changes equals the table after
    `others` at the mapped base values, and it changes no grains, contact law or extra property."""
    mod = get_effect(name)
    if mod.base_map is None:
        return False
    ch = mod.changes(params, spec)
    if ch.grains is not None or ch.contact or ch.extra_properties:
        return False
    mapped = {**spec.values, **mod.base_map(params, spec)}
    a, b = base_table(spec.values, spec.material), base_table(mapped, spec.material)
    for _, c in others:
        a, b = apply_table(a, c), apply_table(b, c)
    a = apply_table(a, ch)
    return all(math.isclose(a[k], b[k], rel_tol=rel, abs_tol=1e-12) for k in a)


def describe() -> list[dict]:
    """One row per catalogued effect (for `snowcal effects`)."""
    rows = []
    for name in CATALOGUE:
        m = get_effect(name)
        rows.append(
            {
                "name": m.NAME,
                "nested": bool(m.NESTED),
                "strength": m.STRENGTH,
                "params": {
                    k: {"default": v[0], "low": v[1], "high": v[2], "unit": v[3]} for k, v in m.PARAMS.items()
                },
                "conditions": list(m.CONDITIONS),
                "explanation": m.EXPLANATION,
            }
        )
    return rows
