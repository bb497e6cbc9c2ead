"""Snow-membrane cohesion set independently of snow-snow cohesion."""

from __future__ import annotations

NAME = "membrane_adhesion"
PARAMS = {"k_membrane_J_m3": (1.0e5, 0.0, 6.0e5, "J/m3")}
STRENGTH = "k_membrane_J_m3"
PROBE = 3.0e5
NESTED = True
BOUNDED = False               # two-sided: the platform may hold grains more or less than k x ratio
CONDITIONS = ("substrate",)
EXPLANATION = ("grains stick to the platform with their own SJKR energy density, not a fixed ratio of "
               "snow-snow cohesion (ice adhesion to PVC differs from ice-ice bonding)")


def null_strength(spec) -> float:
    """The base model's snow-membrane cohesion: k_snow * cohesion_ratio."""
    if spec is None:
        return 0.0
    return spec.values["X0"] * spec.material["membrane_cohesion_ratio"]


def apply(ctx: dict, params: dict, spec) -> None:
    k = params["k_membrane_J_m3"]
    ctx["cohesion"][1] = k  # (1, 2)
    ctx["cohesion"][3] = k  # (2, 1)
