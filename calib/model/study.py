"""The study file (TOML): schema, validation with one-line errors, and the derived SI quantities."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import tomllib

from calib.errors import UserError
from calib.model import physics
from calib.model.effects import validate_params
from calib.model.seeds import (  # noqa: F401  (re-exported: study's public seed helpers)
    check_seed,
    is_prime,
    next_prime,
    primes_from,
    replicate_seed,
    seed_triplet,
)

# The paper's seven contact parameters. Key -> (name, unit suffix of value/low/high, description).
PARAMETERS: dict[str, tuple[str, str, str]] = {
    "X0": ("cohesion_snow_snow", "_J_m3", "SJKR cohesion energy density k of snow-snow contacts"),
    "X1": ("restitution_snow_snow", "", "coefficient of restitution, snow-snow"),
    "X2": ("friction_snow_snow", "", "static (sliding) friction coefficient, snow-snow"),
    "X3": ("rolling_snow_snow", "", "rolling friction coefficient (LIGGGHTS epsd2, R* lever), snow-snow"),
    "X4": ("restitution_snow_membrane", "", "coefficient of restitution, snow-membrane"),
    "X5": ("friction_snow_membrane", "", "static (sliding) friction coefficient, snow-membrane"),
    "X6": (
        "rolling_snow_membrane",
        "",
        "rolling friction coefficient (LIGGGHTS epsd2, R* lever), snow-membrane",
    ),
}
PARAM_KEYS = tuple(PARAMETERS)

_SECTIONS: dict[str, dict[str, type]] = {
    "study": {"name": str},
    "snow": {
        "bulk_density_kg_m3": float,
        "ice_density_kg_m3": float,
        "porosity": float,
        "grain_diameter_mm": float,
        "poisson": float,
        "shear_modulus_MPa": float,
    },
    "membrane": {
        "poisson": float,
        "youngs_modulus_MPa": float,
        "density_kg_m3": float,
        "cohesion_ratio": float,
    },
    "funnel_wall": {
        "poisson": float,
        "youngs_modulus_MPa": float,
        "restitution": float,
        "friction": float,
        "rolling_friction": float,
    },
    "scaling": {"factor": float, "convention": str},
    "apparatus": {
        "platform_diameter_mm": float,
        "platform_thickness_mm": float,
        "funnel_top_diameter_mm": float,
        "funnel_outlet_diameter_mm": float,
        "funnel_height_mm": float,
        "outlet_height_mm": float,
    },
    "simulation": {
        "timestep_fraction": float,
        "n_grains": object,
        "steepest_angle_deg": float,
        "seed": int,
        "mpi_processes": int,
        "timeout_s": float,
        "fill_time_s": float,
        "min_time_s": float,
        "max_time_s": float,
        "check_interval_s": float,
        "stop_mean_speed_mm_s": float,
        "stop_max_speed_mm_s": float,
        "clogged_fraction": float,
        "runoff_fraction": float,
    },
    "target": {"angle_deg": float, "sd_deg": float},
}
_CONVENTIONS = ("paper", "bond")
REFERENCE_WALL_SEGMENTS = 64  # sides of the platform and funnel polygons of every recorded run
# optional sections: key -> (type, default); absent keys take the default
_OPTIONAL: dict[str, dict[str, tuple[type, object]]] = {
    "contact": {"restitution": (str, physics.DEFAULT_RESTITUTION_MEANING)},
    # cost knobs (bench/pile_cost.md): the neighbour skin in grain diameters, which leaves the forces
    # alone, and the sides of the platform and funnel polygons (area kept, see calib.sim.geometry)
    "numerics": {"neighbor_skin_diameters": (float, 0.5), "wall_segments": (int, REFERENCE_WALL_SEGMENTS)},
    # the one parameter the recommended route (seek) pins to the target
    "seek": {"parameter": (str, "X0")},
}
# the parameters the angle rises with (cohesion and the frictions): the ones seek can pin
SEEKABLE = ("X0", "X2", "X3", "X5", "X6")
DT_FRACTION_LIMIT = 0.30
SKIN_LIMITS = (0.05, 1.0)
WALL_SEGMENT_LIMITS = (16, 256)  # fewer sides than 16 bend the walls by more than 2 % of their radius


@dataclass(frozen=True)
class Parameter:
    """One calibrated contact parameter with its value and screening range (SI)."""

    key: str
    value: float
    low: float
    high: float

    @property
    def name(self) -> str:
        return PARAMETERS[self.key][0]

    @property
    def unit(self) -> str:
        return "J/m3" if self.key == "X0" else "-"


@dataclass(frozen=True)
class Study:
    """A validated study; all quantities SI (m, kg, s, Pa, J/m3). `root` holds runs and results."""

    root: Path
    name: str
    snow: dict
    membrane: dict
    funnel_wall: dict
    scaling: dict
    apparatus: dict
    simulation: dict
    target: dict
    parameters: dict[str, Parameter]
    calibrated: dict[str, float] = field(default_factory=dict)
    effects: dict[str, dict] = field(default_factory=dict)
    source: str = ""
    # [contact] restitution: what X1, X4 and the funnel restitution mean (docs/parameters.md)
    contact: dict = field(default_factory=lambda: {"restitution": physics.DEFAULT_RESTITUTION_MEANING})
    numerics: dict = field(
        default_factory=lambda: {"neighbor_skin_diameters": 0.5, "wall_segments": REFERENCE_WALL_SEGMENTS}
    )
    seek: dict = field(default_factory=lambda: {"parameter": "X0"})

    # ---- derived quantities -------------------------------------------------------------
    @property
    def particle_density(self) -> float:
        s = self.snow
        return physics.equivalent_density(s["bulk_density"], s["ice_density"], s["porosity"])

    @property
    def grain_diameter(self) -> float:
        """Simulated (scaled) grain diameter, m."""
        return self.snow["grain_diameter"] * self.scaling["factor"]

    def sim_length(self, key: str) -> float:
        """An apparatus length of the simulated (scaled) device, m."""
        return self.apparatus[key] * self.scaling["factor"]

    @property
    def snow_youngs_modulus(self) -> float:
        return physics.youngs_modulus(self.snow["shear_modulus"], self.snow["poisson"])

    @property
    def rayleigh_timestep(self) -> float:
        s = self.snow
        return physics.rayleigh_timestep(
            self.grain_diameter / 2, s["shear_modulus"], s["poisson"], self.particle_density
        )

    @property
    def timestep(self) -> float:
        return self.simulation["timestep_fraction"] * self.rayleigh_timestep

    @property
    def n_grains(self) -> int:
        n = self.simulation["n_grains"]
        if n == "auto":
            return physics.grains_needed(
                self.sim_length("platform_diameter"),
                self.grain_diameter,
                self.simulation["steepest_angle_deg"],
            )
        return int(n)

    def values(self, overrides: dict[str, float] | None = None) -> dict[str, float]:
        """Parameter values: calibrated if present, else the study value; then overrides."""
        out = {k: self.calibrated.get(k, p.value) for k, p in self.parameters.items()}
        out.update(overrides or {})
        return out

    def with_values(self, **changes) -> Study:
        return dataclasses.replace(self, **changes)


# ---- loading and validation -------------------------------------------------------------------


def _fail(where: str, msg: str):
    raise UserError(f"{where}: {msg}")


def _typed(where: str, value, kind):
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(where, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            _fail(where, "must be finite")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(where, f"must be a whole number, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str):
            _fail(where, f"must be text, got {value!r}")
        return value
    return value


def _section(doc: dict, name: str, path: str) -> dict:
    raw = doc.get(name)
    if raw is None:
        _fail(f"{path}: [{name}]", "section is missing; `snowcal init` writes a complete study")
    if not isinstance(raw, dict):
        _fail(f"{path}: [{name}]", "must be a table")
    schema = _SECTIONS[name]
    out = {}
    for key, value in raw.items():
        if key not in schema:
            _fail(
                f"{path}: [{name}] {key}",
                f"unknown key (known: {', '.join(schema)}); check the spelling and the unit suffix",
            )
        out[key] = _typed(f"{path}: [{name}] {key}", value, schema[key])
    missing = [k for k in schema if k not in out]
    if missing:
        _fail(f"{path}: [{name}]", f"missing {', '.join(missing)}")
    return out


def _check(cond: bool, where: str, msg: str):
    if not cond:
        _fail(where, msg)


def _si(section: dict) -> dict:
    """Strip unit suffixes and convert to SI: _mm -> m, _MPa -> Pa, _mm_s -> m/s."""
    out = {}
    for key, value in section.items():
        if key.endswith("_mm_s"):
            out[key[:-5]] = value / 1000.0
        elif key.endswith("_mm"):
            out[key[:-3]] = value / 1000.0
        elif key.endswith("_MPa"):
            out[key[:-4]] = value * 1e6
        elif key.endswith("_kg_m3"):
            out[key[:-6]] = value
        else:  # _deg, _s and unitless keys are SI already
            out[key] = value
    return out


def _parameters(doc: dict, path: str) -> dict[str, Parameter]:
    raw = doc.get("parameters")
    _check(isinstance(raw, dict), f"{path}: [parameters]", "section is missing")
    out = {}
    for key in raw:
        _check(
            key in PARAMETERS,
            f"{path}: [parameters.{key}]",
            f"unknown parameter (known: {', '.join(PARAM_KEYS)})",
        )
    for key, (name, suffix, _) in PARAMETERS.items():
        where = f"{path}: [parameters.{key}]"
        table = raw.get(key)
        _check(
            isinstance(table, dict), where, f"missing ({name}); give value{suffix}, low{suffix}, high{suffix}"
        )
        allowed = {f"value{suffix}", f"low{suffix}", f"high{suffix}"}
        for k in table:
            _check(k in allowed, f"{where} {k}", f"unknown key (expected {', '.join(sorted(allowed))})")
        vals = {}
        for part in ("value", "low", "high"):
            k = f"{part}{suffix}"
            _check(k in table, where, f"missing {k}")
            vals[part] = _typed(f"{where} {k}", table[k], float)
        p = Parameter(key, vals["value"], vals["low"], vals["high"])
        _check(p.low < p.high, where, f"low{suffix} {p.low:g} must be below high{suffix} {p.high:g}")
        _check(p.low <= p.value <= p.high, where, f"value{suffix} {p.value:g} lies outside [low, high]")
        for part, v in vals.items():
            _check_physical(key, v, f"{where} {part}{suffix}")
        out[key] = p
    return out


def _check_physical(key: str, v: float, where: str):
    if key in ("X1", "X4"):
        _check(0.0 < v <= 1.0, where, f"restitution must lie in (0, 1], got {v:g}")
    elif key == "X0":
        _check(v >= 0.0, where, f"cohesion energy density cannot be negative, got {v:g} J/m3")
    else:
        _check(v >= 0.0, where, f"friction coefficients cannot be negative, got {v:g}")


def _validate(st: Study, path: str):
    s, m, f, a, sim = st.snow, st.membrane, st.funnel_wall, st.apparatus, st.simulation
    _check(
        st.name.isprintable(),
        f"{path}: [study] name",
        "must be one line of printable text (no line breaks, tabs or control characters)",
    )
    for name, val in (
        ("bulk_density_kg_m3", s["bulk_density"]),
        ("ice_density_kg_m3", s["ice_density"]),
        ("grain_diameter_mm", s["grain_diameter"]),
        ("shear_modulus_MPa", s["shear_modulus"]),
    ):
        _check(val > 0, f"{path}: [snow] {name}", "must be positive")
    _check(0 < s["porosity"] < 1, f"{path}: [snow] porosity", "must lie in (0, 1)")
    for sec, d in (("snow", s), ("membrane", m), ("funnel_wall", f)):
        _check(-1 < d["poisson"] < 0.5, f"{path}: [{sec}] poisson", "must lie in (-1, 0.5)")
    for sec, d in (("membrane", m), ("funnel_wall", f)):
        _check(d["youngs_modulus"] > 0, f"{path}: [{sec}] youngs_modulus_MPa", "must be positive")
    _check(m["density"] > 0, f"{path}: [membrane] density_kg_m3", "must be positive")
    _check(m["cohesion_ratio"] >= 0, f"{path}: [membrane] cohesion_ratio", "cannot be negative")
    _check(0 < f["restitution"] <= 1, f"{path}: [funnel_wall] restitution", "must lie in (0, 1]")
    _check(
        f["friction"] >= 0 and f["rolling_friction"] >= 0,
        f"{path}: [funnel_wall]",
        "friction coefficients cannot be negative",
    )
    _check(st.scaling["factor"] >= 1, f"{path}: [scaling] factor", "must be 1 or more (coarse-graining)")
    _check(
        st.scaling["convention"] in _CONVENTIONS,
        f"{path}: [scaling] convention",
        f"must be one of {', '.join(_CONVENTIONS)}",
    )
    for key, val in a.items():
        _check(val > 0, f"{path}: [apparatus] {key}_mm", "must be positive")
    d = st.grain_diameter
    _check(
        a["funnel_outlet_diameter"] < a["funnel_top_diameter"],
        f"{path}: [apparatus] funnel_outlet_diameter_mm",
        "must be smaller than funnel_top_diameter_mm",
    )
    ratio = a["funnel_outlet_diameter"] * st.scaling["factor"] / d
    _check(
        ratio >= 4.0,
        f"{path}: [apparatus] funnel_outlet_diameter_mm",
        f"outlet is only {ratio:.1f} simulated grain diameters wide; make it at least 4 (better 8) "
        "or lower [scaling] factor",
    )
    _check(
        a["platform_diameter"] * st.scaling["factor"] / d >= 5,
        f"{path}: [apparatus] platform_diameter_mm",
        "platform is narrower than 5 simulated grains; widen it or lower [scaling] factor",
    )
    frac = sim["timestep_fraction"]
    _check(
        0 < frac <= DT_FRACTION_LIMIT,
        f"{path}: [simulation] timestep_fraction",
        f"{frac:g} of the Rayleigh step is unstable; use 0.1-0.2 (at most {DT_FRACTION_LIMIT})",
    )
    _validate_numerics(st, path)
    _check(
        st.seek["parameter"] in SEEKABLE,
        f"{path}: [seek] parameter",
        f"must be one of {', '.join(SEEKABLE)}, a parameter the angle rises with",
    )
    n = sim["n_grains"]
    _check(
        n == "auto" or (isinstance(n, int) and not isinstance(n, bool) and n >= 10),
        f"{path}: [simulation] n_grains",
        'must be "auto" or a whole number of at least 10',
    )
    _check(
        0 < sim["steepest_angle_deg"] < 90, f"{path}: [simulation] steepest_angle_deg", "must lie in (0, 90)"
    )
    check_seed(sim["seed"], f"{path}: [simulation] seed")
    _check(1 <= sim["mpi_processes"] <= 64, f"{path}: [simulation] mpi_processes", "must lie in 1..64")
    for key in (
        "timeout_s",
        "fill_time_s",
        "min_time_s",
        "max_time_s",
        "check_interval_s",
        "stop_mean_speed",
        "stop_max_speed",
    ):
        _check(sim[key] > 0, f"{path}: [simulation] {key}", "must be positive")
    _check(
        sim["min_time_s"] < sim["max_time_s"], f"{path}: [simulation] min_time_s", "must be below max_time_s"
    )
    for key in ("clogged_fraction", "runoff_fraction"):
        _check(0 < sim[key] < 1, f"{path}: [simulation] {key}", "must lie in (0, 1)")
    _check(0 < st.target["angle_deg"] < 90, f"{path}: [target] angle_deg", "must lie in (0, 90)")
    _check(st.target["sd_deg"] > 0, f"{path}: [target] sd_deg", "must be positive")


def _effects(raw: dict, path: str) -> dict[str, dict]:
    """[effects.NAME] tables: extra physics switched on, each with its parameters (see `snowcal effects`)."""
    out = {}
    _check(isinstance(raw, dict), f"{path}: [effects]", "must hold one table per effect, [effects.NAME]")
    for name, params in raw.items():
        _check(isinstance(params, dict), f"{path}: [effects.{name}]", "must be a table of parameter = value")
        try:
            out[name] = validate_params(name, params)
        except UserError as err:
            raise UserError(f"{path}: [effects.{name}]: {err}") from None
    return out


def parse(text: str, path: str = "study.toml", root: Path | None = None) -> Study:
    """Parse and validate study TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise UserError(f"{path}: not valid TOML ({err}); fix the syntax at that line") from None
    known = set(_SECTIONS) | set(_OPTIONAL) | {"parameters", "calibrated", "effects"}
    for key in doc:
        _check(key in known, f"{path}: [{key}]", f"unknown section (known: {', '.join(sorted(known))})")
    sections = {name: _section(doc, name, path) for name in _SECTIONS}
    calibrated = {}
    for key, value in (doc.get("calibrated") or {}).items():
        base = key.removesuffix("_J_m3")
        _check(
            base in PARAMETERS,
            f"{path}: [calibrated] {key}",
            f"unknown parameter (known: {', '.join(PARAM_KEYS)})",
        )
        calibrated[base] = _typed(f"{path}: [calibrated] {key}", value, float)
        _check_physical(base, calibrated[base], f"{path}: [calibrated] {key}")
    effects = _effects(doc.get("effects") or {}, path)
    st = Study(
        root=Path(root) if root is not None else Path(path).resolve().parent,
        name=sections["study"]["name"],
        snow=_si(sections["snow"]),
        membrane=_si(sections["membrane"]),
        funnel_wall=_si(sections["funnel_wall"]),
        scaling=sections["scaling"],
        apparatus=_si(sections["apparatus"]),
        simulation=_si(sections["simulation"]),
        target=sections["target"],
        parameters=_parameters(doc, path),
        calibrated=calibrated,
        effects=effects,
        source=text,
        contact=_optional(doc, "contact", path),
        numerics=_optional(doc, "numerics", path),
        seek=_optional(doc, "seek", path),
    )
    _validate(st, path)
    _validate_restitution(st, path)
    return st


