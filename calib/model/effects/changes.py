"""What an effect changes, by name: per-pair contact values, the grains, the grain-grain contact law.

Pairs are named (snow_snow, snow_membrane, snow_funnel), never positions in LIGGGHTS' per-type-pair
lists: calib.sim.spec applies the changes of every effect, then derives the run settings (time step,
step counts) from the grains they leave, and only the deck context turns names into 3x3 lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field

PAIRS = ("snow_snow", "snow_membrane", "snow_funnel")
PROPERTIES = ("restitution", "friction", "rolling", "cohesion")
TYPES = ("snow", "membrane", "funnel")  # LIGGGHTS atom types 1, 2, 3


@dataclass(frozen=True)
class Sphere:
    """One grain size: a sphere of `radius` (m) making up `fraction` of the inserted mass."""

    radius: float
    fraction: float = 1.0


@dataclass(frozen=True)
class Clump:
    """A rigid clump of overlapping spheres (x, y, z, r in m, body frame), `fraction` of the mass."""

    spheres: tuple
    fraction: float = 1.0

    @property
    def radius(self) -> float:
        """The smallest sphere: it sets the time step."""
        return min(s[3] for s in self.spheres)


@dataclass(frozen=True)
class ExtraProperty:
    """A further `fix property/global`: per pair ({pair: value}) or per type ({type: value})."""

    id: str
    name: str
    pairs: dict = field(default_factory=dict)
    types: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Changes:
    """Named changes of one effect. `set` and `scale` map "property.pair" (e.g. "cohesion.snow_membrane")
    to a value or a factor (sets first, then factors); `grains` replaces the single base sphere;
    `contact` overrides the grain-grain law (normal_model, cohesion_model, limit_force)."""

    set: dict = field(default_factory=dict)
    scale: dict = field(default_factory=dict)
    grains: tuple | None = None
    contact: dict = field(default_factory=dict)
    extra_properties: tuple = ()

    def __post_init__(self):
        for key in list(self.set) + list(self.scale):
            prop, _, pair = key.partition(".")
            if prop not in PROPERTIES or pair not in PAIRS:
                raise ValueError(
                    f"effect change {key!r}: expected property.pair with property in "
                    f"{PROPERTIES} and pair in {PAIRS}"
                )
        bad = set(self.contact) - {"normal_model", "cohesion_model", "limit_force"}
        if bad:
            raise ValueError(f"effect change: unknown contact field(s) {sorted(bad)}")


NONE = Changes()


def base_table(values: dict, material: dict) -> dict:
    """The base model's per-pair contact values, {"property.pair": value}."""
    v, m = values, material
    k = v["X0"]
    return {
        "restitution.snow_snow": v["X1"],
        "restitution.snow_membrane": v["X4"],
        "restitution.snow_funnel": m["restitution_funnel"],
        "friction.snow_snow": v["X2"],
        "friction.snow_membrane": v["X5"],
        "friction.snow_funnel": m["friction_funnel"],
        "rolling.snow_snow": v["X3"],
        "rolling.snow_membrane": v["X6"],
        "rolling.snow_funnel": m["rolling_funnel"],
        "cohesion.snow_snow": k,
        "cohesion.snow_membrane": k * m["membrane_cohesion_ratio"],
        "cohesion.snow_funnel": 0.0,
    }


def apply_table(table: dict, changes: Changes) -> dict:
    """The table after one effect's sets, then its factors."""
    out = dict(table)
    out.update(changes.set)
    for key, f in changes.scale.items():
        out[key] = out[key] * f
    return out
