"""Temperature-dependent cohesion: sintering necks grow faster near the melting point."""

from __future__ import annotations

import math

NAME = "sintering"
PARAMS = {
    "slope_per_C": (0.0, 0.0, 0.3, "1/degC"),
    "T_ref_C": (-10.0, -40.0, 0.0, "degC"),
}
STRENGTH = "slope_per_C"
PROBE = 0.04
NESTED = True
CONDITIONS = ("temperature_c",)
EXPLANATION = ("snow-snow cohesion k grows towards 0 degC as sintering necks form: "
               "k(T) = k * exp(slope * (T - T_ref)) (and the snow-membrane pair with it)")


def factor(params: dict, temperature_c: float | None) -> float:
    if temperature_c is None or not math.isfinite(temperature_c):
        return 1.0
    return math.exp(params["slope_per_C"] * (temperature_c - params["T_ref_C"]))


def apply(ctx: dict, params: dict, spec) -> None:
    f = factor(params, spec.conditions.get("temperature_c"))
    # types 1 snow, 2 membrane, 3 funnel: every pair involving snow cohesion scales
    for i in (0, 1, 3):
        ctx["cohesion"][i] = ctx["cohesion"][i] * f
