"""A RunSpec: every number that determines one LIGGGHTS pile, resolved from a study. Its hash keys the cache.

make_spec is the one owner of the derived run settings: it applies the condition (grain radius,
apparatus) and every effect's named changes first, then sets the time step from the smallest sphere
those leave, the step counts from the study's times in seconds, and the grain count; and refuses
settings a run could not honour (UserError naming the field and the fix) before anything runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

from calib.errors import UserError
from calib.model import physics
from calib.model.effects import Changes, Clump, Sphere, get_effect
from calib.model.effects.changes import PAIRS, TYPES, apply_table, base_table
from calib.model.seeds import design_seed, next_prime, replicate_seed, seed_triplet
from calib.model.study import DT_FRACTION_LIMIT, PARAM_KEYS, Study, check_realised_restitution
from calib.sim.geometry import REFERENCE_SEGMENTS

REFERENCE_SKIN = 0.5  # grain diameters: the deck's neighbour skin before [numerics]
SPEC_VERSION = 2  # 2: settings derived after every effect; design-rule seeds
SEED_RULES = ("design", "replicate")
GRAVITY = 9.81


@dataclass(frozen=True)
class RunSpec:
    """Plain numbers (SI) for one pile; `effects` are extra physics switched on (name -> parameters)."""

    study_name: str
    values: dict
    seed: int
    np: int
    material: dict
    apparatus: dict
    sim: dict
    effects: dict = field(default_factory=dict)
    conditions: dict = field(default_factory=dict)
    timeout_s: float = 1800.0

    def key_payload(self) -> dict:
        """What determines the result: everything except the timeout."""
        d = asdict(self)
        d.pop("timeout_s")
        d.pop("study_name")
        d["spec_version"] = SPEC_VERSION
        return d

    def key(self, build: str, deck_digest: str) -> str:
        """Cache key: this spec, the LIGGGHTS build and the digest of the deck it renders to."""
        payload = json.dumps(
            {"spec": self.key_payload(), "build": build, "template": deck_digest},
            sort_keys=True,
            default=float,
        )
        return hashlib.sha256(payload.encode()).hexdigest()[:20]

    def to_dict(self) -> dict:
        """spec.json: every field plus the spec_version it was made under (1 when absent)."""
        return {**asdict(self), "spec_version": SPEC_VERSION}

    @classmethod
    def from_dict(cls, d: dict) -> RunSpec:
        return cls(**{k: v for k, v in d.items() if k != "spec_version"})

    def fill_fall_time_s(self) -> float:
        """Free-fall time from the top of the fill region onto the closed outlet (a lower bound of a fill)."""
        h = fill_region(self)["zhi"] - self.apparatus["outlet_height"]
        return math.sqrt(2 * max(h, 0.0) / GRAVITY)


def make_spec(
    study: Study,
    overrides: dict | None = None,
    seed: int | None = None,
    replicate: int = 0,
    effects: dict | None = None,
    apparatus_overrides: dict | None = None,
    np_override: int | None = None,
    conditions: dict | None = None,
    radius: float | None = None,
    seed_rule: str = "design",
) -> RunSpec:
    """Resolve a study, parameter overrides, a condition (apparatus, grain `radius` in m) and effects
    into a RunSpec with its derived run settings. seed: base prime (default the study's); seed_rule
    "design" gives every parameter set and replicate its own seed, "replicate" shares seeds across
    parameter sets (calib.model.seeds)."""
    values = study.values(overrides)
    base = study.simulation["seed"] if seed is None else seed
    vals = {k: float(values[k]) for k in PARAM_KEYS}
    if seed_rule == "design":
        run_seed = design_seed(base, vals, replicate)
    elif seed_rule == "replicate":
        run_seed = replicate_seed(base, replicate)
    else:
        raise ValueError(f"seed_rule {seed_rule!r}: expected one of {SEED_RULES}")
    s = study.snow
    app = {k: study.sim_length(k) for k in study.apparatus}
    app.update(apparatus_overrides or {})
    sim = study.simulation
    material = {
        "density": study.particle_density,
        "radius": study.grain_diameter / 2.0 if radius is None else float(radius),
        "E_snow": physics.youngs_modulus(s["shear_modulus"], s["poisson"]),
        "nu_snow": s["poisson"],
        "E_membrane": study.membrane["youngs_modulus"],
        "nu_membrane": study.membrane["poisson"],
        "membrane_cohesion_ratio": study.membrane["cohesion_ratio"],
        "E_funnel": study.funnel_wall["youngs_modulus"],
        "nu_funnel": study.funnel_wall["poisson"],
        "restitution_funnel": study.funnel_wall["restitution"],
        "friction_funnel": study.funnel_wall["friction"],
        "rolling_funnel": study.funnel_wall["rolling_friction"],
    }
    if study.contact["restitution"] != physics.DEFAULT_RESTITUTION_MEANING:
        # only a non-default meaning enters the material (and so the cache key): recorded runs keep theirs
        material["restitution_meaning"] = study.contact["restitution"]
        for k in ("X1", "X4"):
            check_realised_restitution(vals[k], f"parameter {k} ({study.parameters[k].name})")
    pre = RunSpec(
        study_name=study.name,
        values=vals,
        seed=run_seed,
        np=np_override or sim["mpi_processes"],
        material=material,
        apparatus=app,
        sim={},
        effects={**study.effects, **(effects or {})},
        conditions=dict(conditions or {}),
        timeout_s=sim["timeout_s"],
    )
    spec = dataclasses.replace(pre, sim=derived_settings(study, pre))
    check_settings(study, spec)
    return spec


def effect_changes(spec: RunSpec) -> list[tuple[str, Changes]]:
    """Every switched-on effect's named changes, in the study's order."""
    return [(name, get_effect(name).changes(params, spec)) for name, params in spec.effects.items()]


def grains(spec: RunSpec) -> tuple:
    """The grain templates after the effects (one base sphere if none replaces it)."""
    replaced = [(n, c.grains) for n, c in effect_changes(spec) if c.grains is not None]
    if len(replaced) > 1:
        raise UserError(
            f"effects {' and '.join(n for n, _ in replaced)}: both replace the grains; "
            "switch on one of them ([effects] of the study or --effect)"
        )
    return replaced[0][1] if replaced else (Sphere(radius=spec.material["radius"]),)


def derived_settings(study: Study, spec: RunSpec) -> dict:
    """Time step, step counts and grain count of a spec whose material, apparatus and effects are set.

    The time step is the study's Rayleigh fraction of the smallest sphere any effect leaves (never above
    the study's own step); every count is the study's time in seconds over that step, so fill time, check
    interval and cap are the same seconds whatever the effect."""
    sim = study.simulation
    r_min = min(g.radius for g in grains(spec))
    if not r_min > 0:
        raise UserError("[effects]: an effect leaves spheres of no size; check its parameters")
    dt = study.timestep * min(1.0, r_min / (study.grain_diameter / 2.0))
    d = 2 * spec.material["radius"]
    if sim["n_grains"] == "auto":
        n = physics.grains_needed(spec.apparatus["platform_diameter"], d, sim["steepest_angle_deg"])
    else:
        n = study.n_grains
    skin = study.numerics["neighbor_skin_diameters"]
    sides = study.numerics["wall_segments"]
    return {
        # the neighbour skin and the wall polygons enter only when not the reference: recorded runs keep keys
        **({"skin_diameters": skin} if skin != REFERENCE_SKIN else {}),
        **({"wall_segments": sides} if sides != REFERENCE_SEGMENTS else {}),
        "dt": dt,
        "min_radius": r_min,
        "dt_fraction_max": max(0.3, sim["timestep_fraction"] * 1.01),
        "n_grains": n,
        "fill_steps": _steps(sim["fill_time_s"], dt),
        "chunk_steps": _steps(sim["check_interval_s"], dt),
        "min_steps": _steps(sim["min_time_s"], dt),
        "max_steps": _steps(sim["max_time_s"], dt),
        "stop_mean_speed": sim["stop_mean_speed"],
        "stop_max_speed": sim["stop_max_speed"],
        "clogged_fraction": sim["clogged_fraction"],
        "runoff_fraction": sim["runoff_fraction"],
    }


def rayleigh_step(spec: RunSpec, radius: float) -> float:
    """Rayleigh time step of a snow sphere of `radius` with this spec's material."""
    m = spec.material
    G = m["E_snow"] / (2 * (1 + m["nu_snow"]))
    return physics.rayleigh_timestep(radius, G, m["nu_snow"], m["density"])


def fill_region(spec: RunSpec) -> dict:
    """The cylinder above the funnel the grains are packed into (m): radius, zlo, zhi."""
    a = spec.apparatus
    d = 2 * spec.material["radius"]
    r_top = a["funnel_top_diameter"] / 2
    fill_r = r_top - 1.5 * d
    grain_vol = math.pi * d**3 / 6
    fill_h = max(3 * d, spec.sim["n_grains"] * grain_vol / (0.25 * math.pi * fill_r**2))
    fill_lo = a["outlet_height"] + a["funnel_height"] + d
    return {"radius": fill_r, "zlo": fill_lo, "zhi": fill_lo + fill_h}


def check_settings(study: Study, spec: RunSpec) -> None:
    """Refuse derived settings a run could not honour, naming the study field and the fix."""
    sim = spec.sim
    limit = DT_FRACTION_LIMIT * rayleigh_step(spec, sim["min_radius"])
    if sim["dt"] > limit * (1 + 1e-9):
        raise UserError(
            f"[simulation] timestep_fraction: the time step {sim['dt']:.3g} s is above "
            f"{DT_FRACTION_LIMIT:g} of the Rayleigh step of the smallest sphere "
            f"({sim['min_radius'] * 1000:.3g} mm) after the effects; lower timestep_fraction"
        )
    fall = spec.fill_fall_time_s()
    if study.simulation["fill_time_s"] < fall:
        t = study.simulation["fill_time_s"]
        raise UserError(
            f"[simulation] fill_time_s: {t:g} s is shorter than the "
            f"{fall:.3g} s the top grains of the fill need to fall onto the closed outlet; "
            f"raise fill_time_s to at least {math.ceil(fall * 1.5 * 100) / 100:g}"
        )


def _steps(t: float, dt: float) -> int:
    return max(1, int(math.ceil(t / dt)))


def _pair_list(table: dict, prop: str, wall_wall: float) -> list[float]:
    """LIGGGHTS' 3x3 per-type-pair list (types 1 snow, 2 membrane, 3 funnel) of one named property;
    wall-wall pairs never touch but must be set."""
    ss, sm, sf = (table[f"{prop}.{p}"] for p in PAIRS)
    return [ss, sm, sf, sm, wall_wall, wall_wall, sf, wall_wall, wall_wall]


def _extra(prop) -> dict:
    if prop.pairs:
        v = {p: prop.pairs.get(p, 0.0) for p in PAIRS}
        return {
            "id": prop.id,
            "name": prop.name,
            "kind": "peratomtypepair",
            "values": [
                v["snow_snow"],
                v["snow_membrane"],
                v["snow_funnel"],
                v["snow_membrane"],
                0.0,
                0.0,
                v["snow_funnel"],
                0.0,
                0.0,
            ],
        }
    return {"id": prop.id, "name": prop.name, "kind": "peratomtype", "values": [prop.types[t] for t in TYPES]}


def _templates(spec: RunSpec, seeds: tuple[int, int, int]) -> list[dict]:
    """Particle templates of the grains, each with its own prime seed (distinct from the other two)."""
    used = {seeds[1], seeds[2]}
    seed, out = seeds[0], []
    for i, g in enumerate(grains(spec)):
        if i:
            seed = next_prime(seed)
            while seed in used:
                seed = next_prime(seed)
        used.add(seed)
        t = {"id": f"pts{i + 1}", "seed": seed, "density": spec.material["density"], "fraction": g.fraction}
        if isinstance(g, Clump):
            t.update(kind="multisphere", spheres=[list(sp) for sp in g.spheres])
        else:
            t.update(kind="sphere", radius=g.radius)
        out.append(t)
    return out


# the contact law before effects; grain-wall contacts keep it (an effect changes the grain-grain law alone)
BASE_LAW = {"normal_model": "hertz", "cohesion_model": "sjkr", "limit_force": True}


def realised_table(table: dict, meaning: str, contact: dict) -> dict:
    """The property table with every restitution turned into the coefficientRestitution LIGGGHTS is given
    for the study's `meaning` of restitution (physics.deck_restitution): with 'realised', the input that
    makes a Hertz collision with limitForce show the study's value. Grain-wall contacts are Hertz with
    limitForce on; the grain-grain law is `contact` (after the effects)."""
    if meaning == physics.DEFAULT_RESTITUTION_MEANING:
        return table
    if contact["normal_model"] != "hertz":
        raise UserError(
            f"[contact] restitution = {meaning!r} inverts the Hertz law, but an effect sets the normal model "
            f'{contact["normal_model"]!r}; switch the effect off or use "liggghts_input"'
        )
    out = dict(table)
    for p in PAIRS:
        key = f"restitution.{p}"
        lf = contact["limit_force"] if p == "snow_snow" else BASE_LAW["limit_force"]
        try:
            out[key] = physics.deck_restitution(table[key], meaning, lf)
        except ValueError as err:
            raise UserError(
                f'[contact] restitution = "realised", {key} after the effects: {err}; raise it or switch the '
                "effect off"
            ) from None
    return out


def deck_context(spec: RunSpec, run_key: str) -> dict:
    """The numbers the Jinja deck needs, in LIGGGHTS' per-type-pair layout (3 types). Effects enter
    through their named changes; time step and step counts are the spec's own (make_spec)."""
    m, a, sim = spec.material, spec.apparatus, spec.sim
    R = m["radius"]
    d = 2 * R
    table = base_table(spec.values, m)
    contact = dict(BASE_LAW)
    extra = []
    for _, ch in effect_changes(spec):
        table = apply_table(table, ch)
        contact.update(ch.contact)
        extra += [_extra(p) for p in ch.extra_properties]
    table = realised_table(table, m.get("restitution_meaning", physics.DEFAULT_RESTITUTION_MEANING), contact)
    r_plat = a["platform_diameter"] / 2
    r_top = a["funnel_top_diameter"] / 2
    outlet_z = a["outlet_height"]
    fill = fill_region(spec)
    half = max(r_plat, r_top) + 3 * d
    mass = m["density"] * math.pi * d**3 / 6
    seeds = seed_triplet(spec.seed)
    templates = _templates(spec, seeds)
    return {
        # the deck's comment line takes ASCII letters, digits and _-. only (str.isalnum accepts é)
        "study_name": "".join(
            c if c.isascii() and c.isalnum() or c in "_-." else "_" for c in spec.study_name
        )
        or "study",
        "run_key": run_key,
        "box": {
            "xlo": -half,
            "xhi": half,
            "ylo": -half,
            "yhi": half,
            "zlo": -(a["platform_thickness"] + 2 * d),
            "zhi": fill["zhi"] + 2 * d,
        },
        "skin": sim.get("skin_diameters", REFERENCE_SKIN) * d,
        "wall_segments": sim.get("wall_segments", REFERENCE_SEGMENTS),
        "E": [m["E_snow"], m["E_membrane"], m["E_funnel"]],
        "nu": [m["nu_snow"], m["nu_membrane"], m["nu_funnel"]],
        "restitution": _pair_list(table, "restitution", 0.5),
        "friction": _pair_list(table, "friction", 0.5),
        "rolling": _pair_list(table, "rolling", 0.0),
        "cohesion": _pair_list(table, "cohesion", 0.0),
        "extra_properties": extra,
        "normal_model": contact["normal_model"],
        "cohesion_model": contact["cohesion_model"],
        "rolling_model": "epsd2",
        "limit_force": contact["limit_force"],
        # grain-wall contacts; an effect may change the grain-grain law alone
        "wall": dict(BASE_LAW),
        "dt": sim["dt"],
        "check_every": max(1, sim["chunk_steps"] // 2),
        "dt_fraction_max": sim["dt_fraction_max"],
        "platform_stl": "platform.stl",
        "funnel_stl": "funnel.stl",
        "outlet_z": outlet_z,
        "particle_templates": templates,
        "distribution_seed": seeds[1],
        "insertion_seed": seeds[2],
        "multisphere": any(t["kind"] == "multisphere" for t in templates),
        "model_keywords": [],
        "radius": R,
        "fill": fill,
        "n_grains": sim["n_grains"],
        "platform_radius": r_plat,
        "thermo_every": max(1, sim["chunk_steps"] // 5),
        "fill_steps": sim["fill_steps"],
        "chunk_steps": sim["chunk_steps"],
        "max_steps": sim["max_steps"],
        "min_steps": sim["min_steps"],
        "ke_per_grain_tol": 0.5 * mass * sim["stop_mean_speed"] ** 2,
        "vmax_tol": sim["stop_max_speed"],
    }
