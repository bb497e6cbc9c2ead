"""Thornton-Ning elastic-plastic adhesive (JKR) contact in place of Hertz + SJKR."""

from __future__ import annotations

from calib.errors import UserError
from calib.model import physics
from calib.model.effects.base import Effect
from calib.model.effects.changes import Changes, ExtraProperty


def _pairs(spec, params):
    m = spec.material
    R = m["radius"]
    E_ss = physics.effective_modulus(m["E_snow"], m["nu_snow"], m["E_snow"], m["nu_snow"])
    E_sm = physics.effective_modulus(m["E_snow"], m["nu_snow"], m["E_membrane"], m["nu_membrane"])
    E_sf = physics.effective_modulus(m["E_snow"], m["nu_snow"], m["E_funnel"], m["nu_funnel"])
    W = physics.thornton_ning_surface_energy(params["gamma_J_m2"])
    W_m = W * params["gamma_membrane_ratio"]
    return (
        R,
        W,
        W_m,
        ((W, E_ss, R / 2, "snow-snow"), (W_m, E_sm, R, "snow-membrane"), (0.0, E_sf, R, "snow-funnel")),
    )


def check(params: dict, spec) -> None:
    """Refuse parameter sets LIGGGHTS would abort on ("Invalid yield stress")."""
    R, W, W_m, pairs = _pairs(spec, params)
    for w, E, Rs, name in pairs:
        if w > 0 and not physics.thornton_ning_yield_ok(w, E, Rs, R, params["yield_ratio"]):
            need = physics.thornton_ning_min_yield_ratio(w, E, Rs, R)
            raise UserError(
                f"effect thornton_ning: yield_ratio {params['yield_ratio']:g} gives no positive "
                f"yield stress for {name} (W = {w:g} J/m2); use at least {need:.3g}"
            )


def changes(params: dict, spec) -> Changes:
    check(params, spec)
    R, W, W_m, _ = _pairs(spec, params)
    # grain-grain contacts only; walls keep Hertz + SJKR. NB: the Debian LIGGGHTS 3.8 build aborts
    # ("Internal error (./src/tri_mesh_I.h:109)") at the first grain-STL contact whenever the pair
    # style is thornton_ning, whatever the wall model: the run is recorded as crashed with that reason.
    return Changes(
        set={"cohesion.snow_snow": 0.0},
        contact={"normal_model": "thornton_ning", "cohesion_model": "off", "limit_force": False},
        extra_properties=(
            ExtraProperty(
                "tn1", "surfaceEnergy", pairs={"snow_snow": W, "snow_membrane": W_m, "snow_funnel": 0.0}
            ),
            ExtraProperty(
                "tn2",
                "coefficientYieldRatio",
                types={t: params["yield_ratio"] for t in ("snow", "membrane", "funnel")},
            ),
        ),
    )


EFFECT = Effect(
    name="thornton_ning",
    params={
        "gamma_J_m2": (0.23, 0.01, 2.0, "J/m2"),
        "yield_ratio": (0.05, 0.02, 0.3, "a_y/R"),
        "gamma_membrane_ratio": (1.0, 0.0, 2.0, "-"),
    },
    strength="gamma_J_m2",
    probe=0.23,
    nested=False,  # replaces the contact law: compared by BIC, not a likelihood ratio
    explanation=(
        "contacts yield plastically and stick by JKR adhesion (Thornton-Ning) instead of "
        "elastic Hertz plus an area-proportional SJKR pull"
    ),
    changes=changes,
    check=check,
)