def _optional(doc: dict, name: str, path: str) -> dict:
    raw = doc.get(name, {})
    _check(isinstance(raw, dict), f"{path}: [{name}]", "must be a table")
    schema = _OPTIONAL[name]
    for key in raw:
        _check(key in schema, f"{path}: [{name}] {key}", f"unknown key (known: {', '.join(schema)})")
    return {k: _typed(f"{path}: [{name}] {k}", raw.get(k, d), t) for k, (t, d) in schema.items()}


def _validate_numerics(st: Study, path: str) -> None:
    """[numerics]: the cost knobs within their limits."""
    skin = st.numerics["neighbor_skin_diameters"]
    lo, hi = SKIN_LIMITS
    _check(lo <= skin <= hi, f"{path}: [numerics] neighbor_skin_diameters", f"must lie in {lo:g}..{hi:g}")
    sides = st.numerics["wall_segments"]
    lo, hi = WALL_SEGMENT_LIMITS
    _check(
        lo <= sides <= hi,
        f"{path}: [numerics] wall_segments",
        f"must lie in {lo}..{hi} (today's: {REFERENCE_WALL_SEGMENTS})",
    )


def _validate_restitution(st: Study, path: str):
    """[contact] restitution: a known meaning; with 'realised', every restitution (values, ranges,
    calibrated) above the least a Hertz collision with limitForce can show."""
    meaning = st.contact["restitution"]
    _check(
        meaning in physics.RESTITUTION_MEANINGS,
        f"{path}: [contact] restitution",
        f"must be one of {', '.join(repr(m) for m in physics.RESTITUTION_MEANINGS)}, not {meaning!r}",
    )
    if meaning != "realised":
        return
    fields = [
        (f"[parameters.{k}] {part}", getattr(st.parameters[k], part))
        for k in ("X1", "X4")
        for part in ("low", "value", "high")
    ]
    fields += [(f"[calibrated] {k}", v) for k, v in st.calibrated.items() if k in ("X1", "X4")]
    fields.append(("[funnel_wall] restitution", st.funnel_wall["restitution"]))
    for where, v in fields:
        check_realised_restitution(v, f"{path}: {where}")


