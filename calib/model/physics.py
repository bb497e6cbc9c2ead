"""Contact and similarity physics for snow DEM in LIGGGHTS: pure functions, SI units.

Derivations are in docs/physics.md. Type pairs: ``snow-snow`` (equal spheres, R* = R/2)
and ``snow-wall`` (sphere on a flat wall, R* = R).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.special import beta as beta_fn

PAIRS = ("snow-snow", "snow-wall")

# k = c * (W E*^2 / R*)^(1/3) for every rule below (see docs/physics.md, "Cohesion").
#  pulloff: the largest net attraction of Hertz + SJKR equals the JKR pull-off force.
#  a0:      SJKR force on the JKR zero-load contact area pi*a0^2 equals the JKR pull-off force.
#  ac:      same on the JKR contact area at pull-off pi*ac^2, ac = a0 / 4^(1/3).
SJKR_RULES = {
    "pulloff": (9.0 / (4.0 * math.pi**2)) ** (1.0 / 3.0),
    "a0": 1.5 * (2.0 / (9.0 * math.pi)) ** (2.0 / 3.0),
    "ac": 1.5 * (2.0 / (9.0 * math.pi)) ** (2.0 / 3.0) * 4.0 ** (2.0 / 3.0),
}
DEFAULT_SJKR_RULE = "pulloff"


# --- material --------------------------------------------------------------------------------


def equivalent_density(rho_bulk: float, rho_ice: float, porosity: float) -> float:
    """The paper's volume-weighted particle density rho_bulk*phi + rho_ice*(1-phi)."""
    return rho_bulk * porosity + rho_ice * (1.0 - porosity)


def implied_porosity(rho_bulk: float, rho_ice: float) -> float:
    """Porosity implied by bulk and ice density, 1 - rho_bulk/rho_ice."""
    return 1.0 - rho_bulk / rho_ice


def youngs_modulus(G: float, nu: float) -> float:
    """Young's modulus of an isotropic solid from shear modulus and Poisson's ratio."""
    return 2.0 * G * (1.0 + nu)


def shear_modulus(E: float, nu: float) -> float:
    """Shear modulus from Young's modulus and Poisson's ratio."""
    return E / (2.0 * (1.0 + nu))


def effective_modulus(E1: float, nu1: float, E2: float, nu2: float) -> float:
    """Hertz effective modulus E* = 1/((1-nu1^2)/E1 + (1-nu2^2)/E2); E2 = inf for a rigid wall."""
    return 1.0 / ((1.0 - nu1**2) / E1 + (1.0 - nu2**2) / E2)


def effective_radius(R1: float, R2: float = math.inf) -> float:
    """Effective radius R* = R1 R2/(R1+R2); R2 = inf (default) is a flat wall, giving R1."""
    if math.isinf(R2):
        return float(R1)
    return R1 * R2 / (R1 + R2)


def pair_radius(R: float, pair: str) -> float:
    """R* for a snow grain of radius R: R/2 against an equal grain, R against a wall."""
    _check_pair(pair)
    return R / 2.0 if pair == "snow-snow" else float(R)


def rayleigh_timestep(radius: float, G: float, nu: float, rho: float) -> float:
    """Rayleigh time step pi R sqrt(rho/G) / (0.1631 nu + 0.8766)."""
    return math.pi * radius * math.sqrt(rho / G) / (0.1631 * nu + 0.8766)


def sphere_mass(d: float, rho: float) -> float:
    """Mass of a sphere of diameter d."""
    return rho * math.pi * d**3 / 6.0


# --- dimensionless groups ----------------------------------------------------------------------


def froude_number(v: float, g: float, L: float) -> float:
    """Froude number v^2 / (g L)."""
    return v**2 / (g * L)


def bond_number(F: float, m: float, g: float) -> float:
    """Cohesive Bond number: cohesive force over the grain's weight, F / (m g)."""
    return F / (m * g)


# --- JKR and SJKR ------------------------------------------------------------------------------


def work_of_adhesion(gamma1: float, gamma2: float | None = None, gamma12: float = 0.0) -> float:
    """JKR work of adhesion W = gamma1 + gamma2 - gamma12; like surfaces give 2 gamma."""
    if gamma2 is None:
        gamma2 = gamma1
    return gamma1 + gamma2 - gamma12


def jkr_pulloff_force(W: float, R_star: float) -> float:
    """JKR pull-off force 1.5 pi W R*."""
    return 1.5 * math.pi * W * R_star


