"""A spread of grain sizes at the same mean grain volume."""

from __future__ import annotations

import math

from calib.model.effects.base import Effect
from calib.model.effects.changes import NONE, Changes, Sphere

_Z = (-math.sqrt(1.5), 0.0, math.sqrt(1.5))  # three equally numerous sizes with SD 1 of z


def radii(R: float, spread: float) -> list[float]:
    """Three radii R*(1 + spread*z) rescaled so their mean cube equals R**3."""
    r = [1.0 + spread * z for z in _Z]
    s = (sum(x**3 for x in r) / 3.0) ** (1.0 / 3.0)
    return [R * x / s for x in r]


def changes(params: dict, spec) -> Changes:
    """Three equally numerous sizes; the smallest sets the time step."""
    c = params["spread"]
    if c <= 0:
        return NONE
    rs = radii(spec.material["radius"], c)
    # LIGGGHTS particledistribution/discrete weights are mass fractions: equal numbers -> w ~ r^3
    w = [x**3 for x in rs]
    return Changes(grains=tuple(Sphere(radius=r, fraction=wi / sum(w)) for r, wi in zip(rs, w)))


EFFECT = Effect(
    name="polydisperse",
    params={"spread": (0.0, 0.0, 0.35, "relative SD of radius")},
    strength="spread",
    probe=0.25,
    nested=True,
    explanation=(
        "natural snow has a spread of grain sizes; small grains fill voids and large ones "
        "roll, changing packing and the slope (three sizes, same mean grain volume)"
    ),
    changes=changes,
)