def check_realised_restitution(e: float, where: str) -> None:
    """UserError naming `where` unless `e` is a restitution a Hertz collision with limitForce can show."""
    try:
        physics.liggghts_restitution_input(e)
    except ValueError:
        floor = physics.limit_force_restitution_floor()
        raise UserError(
            f"{where}: {e:g} is at or below {floor:.4f}, the least restitution a Hertz collision with "
            f"limitForce shows (LIGGGHTS refuses inputs <= {physics.LIGGGHTS_MIN_RESTITUTION:g}); with "
            f'[contact] restitution = "realised" raise it above {floor:.4f} (or use "liggghts_input")'
        ) from None


def runs_dir(study: Study) -> Path:
    """`<study>/runs`: one folder per pile, keyed by its inputs, shared by the route and the loop."""
    return study.root / "runs"


def load(path) -> Study:
    """Read and validate a study file; its folder is the study's root."""
    p = Path(path)
    if p.is_dir():
        p = p / "study.toml"
    if not p.is_file():
        raise UserError(f"{p}: study file not found; create one with `snowcal init DIR`")
    return parse(p.read_text(), str(p), p.resolve().parent)


def parse_overrides(items: tuple[str, ...] | list[str]) -> dict[str, float]:
    """`--set X2=0.3` options to {key: value}; cohesion may be given as X0=1.2e5 (J/m3)."""
    out = {}
    for item in items:
        key, sep, val = item.partition("=")
        key = key.strip().removesuffix("_J_m3")
        if not sep or key not in PARAMETERS:
            raise UserError(f"--set {item}: expected KEY=VALUE with KEY one of {', '.join(PARAM_KEYS)}")
        try:
            out[key] = float(val)
        except ValueError:
            raise UserError(f"--set {item}: {val!r} is not a number") from None
        if not math.isfinite(out[key]):
            raise UserError(f"--set {item}: value must be finite")
        _check_physical(key, out[key], f"--set {key}")
    return out


def parse_free(text: str | None, option: str = "--free") -> list[str]:
    """A comma-separated list of contact parameters ('X0,X2'; 'X0_J_m3' is X0) checked against X0..X6."""
    names = [t.strip().removesuffix("_J_m3") for t in (text or "").split(",") if t.strip()]
    for n in names:
        if n not in PARAMETERS:
            raise UserError(
                f"{option} {n}: not a contact parameter; use a comma-separated list of "
                f"{', '.join(PARAM_KEYS)}"
            )
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f"{option}: {', '.join(dup)} given twice; name each parameter once")
    return names