def jkr_contact_radius0(W: float, R_star: float, E_star: float) -> float:
    """JKR contact radius at zero load, a0 = (9 pi W R*^2 / (2 E*))^(1/3)."""
    return (9.0 * math.pi * W * R_star**2 / (2.0 * E_star)) ** (1.0 / 3.0)


def hertz_force(delta: float, R_star: float, E_star: float) -> float:
    """Hertz elastic normal force 4/3 E* sqrt(R*) delta^1.5 (zero for delta <= 0)."""
    return 4.0 / 3.0 * E_star * math.sqrt(R_star) * max(delta, 0.0) ** 1.5


def sjkr_contact_area(delta: float, R1: float, R2: float = math.inf) -> float:
    """Contact area LIGGGHTS' `cohesion sjkr` uses: the lens-circle area of two overlapping spheres,
    or pi (R1^2 - r^2) against a wall (r = R1 - delta); about 2 pi R* delta for small delta."""
    if delta <= 0.0:
        return 0.0
    if math.isinf(R2):
        r = R1 - delta
        return math.pi * (R1**2 - r**2)
    r = R1 + R2 - delta
    return -math.pi / 4.0 * ((r - R1 - R2) * (r + R1 - R2) * (r - R1 + R2) * (r + R1 + R2)) / r**2


def sjkr_force(k: float, delta: float, R1: float, R2: float = math.inf) -> float:
    """Attractive SJKR force magnitude k * A(delta)."""
    return k * sjkr_contact_area(delta, R1, R2)


def sjkr_k_from_surface_energy(
    gamma: float, R_star: float, E_star: float, rule: str = DEFAULT_SJKR_RULE, W: float | None = None
) -> float:
    """SJKR cohesion energy density k (J/m3) equivalent to surface energy gamma (J/m2).

    k = c_rule (W E*^2 / R*)^(1/3) with W = 2 gamma (like surfaces) unless W is given;
    the default rule 'pulloff' makes the peak net Hertz+SJKR attraction equal 1.5 pi W R*.
    """
    W = 2.0 * gamma if W is None else W
    return _rule_constant(rule) * (W * E_star**2 / R_star) ** (1.0 / 3.0)


def surface_energy_from_sjkr_k(
    k: float, R_star: float, E_star: float, rule: str = DEFAULT_SJKR_RULE
) -> float:
    """Inverse of sjkr_k_from_surface_energy: the like-surface gamma = W/2 equivalent to k."""
    W = (k / _rule_constant(rule)) ** 3 * R_star / E_star**2
    return W / 2.0


def sjkr_peak_attraction(k: float, R_star: float, E_star: float) -> tuple[float, float]:
    """Peak of (SJKR - Hertz) force with A = 2 pi R* delta: returns (force, overlap at the peak).

    F_max = 2/3 pi^3 k^3 R*^2 / E*^2 at delta_m = pi^2 k^2 R* / E*^2.
    """
    delta_m = math.pi**2 * k**2 * R_star / E_star**2
    return 2.0 / 3.0 * math.pi**3 * k**3 * R_star**2 / E_star**2, delta_m


def sjkr_pair_table(
    gamma: float,
    R: float,
    E_snow: float,
    nu_snow: float,
    E_wall: float | None = None,
    nu_wall: float | None = None,
    rule: str = DEFAULT_SJKR_RULE,
) -> dict[str, float]:
    """k for both type pairs: snow-snow (R* = R/2) and snow-wall (R* = R, wall defaults to snow)."""
    E_wall = E_snow if E_wall is None else E_wall
    nu_wall = nu_snow if nu_wall is None else nu_wall
    E_ss = effective_modulus(E_snow, nu_snow, E_snow, nu_snow)
    E_sw = effective_modulus(E_snow, nu_snow, E_wall, nu_wall)
    return {
        "snow-snow": sjkr_k_from_surface_energy(gamma, pair_radius(R, "snow-snow"), E_ss, rule),
        "snow-wall": sjkr_k_from_surface_energy(gamma, pair_radius(R, "snow-wall"), E_sw, rule),
    }


def _rule_constant(rule: str) -> float:
    try:
        return SJKR_RULES[rule]
    except KeyError:
        raise ValueError(f"unknown SJKR rule {rule!r}; choose one of {sorted(SJKR_RULES)}") from None


# --- thornton_ning -----------------------------------------------------------------------------


def thornton_ning_surface_energy(gamma: float) -> float:
    """Value for LIGGGHTS' `surfaceEnergy` property: the work of adhesion W = 2 gamma."""
    return 2.0 * gamma


