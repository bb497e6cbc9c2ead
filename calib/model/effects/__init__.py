"""Catalogue of physical effects a study can switch on: each a plugin module in this package.

An effect module defines
  NAME         the catalogue name
  PARAMS       {param: (default, low, high, unit)}
  STRENGTH     the parameter that measures how strong the effect is (diagnose fits it)
  PROBE        a strength value large enough to see in a pile but inside [low, high]
  EXPLANATION  one line of physics
  NESTED       True if some strength reproduces the model without the effect (the null)
  CONDITIONS   measured conditions the effect reads from spec.conditions (e.g. temperature_c)
  apply(ctx, params, spec)   edit the Jinja deck context in place
and optionally null_strength(spec) (default 0.0) and check(params, spec) (raise UserError).
"""

from __future__ import annotations

import importlib
import math

from calib.errors import UserError

CATALOGUE: tuple[str, ...] = ("sintering", "polydisperse", "clumps", "membrane_adhesion", "thornton_ning")


def get_effect(name: str):
    """The effect module `calib.effects.<name>` (dashes become underscores)."""
    key = name.replace("-", "_")
    if key not in CATALOGUE:
        raise UserError(f"effect {name!r}: unknown (known: {', '.join(CATALOGUE) or 'none yet'}); "
                        "see `snowcal effects`")
    return importlib.import_module(f"calib.model.effects.{key}")


def null_strength(name: str, spec=None) -> float:
    """The strength at which the effect reproduces the base model (nested effects only)."""
    mod = get_effect(name)
    fn = getattr(mod, "null_strength", None)
    return float(fn(spec)) if fn is not None else 0.0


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
    check = getattr(mod, "check", None)
    if check is not None and spec is not None:
        check(full, spec)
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


def describe() -> list[dict]:
    """One row per catalogued effect (for `snowcal effects`)."""
    rows = []
    for name in CATALOGUE:
        m = get_effect(name)
        rows.append({"name": m.NAME, "nested": bool(m.NESTED), "strength": m.STRENGTH,
                     "params": {k: {"default": v[0], "low": v[1], "high": v[2], "unit": v[3]}
                                for k, v in m.PARAMS.items()},
                     "conditions": list(getattr(m, "CONDITIONS", ())), "explanation": m.EXPLANATION})
    return rows
