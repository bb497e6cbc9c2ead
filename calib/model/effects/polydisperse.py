"""A spread of grain sizes at the same mean grain volume."""

from __future__ import annotations

import math

from calib.model.study import next_prime

NAME = "polydisperse"
PARAMS = {"spread": (0.0, 0.0, 0.35, "relative SD of radius")}
STRENGTH = "spread"
PROBE = 0.25
NESTED = True
CONDITIONS = ()
EXPLANATION = ("natural snow has a spread of grain sizes; small grains fill voids and large ones "
               "roll, changing packing and the slope (three sizes, same mean grain volume)")

_Z = (-math.sqrt(1.5), 0.0, math.sqrt(1.5))  # three equally numerous sizes with SD 1 of z


def radii(R: float, spread: float) -> list[float]:
    """Three radii R*(1 + spread*z) rescaled so their mean cube equals R**3."""
    r = [1.0 + spread * z for z in _Z]
    s = (sum(x**3 for x in r) / 3.0) ** (1.0 / 3.0)
    return [R * x / s for x in r]


def apply(ctx: dict, params: dict, spec) -> None:
    c = params["spread"]
    if c <= 0:
        return
    base = ctx["particle_templates"][0]
    rs = radii(base["radius"], c)
    # LIGGGHTS particledistribution/discrete weights are mass fractions: equal numbers -> w ~ r^3
    w = [x**3 for x in rs]
    tot = sum(w)
    used = {ctx["distribution_seed"], ctx["insertion_seed"]}
    seed = base["seed"]
    temps = []
    for i, (r, wi) in enumerate(zip(rs, w)):
        if i:
            seed = next_prime(seed)
            while seed in used:
                seed = next_prime(seed)
        used.add(seed)
        temps.append({"kind": "sphere", "id": f"pts{i + 1}", "seed": seed, "density": base["density"],
                      "radius": r, "fraction": wi / tot})
    ctx["particle_templates"] = temps
    # the largest grain sets the fill spacing and the time step needs the smallest
    ctx["dt"] = ctx["dt"] * min(rs) / base["radius"]
