"""Non-spherical grains: two-sphere clumps (LIGGGHTS multisphere) of the same volume."""

from __future__ import annotations

import math

NAME = "clumps"
PARAMS = {"aspect": (1.0, 1.0, 1.8, "length/width")}
STRENGTH = "aspect"
PROBE = 1.5
NESTED = True  # approximately: aspect 1 is one sphere, but integrated as a rigid clump
CONDITIONS = ()
EXPLANATION = ("elongated grains interlock and resist rolling, steepening piles beyond what rolling "
               "friction on spheres gives (two overlapping spheres, aspect = length/width)")


def null_strength(spec) -> float:
    return 1.0


def _union_volume(r: float, s: float) -> float:
    lens = math.pi * (4 * r + s) * (2 * r - s) ** 2 / 12.0 if s < 2 * r else 0.0
    return 2 * 4.0 / 3.0 * math.pi * r**3 - lens


def geometry(R: float, aspect: float) -> tuple[float, float]:
    """(sphere radius r, centre distance s) of a clump with length/width = aspect, volume of radius R."""
    target = 4.0 / 3.0 * math.pi * R**3
    lo, hi = 0.3 * R, R
    for _ in range(80):
        r = 0.5 * (lo + hi)
        if _union_volume(r, 2 * r * (aspect - 1)) > target:
            hi = r
        else:
            lo = r
    r = 0.5 * (lo + hi)
    return r, 2 * r * (aspect - 1)


def apply(ctx: dict, params: dict, spec) -> None:
    a = params["aspect"]
    if a <= 1.0 + 1e-9:
        return
    base = ctx["particle_templates"][0]
    r, s = geometry(base["radius"], a)
    ctx["particle_templates"] = [{
        "kind": "multisphere", "id": "pts1", "seed": base["seed"], "density": base["density"],
        "spheres": [[-s / 2, 0.0, 0.0, r], [s / 2, 0.0, 0.0, r]], "fraction": 1.0}]
    ctx["multisphere"] = True
    ctx["dt"] = ctx["dt"] * r / base["radius"]
