"""Map measured conditions (real-scale, one CSV row) onto RunSpecs of the simulated apparatus.

platform_diameter_mm, drop_height_mm -> apparatus overrides (simulated = real x study scaling factor);
particle_diameter_mm -> grain radius (calib.sim.spec.make_spec derives time step and counts from it);
temperature_c, substrate -> spec.conditions, read by effects only (a spec carries only the conditions
its effects use, so base-model runs at conditions that differ only in temperature share one cache entry).
"""

from __future__ import annotations

import math

from calib.errors import UserError
from calib.model.effects import get_effect
from calib.model.study import Study
from calib.sim.spec import RunSpec, make_spec

APPARATUS_CONDITIONS = ("platform_diameter_mm", "drop_height_mm", "particle_diameter_mm")
EFFECT_CONDITIONS = ("temperature_c", "substrate")
CONDITION_COLUMNS = APPARATUS_CONDITIONS + EFFECT_CONDITIONS


def study_conditions(study: Study) -> dict:
    """The conditions the study itself describes (real scale)."""
    return {
        "platform_diameter_mm": study.apparatus["platform_diameter"] * 1000.0,
        "drop_height_mm": study.apparatus["outlet_height"] * 1000.0,
        "particle_diameter_mm": study.snow["grain_diameter"] * 1000.0,
        "temperature_c": math.nan,
        "substrate": "",
    }


def check_conditions(study: Study, cond: dict, where: str = "conditions") -> None:
    """UserError if the simulated apparatus cannot represent these conditions."""
    f = study.scaling["factor"]
    full = {**study_conditions(study), **{k: v for k, v in cond.items() if v is not None}}
    for key in APPARATUS_CONDITIONS:
        v = full[key]
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise UserError(f"{where} {key}: must be a positive number, got {v!r}")
    d = full["particle_diameter_mm"] * f
    plat = full["platform_diameter_mm"] * f
    outlet = study.apparatus["funnel_outlet_diameter"] * 1000.0 * f
    if plat / d < 5:
        col = "particle_diameter_mm" if _given(cond.get("particle_diameter_mm")) else "platform_diameter_mm"
        raise UserError(
            f"{where} {col}: a {full['platform_diameter_mm']:g} mm platform is only "
            f"{plat / d:.1f} grains of {full['particle_diameter_mm']:g} mm wide (needs 5); "
            "the apparatus cannot represent it"
        )
    if outlet / d < 4:
        raise UserError(
            f"{where} particle_diameter_mm: {full['particle_diameter_mm']:g} mm grains leave the "
            f"funnel outlet only {outlet / d:.1f} grains wide (needs 4)"
        )
    top = study.apparatus["funnel_top_diameter"] * 1000.0
    if full["platform_diameter_mm"] > 4 * top:
        raise UserError(
            f"{where} platform_diameter_mm: {full['platform_diameter_mm']:g} mm is more than 4x "
            f"the funnel top ({top:g} mm); the simulated box is sized for the study's funnel"
        )
    if full["drop_height_mm"] < full["particle_diameter_mm"]:
        raise UserError(f"{where} drop_height_mm: {full['drop_height_mm']:g} mm is below one grain diameter")
    t = full.get("temperature_c")
    if isinstance(t, (int, float)) and math.isfinite(t) and not -60.0 <= t <= 0.0:
        raise UserError(f"{where} temperature_c: {t:g} degC is outside the dry-snow range [-60, 0]")


def apparatus_overrides(study: Study, cond: dict) -> dict:
    f = study.scaling["factor"]
    out = {}
    if _given(cond.get("platform_diameter_mm")):
        out["platform_diameter"] = cond["platform_diameter_mm"] / 1000.0 * f
    if _given(cond.get("drop_height_mm")):
        out["outlet_height"] = cond["drop_height_mm"] / 1000.0 * f
    return out


def _given(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def spec_for(
    study: Study,
    cond: dict,
    overrides: dict | None = None,
    effects: dict | None = None,
    replicate: int = 0,
    seed: int | None = None,
    where: str = "conditions",
) -> RunSpec:
    """The RunSpec of one measured condition with parameter overrides and effects. Seeds follow the
    replicate rule: replicate r shares its seeds across parameter sets and effects (common random
    numbers for the probe pairs of calib.validate.signatures)."""
    check_conditions(study, cond, where)
    effects = dict(effects or {})
    used: dict = {}
    for name in effects:
        for key in get_effect(name).CONDITIONS:
            v = cond.get(key)
            if v is not None and not (isinstance(v, float) and math.isnan(v)) and v != "":
                used[key] = v
    radius = None
    if _given(cond.get("particle_diameter_mm")):
        radius = cond["particle_diameter_mm"] / 1000.0 * study.scaling["factor"] / 2.0
    return make_spec(
        study,
        overrides,
        seed=seed,
        replicate=replicate,
        effects=effects,
        apparatus_overrides=apparatus_overrides(study, cond),
        conditions=used,
        radius=radius,
        seed_rule="replicate",
    )
