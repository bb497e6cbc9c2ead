"""Snow-membrane cohesion set independently of snow-snow cohesion."""

from __future__ import annotations

from calib.model.effects.base import Effect
from calib.model.effects.changes import Changes


def null_strength(spec) -> float:
    """The base model's snow-membrane cohesion: k_snow * cohesion_ratio."""
    if spec is None:
        return 0.0
    return spec.values["X0"] * spec.material["membrane_cohesion_ratio"]


def changes(params: dict, spec) -> Changes:
    return Changes(set={"cohesion.snow_membrane": params["k_membrane_J_m3"]})


EFFECT = Effect(
    name="membrane_adhesion",
    params={"k_membrane_J_m3": (1.0e5, 0.0, 6.0e5, "J/m3")},
    strength="k_membrane_J_m3",
    probe=3.0e5,
    nested=True,
    conditions=("substrate",),
    bounded=False,  # two-sided: the platform may hold grains more or less than k x ratio
    explanation=(
        "grains stick to the platform with their own SJKR energy density, not a fixed ratio of "
        "snow-snow cohesion (ice adhesion to PVC differs from ice-ice bonding)"
    ),
    changes=changes,
    null=null_strength,
)
