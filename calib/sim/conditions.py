"""Map measured conditions (real-scale, one CSV row) onto RunSpecs of the simulated apparatus.

platform_diameter_mm, drop_height_mm -> apparatus overrides (simulated = real x study scaling factor);
particle_diameter_mm -> grain radius (calib.sim.spec.make_spec derives time step and counts from it);
temperature_c, substrate -> spec.conditions, read by effects only (a spec carries only the conditions
its effects use, so base-model runs at conditions that differ only in temperature share one cache entry).
The condition schema and its checks are calib.model.conditions.
"""

from __future__ import annotations

import math

from calib.model.conditions import check_conditions, given
from calib.model.effects import get_effect
from calib.model.study import Study
from calib.sim.spec import RunSpec, make_spec


def apparatus_overrides(study: Study, cond: dict) -> dict:
    f = study.scaling["factor"]
    out = {}
    if given(cond.get("platform_diameter_mm")):
        out["platform_diameter"] = cond["platform_diameter_mm"] / 1000.0 * f
    if given(cond.get("drop_height_mm")):
        out["outlet_height"] = cond["drop_height_mm"] / 1000.0 * f
    return out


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
    if given(cond.get("particle_diameter_mm")):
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
