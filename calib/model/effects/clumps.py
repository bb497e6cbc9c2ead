"""Non-spherical grains: two-sphere clumps (LIGGGHTS multisphere) of the same volume."""

from __future__ import annotations

import math

from calib.model.effects.base import Effect
from calib.model.effects.changes import NONE, Changes, Clump


def union_volume(r: float, s: float) -> float:
    """Volume of two spheres of radius r whose centres are s apart (their lens counted once)."""
    lens = math.pi * (4 * r + s) * (2 * r - s) ** 2 / 12.0 if s < 2 * r else 0.0
    return 2 * 4.0 / 3.0 * math.pi * r**3 - lens


def geometry(R: float, aspect: float) -> tuple[float, float]:
    """(sphere radius r, centre distance s) of a clump with length/width = aspect, volume of radius R."""
    target = 4.0 / 3.0 * math.pi * R**3
    lo, hi = 0.3 * R, R
    for _ in range(80):
        r = 0.5 * (lo + hi)
        if union_volume(r, 2 * r * (aspect - 1)) > target:
            hi = r
        else:
            lo = r
    r = 0.5 * (lo + hi)
    return r, 2 * r * (aspect - 1)


def changes(params: dict, spec) -> Changes:
    """One two-sphere clump of the base grain's volume; its smaller spheres set the time step."""
    a = params["aspect"]
    if a <= 1.0 + 1e-9:
        return NONE
    r, s = geometry(spec.material["radius"], a)
    return Changes(grains=(Clump(spheres=((-s / 2, 0.0, 0.0, r), (s / 2, 0.0, 0.0, r))),))


EFFECT = Effect(
    name="clumps",
    params={"aspect": (1.0, 1.0, 1.8, "length/width")},
    strength="aspect",
    probe=1.5,
    nested=True,  # approximately: aspect 1 is one sphere, but integrated as a rigid clump
    explanation=(
        "elongated grains interlock and resist rolling, steepening piles beyond what rolling "
        "friction on spheres gives (two overlapping spheres, aspect = length/width)"
    ),
    changes=changes,
    null=lambda spec: 1.0,
)
