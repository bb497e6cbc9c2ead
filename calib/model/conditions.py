"""The condition schema: which measured conditions a row may carry, and whether the apparatus can
represent them (real scale; calib.sim.conditions maps them onto RunSpecs).

platform_diameter_mm, drop_height_mm, particle_diameter_mm shape the simulated apparatus;
temperature_c, substrate are read by effects only.
"""

from __future__ import annotations

import math

from calib.errors import UserError
from calib.model.study import Study

APPARATUS_CONDITIONS = ("platform_diameter_mm", "drop_height_mm", "particle_diameter_mm")
EFFECT_CONDITIONS = ("temperature_c", "substrate")
CONDITION_COLUMNS = APPARATUS_CONDITIONS + EFFECT_CONDITIONS


def given(v) -> bool:
    """A condition value that was given: a finite number (blank and NaN mean the study's value)."""
    return isinstance(v, (int, float)) and math.isfinite(v)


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
        col = "particle_diameter_mm" if given(cond.get("particle_diameter_mm")) else "platform_diameter_mm"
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