def thornton_ning_yield_stress(W: float, E_star: float, R_star: float, R: float, yield_ratio: float) -> float:
    """Yield stress as normal_model_thornton_ning.h computes it, a_y = yield_ratio * R:
    2 E* a_y / (pi R*) - sqrt(2 W E* / (pi a_y))."""
    a_y = yield_ratio * R
    return 2.0 * E_star * a_y / (math.pi * R_star) - math.sqrt(2.0 * W * E_star / (math.pi * a_y))


def thornton_ning_yield_ok(W: float, E_star: float, R_star: float, R: float, yield_ratio: float) -> bool:
    """True unless LIGGGHTS would abort with "Invalid yield stress" (it needs a stress > 0)."""
    return thornton_ning_yield_stress(W, E_star, R_star, R, yield_ratio) > 0.0


def thornton_ning_min_yield_ratio(W: float, E_star: float, R_star: float, R: float) -> float:
    """Smallest `coefficientYieldRatio` with a positive yield stress: (pi W R*^2 / (2 E* R^3))^(1/3)."""
    return (math.pi * W * R_star**2 / (2.0 * E_star * R**3)) ** (1.0 / 3.0)


# --- rolling friction --------------------------------------------------------------------------


def rolling_lever_ratio(pair: str) -> float:
    """Contact-to-centre distance over LIGGGHTS' lever arm R*: 2 snow-snow, 1 snow-wall."""
    _check_pair(pair)
    return 2.0 if pair == "snow-snow" else 1.0


def rolling_coefficient_to_liggghts(
    mu_r: float, convention_from: str = "edem", pair: str = "snow-snow"
) -> float:
    """Rolling-friction coefficient for LIGGGHTS `cdt`/`epsd2` (torque = mu_r R* F_n) from one
    defined with the contact-to-centre distance (EDEM-like, torque = mu_r R F_n)."""
    if convention_from == "liggghts":
        return mu_r
    if convention_from == "edem":
        return mu_r * rolling_lever_ratio(pair)
    raise ValueError(f"convention_from must be 'edem' or 'liggghts', not {convention_from!r}")


def rolling_coefficient_from_liggghts(mu_r: float, pair: str = "snow-snow") -> float:
    """EDEM-like (contact-to-centre) rolling coefficient equivalent to a LIGGGHTS one."""
    return mu_r / rolling_lever_ratio(pair)


# --- Hertz restitution with LIGGGHTS' limitForce ----------------------------------------------
#
# LIGGGHTS' `model hertz` damps with Tsuji's gamma_n (beta from the set e); with `limitForce on` (the
# funnel deck) the net normal force is clipped at 0, so the damping never pulls, and the restitution a
# collision shows is above the set one: a universal map of e alone (docs/physics.md, "Restitution").

RESTITUTION_MEANINGS = ("liggghts_input", "realised")
DEFAULT_RESTITUTION_MEANING = "liggghts_input"
# global_properties.cpp: "0.05 < coefficientRestitution <= 1 required" (LIGGGHTS-PUBLIC 3.8.0, tried)
LIGGGHTS_MIN_RESTITUTION = 0.05


def hertz_contact_time(m_star: float, R_star: float, E_star: float, v: float) -> float:
    """Elastic Hertz contact time 2 (d_max/v) * integral_0^1 (1 - x^2.5)^-1/2 dx = 2.9432 d_max / v."""
    k = 4.0 / 3.0 * E_star * math.sqrt(R_star)
    d_max = (5.0 * m_star * v**2 / (4.0 * k)) ** 0.4
    return 2.0 * d_max / v * 0.4 * beta_fn(0.4, 0.5)


def tsuji_beta(e: float) -> float:
    """LIGGGHTS' damping ratio beta = ln e / sqrt(ln^2 e + pi^2), in (-1, 0] for e in (0, 1]."""
    lne = math.log(e)
    return lne / math.sqrt(lne**2 + math.pi**2)


def liggghts_hertz_impact(
    e_set: float, m_star: float, R_star: float, E_star: float, v: float, limit_force: bool
) -> tuple[float, float]:
    """(restitution, contact time) of LIGGGHTS' `model hertz` as its source writes it, solved exactly:
    F = 4/3 E* sqrt(R* d) d - gamma_n d', gamma_n = -2 sqrt(5/6) beta sqrt(2 E* sqrt(R* d) m*),
    beta = ln e / sqrt(ln^2 e + pi^2); limitForce clips F at 0 (no pull from damping)."""
    return _hertz_impact_beta(tsuji_beta(e_set), m_star, R_star, E_star, v, limit_force)


