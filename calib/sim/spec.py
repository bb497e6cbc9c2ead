"""A RunSpec: every number that determines one LIGGGHTS pile, resolved from a study. Its hash keys the cache."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

from calib.model import physics
from calib.model.study import PARAM_KEYS, Study, replicate_seed, seed_triplet

SPEC_VERSION = 1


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
        payload = json.dumps({"spec": self.key_payload(), "build": build, "template": deck_digest},
                             sort_keys=True, default=float)
        return hashlib.sha256(payload.encode()).hexdigest()[:20]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "RunSpec":
        return cls(**d)


def make_spec(study: Study, overrides: dict | None = None, seed: int | None = None,
              replicate: int = 0, effects: dict | None = None,
              apparatus_overrides: dict | None = None, np_override: int | None = None,
              conditions: dict | None = None) -> RunSpec:
    """Resolve a study plus parameter overrides into a RunSpec (seed: base prime; replicate: offset)."""
    values = study.values(overrides)
    base = study.simulation["seed"] if seed is None else seed
    s = study.snow
    d = study.grain_diameter
    app = {k: study.sim_length(k) for k in study.apparatus}
    app.update(apparatus_overrides or {})
    sim = study.simulation
    dt = study.timestep
    material = {
        "density": study.particle_density,
        "radius": d / 2.0,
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
    simd = {
        "dt": dt,
        "dt_fraction_max": max(0.3, sim["timestep_fraction"] * 1.01),
        "n_grains": study.n_grains,
        "fill_steps": _steps(sim["fill_time_s"], dt),
        "chunk_steps": _steps(sim["check_interval_s"], dt),
        "min_steps": _steps(sim["min_time_s"], dt),
        "max_steps": _steps(sim["max_time_s"], dt),
        "stop_mean_speed": sim["stop_mean_speed"],
        "stop_max_speed": sim["stop_max_speed"],
        "clogged_fraction": sim["clogged_fraction"],
        "runoff_fraction": sim["runoff_fraction"],
    }
    return RunSpec(
        study_name=study.name,
        values={k: float(values[k]) for k in PARAM_KEYS},
        seed=replicate_seed(base, replicate),
        np=np_override or sim["mpi_processes"],
        material=material, apparatus=app, sim=simd,
        effects={**study.effects, **(effects or {})}, conditions=dict(conditions or {}), timeout_s=sim["timeout_s"],
    )


def _steps(t: float, dt: float) -> int:
    return max(1, int(math.ceil(t / dt)))


def deck_context(spec: RunSpec, run_key: str) -> dict:
    """The numbers the Jinja deck needs, in LIGGGHTS' per-type-pair layout (3 types)."""
    v, m, a, sim = spec.values, spec.material, spec.apparatus, spec.sim
    R = m["radius"]
    d = 2 * R

    def pairs(snow_snow, snow_mem, snow_fun, wall_wall):
        # types: 1 snow, 2 membrane, 3 funnel; wall-wall pairs never touch but must be set
        return [snow_snow, snow_mem, snow_fun,
                snow_mem, wall_wall, wall_wall,
                snow_fun, wall_wall, wall_wall]

    k = v["X0"]
    r_plat = a["platform_diameter"] / 2
    r_top = a["funnel_top_diameter"] / 2
    outlet_z = a["outlet_height"]
    funnel_top_z = outlet_z + a["funnel_height"]
    fill_r = r_top - 1.5 * d
    grain_vol = math.pi * d**3 / 6
    fill_h = max(3 * d, spec.sim["n_grains"] * grain_vol / (0.25 * math.pi * fill_r**2))
    fill_lo = funnel_top_z + d
    fill_hi = fill_lo + fill_h
    half = max(r_plat, r_top) + 3 * d
    mass = m["density"] * grain_vol
    seeds = seed_triplet(spec.seed)
    ctx = {
        "study_name": "".join(c if c.isalnum() or c in "_-." else "_" for c in spec.study_name) or "study",
        "run_key": run_key,
        "box": {"xlo": -half, "xhi": half, "ylo": -half, "yhi": half,
                "zlo": -(a["platform_thickness"] + 2 * d), "zhi": fill_hi + 2 * d},
        "skin": 0.5 * d,
        "E": [m["E_snow"], m["E_membrane"], m["E_funnel"]],
        "nu": [m["nu_snow"], m["nu_membrane"], m["nu_funnel"]],
        "restitution": pairs(v["X1"], v["X4"], m["restitution_funnel"], 0.5),
        "friction": pairs(v["X2"], v["X5"], m["friction_funnel"], 0.5),
        "rolling": pairs(v["X3"], v["X6"], m["rolling_funnel"], 0.0),
        "cohesion": pairs(k, k * m["membrane_cohesion_ratio"], 0.0, 0.0),
        "extra_properties": [],
        "normal_model": "hertz", "cohesion_model": "sjkr", "rolling_model": "epsd2",
        "limit_force": True,
        # grain-wall contacts; an effect may change the grain-grain law alone
        "wall": {"normal_model": "hertz", "cohesion_model": "sjkr", "limit_force": True},
        "dt": sim["dt"], "check_every": max(1, sim["chunk_steps"] // 2),
        "dt_fraction_max": sim["dt_fraction_max"],
        "platform_stl": "platform.stl", "funnel_stl": "funnel.stl",
        "outlet_z": outlet_z,
        "particle_templates": [{"kind": "sphere", "id": "pts1", "seed": seeds[0], "density": m["density"],
                                "radius": R, "fraction": 1.0}],
        "distribution_seed": seeds[1], "insertion_seed": seeds[2],
        "multisphere": False, "model_keywords": [],
        "radius": R,
        "fill": {"radius": fill_r, "zlo": fill_lo, "zhi": fill_hi},
        "n_grains": sim["n_grains"],
        "platform_radius": r_plat,
        "thermo_every": max(1, sim["chunk_steps"] // 5),
        "fill_steps": sim["fill_steps"], "chunk_steps": sim["chunk_steps"],
        "max_steps": sim["max_steps"], "min_steps": sim["min_steps"],
        "ke_per_grain_tol": 0.5 * mass * sim["stop_mean_speed"] ** 2,
        "vmax_tol": sim["stop_max_speed"],
    }
    for name, params in spec.effects.items():
        from calib.model.effects import get_effect

        get_effect(name).apply(ctx, params, spec)
    return ctx
