"""Temperature-dependent cohesion: sintering necks grow faster near the melting point."""

from __future__ import annotations

import math

from calib.model.effects.base import Effect
from calib.model.effects.changes import Changes


def factor(params: dict, temperature_c: float | None) -> float:
    if temperature_c is None or not math.isfinite(temperature_c):
        return 1.0
    return math.exp(params["slope_per_C"] * (temperature_c - params["T_ref_C"]))


def changes(params: dict, spec) -> Changes:
    f = factor(params, spec.conditions.get("temperature_c"))
    # every pair with snow cohesion scales (the funnel has none)
    return Changes(scale={"cohesion.snow_snow": f, "cohesion.snow_membrane": f})


def base_map(params: dict, spec) -> dict:
    """Scaling both snow pairs' cohesion by f is the base model at cohesion X0 f (the membrane pair is
    X0 x its ratio in the base model)."""
    return {"X0": spec.values["X0"] * factor(params, spec.conditions.get("temperature_c"))}


EFFECT = Effect(
    name="sintering",
    params={"slope_per_C": (0.0, 0.0, 0.3, "1/degC"), "T_ref_C": (-10.0, -40.0, 0.0, "degC")},
    strength="slope_per_C",
    probe=0.04,
    nested=True,
    conditions=("temperature_c",),
    explanation=(
        "snow-snow cohesion k grows towards 0 degC as sintering necks form: "
        "k(T) = k * exp(slope * (T - T_ref)) (and the snow-membrane pair with it)"
    ),
    changes=changes,
    base_map=base_map,
)