def _hertz_impact_beta(
    b: float,
    m_star: float,
    R_star: float,
    E_star: float,
    v: float,
    limit_force: bool,
    method: str = "RK45",
    rtol: float = 1e-10,
    atol: float = 1e-18,
    steps: int = 5000,
) -> tuple[float, float]:
    c = -2.0 * math.sqrt(5.0 / 6.0) * b * math.sqrt(2.0 * E_star * math.sqrt(R_star) * m_star)
    kh = 4.0 / 3.0 * E_star * math.sqrt(R_star)

    def rhs(t, y):
        d, dv = y
        if d <= 0.0:
            return [dv, 0.0]
        F = kh * d**1.5 + c * d**0.25 * dv
        if limit_force:
            F = max(F, 0.0)
        return [dv, -F / m_star]

    def leave(t, y):
        return y[0] if t > 0 else 1.0

    leave.terminal, leave.direction = True, -1
    t_guess = 10.0 * hertz_contact_time(m_star, R_star, E_star, v)
    sol = solve_ivp(
        rhs,
        [0.0, t_guess],
        [0.0, v],
        events=leave,
        method=method,
        rtol=rtol,
        atol=atol,
        max_step=t_guess / steps,
    )
    return -float(sol.y_events[0][0][1]) / v, float(sol.t_events[0][0])


@functools.cache
def _realised_of_beta(b: float) -> float:
    # the map is universal: m* = R* = E* = v = 1 stand for every contact; DOP853 agrees with the
    # dimensional RK45 solution to 1e-8 at a fifth of its cost (the inverse calls it ~15 times)
    if b == 0.0:
        return 1.0
    return _hertz_impact_beta(b, 1.0, 1.0, 1.0, 1.0, True, "DOP853", 1e-11, 1e-14, 500)[0]


def limit_force_restitution(e_input: float) -> float:
    """Restitution a Hertz collision shows with limitForce on when LIGGGHTS is given `e_input` (any speed,
    mass, radius and modulus)."""
    if not 0.0 < e_input <= 1.0:
        raise ValueError(f"restitution must lie in (0, 1], got {e_input:g}")
    return _realised_of_beta(tsuji_beta(e_input))


@functools.cache
def limit_force_restitution_floor() -> float:
    """The least restitution a Hertz collision with limitForce on can show in LIGGGHTS: the one its
    smallest accepted input (LIGGGHTS_MIN_RESTITUTION, exclusive) gives, about 0.20. (The law's own limit,
    e_input -> 0, is 0.135.)"""
    return limit_force_restitution(LIGGGHTS_MIN_RESTITUTION)


@functools.cache
def liggghts_restitution_input(e_realised: float) -> float:
    """The LIGGGHTS coefficientRestitution that makes a Hertz collision with limitForce on show
    `e_realised`: the inverse of limit_force_restitution. ValueError at or below the floor (its input
    would be one LIGGGHTS refuses)."""
    if not 0.0 < e_realised <= 1.0:
        raise ValueError(f"restitution must lie in (0, 1], got {e_realised:g}")
    if e_realised == 1.0:
        return 1.0
    floor = limit_force_restitution_floor()
    if e_realised <= floor:
        raise ValueError(
            f"restitution {e_realised:g} is at or below {floor:.4f}, the least a Hertz collision with "
            f"limitForce shows for a LIGGGHTS input above {LIGGGHTS_MIN_RESTITUTION:g}"
        )
    lo = tsuji_beta(LIGGGHTS_MIN_RESTITUTION)
    b = brentq(lambda x: _realised_of_beta(x) - e_realised, lo, 0.0, xtol=1e-13, rtol=1e-13)
    return math.exp(b * math.pi / math.sqrt(1.0 - b * b))


def deck_restitution(e: float, meaning: str, limit_force: bool = True) -> float:
    """The coefficientRestitution to give LIGGGHTS for a study restitution `e` of `meaning`:
    'liggghts_input' passes e; 'realised' inverts the limitForce law (no change without limitForce)."""
    if meaning == "liggghts_input" or not limit_force:
        return e
    if meaning == "realised":
        return liggghts_restitution_input(e)
    raise ValueError(f"restitution meaning must be one of {RESTITUTION_MEANINGS}, not {meaning!r}")


# --- pile size ---------------------------------------------------------------------------------


def grains_needed(
    platform_diameter: float,
    grain_diameter: float,
    angle_deg: float,
    packing: float = 0.6,
    margin: float = 0.3,
) -> int:
    """Grains for a cone over the platform at the steepest expected angle, plus a margin."""
    r = platform_diameter / 2.0
    cone = math.pi * r**2 * (r * math.tan(math.radians(angle_deg))) / 3.0
    grain = math.pi * grain_diameter**3 / 6.0
    return math.ceil(cone * packing / grain * (1.0 + margin))


# --- particle scaling --------------------------------------------------------------------------

CONVENTIONS = ("paper", "bond", "froude")


@dataclass(frozen=True)
class ScalingReport:
    """What a scaling convention sets for the scaled DEM system, and the similarity it keeps."""

    convention: str
    factor: float
    d_real: float
    d_scaled: float
    length_real: float
    length_scaled: float
    time_factor: float
    velocity_factor: float
    rho: float
    g: float
    E_real: float
    E_scaled: float
    cohesion_kind: str  # "gamma" (J/m2) or "k" (J/m3, SJKR energy density)
    cohesion_real: float
    cohesion_scaled: float
    gamma_real: float  # surface energy equivalent (J/m2), for the Bond number
    gamma_scaled: float
    froude_real: float
    froude_scaled: float  # with the velocity the convention claims (v_real * velocity_factor)
    froude_scaled_actual: float  # with gravity-driven velocity in the scaled apparatus
    bond_real: float
    bond_scaled: float

    def as_dict(self) -> dict:
        """Plain dict (for JSON reports)."""
        return asdict(self)


def scale_system(
    d_real: float,
    factor: float,
    rho: float,
    g: float,
    gamma_or_k: float,
    E: float,
    apparatus_length: float,
    convention: str = "paper",
    cohesion: str = "gamma",
    nu: float = 0.3,
    velocity: float | None = None,
    rule: str = DEFAULT_SJKR_RULE,
) -> ScalingReport:
    """Scale grains and apparatus by `factor` (h) and report Fr and Bo, real vs scaled.

    paper:  L, T x h, rho, E, gamma unchanged, g kept at 9.81 (Fr / h, Bo / h^2).
    bond:   as paper but gamma x h^2 (k x h^(1/3) for SJKR) so Bo is kept.
    froude: L x h, T and v x sqrt(h), E x h, gamma x h^2 (k x h): Fr, Bo and overlap/R kept.
    `velocity` is the real characteristic speed (default sqrt(g L_real)); Bo uses snow-snow
    contacts, with k converted to gamma by `rule`.
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, not {convention!r}")
    if cohesion not in ("gamma", "k"):
        raise ValueError(f"cohesion must be 'gamma' or 'k', not {cohesion!r}")
    h = float(factor)
    d_s, L_s = d_real * h, apparatus_length * h
    t_f, v_f, E_f = (math.sqrt(h), math.sqrt(h), h) if convention == "froude" else (h, 1.0, 1.0)
    E_s = E * E_f

    def gamma_of(value: float, d: float, E_: float) -> float:
        if cohesion == "gamma":
            return value
        E_star = effective_modulus(E_, nu, E_, nu)
        return surface_energy_from_sjkr_k(value, d / 4.0, E_star, rule)

    gamma_r = gamma_of(gamma_or_k, d_real, E)
    gamma_s = gamma_r if convention == "paper" else gamma_r * h**2
    if cohesion == "gamma":
        coh_s = gamma_s
    else:
        coh_s = sjkr_k_from_surface_energy(gamma_s, d_s / 4.0, effective_modulus(E_s, nu, E_s, nu), rule)

    v_r = math.sqrt(g * apparatus_length) if velocity is None else velocity
    return ScalingReport(
        convention=convention,
        factor=h,
        d_real=d_real,
        d_scaled=d_s,
        length_real=apparatus_length,
        length_scaled=L_s,
        time_factor=t_f,
        velocity_factor=v_f,
        rho=rho,
        g=g,
        E_real=E,
        E_scaled=E_s,
        cohesion_kind=cohesion,
        cohesion_real=gamma_or_k,
        cohesion_scaled=coh_s,
        gamma_real=gamma_r,
        gamma_scaled=gamma_s,
        froude_real=froude_number(v_r, g, apparatus_length),
        froude_scaled=froude_number(v_r * v_f, g, L_s),
        froude_scaled_actual=froude_number(v_r * math.sqrt(h), g, L_s),
        bond_real=_grain_bond(gamma_r, d_real, rho, g),
        bond_scaled=_grain_bond(gamma_s, d_s, rho, g),
    )


def _grain_bond(gamma: float, d: float, rho: float, g: float) -> float:
    """Snow-snow JKR Bond number 1.5 pi (2 gamma) (d/4) / (m g)."""
    return bond_number(jkr_pulloff_force(2.0 * gamma, d / 4.0), sphere_mass(d, rho), g)


def _check_pair(pair: str) -> None:
    if pair not in PAIRS:
        raise ValueError(f"pair must be one of {PAIRS}, not {pair!r}")
