"""Unit tests for calib.physics."""

import math

import pytest
from scipy.optimize import minimize_scalar

from calib.model import physics as ph

R = 1.65e-3  # 3.3 mm grain
E = ph.youngs_modulus(10e6, 0.3)
E_SS = ph.effective_modulus(E, 0.3, E, 0.3)


def test_density_and_porosity():
    assert ph.equivalent_density(145, 920, 0.45) == pytest.approx(571.25)
    assert ph.implied_porosity(145, 920) == pytest.approx(0.8424, abs=1e-4)


def test_moduli_and_radius():
    assert E == pytest.approx(26e6)
    assert ph.shear_modulus(E, 0.3) == pytest.approx(10e6)
    assert E_SS == pytest.approx(26e6 / (2 * 0.91))
    assert ph.effective_modulus(E, 0.3, math.inf, 0.3) == pytest.approx(E / 0.91)
    assert ph.effective_radius(2.0, 2.0) == 1.0
    assert ph.effective_radius(2.0) == 2.0
    assert ph.pair_radius(R, "snow-snow") == R / 2
    assert ph.pair_radius(R, "snow-wall") == R
    with pytest.raises(ValueError):
        ph.pair_radius(R, "wall-wall")


def test_rayleigh_timestep():
    dt = ph.rayleigh_timestep(R, 10e6, 0.3, 571.25)
    assert dt == pytest.approx(math.pi * R * math.sqrt(571.25 / 10e6) / 0.92553)
    assert 8e-6 / dt == pytest.approx(0.19, abs=0.01)  # the step used in the notes is ~20 %


def test_dimensionless_groups():
    assert ph.froude_number(2.0, 10.0, 0.4) == pytest.approx(1.0)
    assert ph.bond_number(1.0, 0.5, 2.0) == pytest.approx(1.0)


def test_sjkr_area_matches_geometry():
    d = 1e-5
    # two equal spheres: lens circle radius^2 = R d - d^2/4
    assert ph.sjkr_contact_area(d, R, R) == pytest.approx(math.pi * (R * d - d * d / 4))
    assert ph.sjkr_contact_area(d, R) == pytest.approx(math.pi * (2 * R * d - d * d))
    for R2 in (R, math.inf):
        rs = ph.effective_radius(R, R2)
        assert ph.sjkr_contact_area(1e-8, R, R2) == pytest.approx(2 * math.pi * rs * 1e-8, rel=1e-4)
    assert ph.sjkr_contact_area(-1e-6, R, R) == 0.0


@pytest.mark.parametrize("rule", sorted(ph.SJKR_RULES))
@pytest.mark.parametrize("R_star", [R / 2, R])
def test_sjkr_rule_roundtrip(rule, R_star):
    k = ph.sjkr_k_from_surface_energy(0.23, R_star, E_SS, rule)
    assert ph.surface_energy_from_sjkr_k(k, R_star, E_SS, rule) == pytest.approx(0.23)


def test_pulloff_rule_reproduces_notes_value():
    # notes: k ~ 3e5 matches the JKR pull-off force of gamma = 0.23 for 3.3 mm grains
    k = ph.sjkr_k_from_surface_energy(0.23, R / 2, E_SS)
    assert k == pytest.approx(2.96e5, rel=0.01)
    table = ph.sjkr_pair_table(0.23, R, E, 0.3)
    assert table["snow-snow"] == pytest.approx(k)
    assert table["snow-wall"] == pytest.approx(2.35e5, rel=0.01)


@pytest.mark.parametrize("R1,R2", [(R, R), (R, math.inf)])
def test_pulloff_rule_against_exact_liggghts_forces(R1, R2):
    """Peak of SJKR(exact LIGGGHTS area) - Hertz over the overlap equals 1.5 pi W R*."""
    rs = ph.effective_radius(R1, R2)
    k = ph.sjkr_k_from_surface_energy(0.23, rs, E_SS)
    net = lambda d: -(ph.sjkr_force(k, d, R1, R2) - ph.hertz_force(d, rs, E_SS))
    res = minimize_scalar(net, bounds=(0, 1e-4), method="bounded", options={"xatol": 1e-12})
    assert -res.fun == pytest.approx(ph.jkr_pulloff_force(0.46, rs), rel=1e-2)
    f_peak, d_peak = ph.sjkr_peak_attraction(k, rs, E_SS)
    assert f_peak == pytest.approx(ph.jkr_pulloff_force(0.46, rs))
    assert res.x == pytest.approx(d_peak, rel=1e-2)


def test_a0_rule_definition():
    rs = R / 2
    a0 = ph.jkr_contact_radius0(0.46, rs, E_SS)
    k = ph.sjkr_k_from_surface_energy(0.23, rs, E_SS, "a0")
    assert k * math.pi * a0**2 == pytest.approx(ph.jkr_pulloff_force(0.46, rs))
    with pytest.raises(ValueError):
        ph.sjkr_k_from_surface_energy(0.23, rs, E_SS, "nope")


def test_work_of_adhesion():
    assert ph.work_of_adhesion(0.23) == pytest.approx(0.46)
    assert ph.work_of_adhesion(0.2, 0.3, 0.1) == pytest.approx(0.4)
    assert ph.thornton_ning_surface_energy(0.23) == pytest.approx(0.46)


def test_thornton_ning_yield_condition_matches_notes():
    # notes: ratio 0.01 fails and 0.05 runs at W = 0.46, E = 26 MPa
    assert not ph.thornton_ning_yield_ok(0.46, E_SS, R / 2, R, 0.01)
    assert ph.thornton_ning_yield_ok(0.46, E_SS, R / 2, R, 0.05)
    r_min = ph.thornton_ning_min_yield_ratio(0.46, E_SS, R / 2, R)
    assert 0.01 < r_min < 0.05
    assert ph.thornton_ning_yield_stress(0.46, E_SS, R / 2, R, r_min) == pytest.approx(0, abs=1e-3)
    assert ph.thornton_ning_yield_ok(0.46, E_SS, R / 2, R, r_min * 1.001)
    assert not ph.thornton_ning_yield_ok(0.46, E_SS, R / 2, R, r_min * 0.999)


def test_rolling_conversion():
    assert ph.rolling_coefficient_to_liggghts(0.1, "edem", "snow-snow") == pytest.approx(0.2)
    assert ph.rolling_coefficient_to_liggghts(0.1, "edem", "snow-wall") == pytest.approx(0.1)
    assert ph.rolling_coefficient_to_liggghts(0.1, "liggghts", "snow-snow") == 0.1
    assert ph.rolling_coefficient_from_liggghts(0.2, "snow-snow") == pytest.approx(0.1)
    with pytest.raises(ValueError):
        ph.rolling_coefficient_to_liggghts(0.1, "pfc")


def test_grains_needed():
    r, d = 0.025, 3.3e-3
    cone = math.pi * r**2 * r * math.tan(math.radians(60)) / 3
    expect = cone * 0.6 / (math.pi * d**3 / 6) * 1.3
    assert ph.grains_needed(0.05, d, 60) == math.ceil(expect)
    assert ph.grains_needed(0.05, d, 60, margin=0.0) < ph.grains_needed(0.05, d, 60)
    assert ph.grains_needed(0.3, d, 45) > 100_000  # full six-fold apparatus: ~1e5 grains


def _scale(convention, **kw):
    return ph.scale_system(0.55e-3, 6, 571.25, 9.81, kw.pop("coh", 0.23), E, 0.1, convention, **kw)


def test_paper_scaling_breaks_froude_and_bond():
    rep = _scale("paper")
    assert rep.d_scaled == pytest.approx(3.3e-3)
    assert rep.length_scaled == pytest.approx(0.6)
    assert rep.E_scaled == E and rep.cohesion_scaled == 0.23
    assert rep.froude_scaled == pytest.approx(rep.froude_real / 6)
    assert rep.froude_scaled_actual == pytest.approx(rep.froude_real)
    assert rep.bond_scaled == pytest.approx(rep.bond_real / 36)
    f = 1.5 * math.pi * 0.46 * 0.55e-3 / 4
    assert rep.bond_real == pytest.approx(f / (ph.sphere_mass(0.55e-3, 571.25) * 9.81))


def test_bond_scaling_keeps_bond():
    rep = _scale("bond")
    assert rep.cohesion_scaled == pytest.approx(0.23 * 36)
    assert rep.bond_scaled == pytest.approx(rep.bond_real)
    rep_k = _scale("bond", cohesion="k", coh=3e5)
    assert rep_k.cohesion_scaled == pytest.approx(3e5 * 6 ** (1 / 3))
    assert rep_k.bond_scaled == pytest.approx(rep_k.bond_real)


def test_froude_scaling_keeps_both():
    rep = _scale("froude", velocity=1.3)
    assert rep.froude_scaled == pytest.approx(rep.froude_real)
    assert rep.bond_scaled == pytest.approx(rep.bond_real)
    assert rep.time_factor == pytest.approx(math.sqrt(6))
    assert rep.E_scaled == pytest.approx(6 * E)
    assert _scale("froude", cohesion="k", coh=3e5).cohesion_scaled == pytest.approx(1.8e6)
    assert set(rep.as_dict()) >= {"froude_real", "bond_scaled", "cohesion_scaled"}
    with pytest.raises(ValueError):
        _scale("weber")


# --- restitution with limitForce (#11) -----------------------------------------------------------


@pytest.mark.parametrize("e", [0.214, 0.22, 0.25, 0.3, 0.4, 0.5, 0.6, 0.75, 0.9, 0.99])
def test_restitution_input_realises_the_value_on_a_grid(e):
    """The inverse maps back to within 1e-6, by the universal map and by the dimensional solver of a real
    snow contact (RK45 in SI units: another integration of the same law)."""
    e_in = ph.liggghts_restitution_input(e)
    assert ph.LIGGGHTS_MIN_RESTITUTION < e_in < e
    assert abs(ph.limit_force_restitution(e_in) - e) < 1e-6
    got, _ = ph.liggghts_hertz_impact(e_in, 5.4e-6, 8.25e-4, 1.43e7, 0.5, limit_force=True)
    assert abs(got - e) < 1e-6


def test_limit_force_map_matches_the_measured_figures():
    """docs/verification.md finding 1 (LIGGGHTS): set 0.10/0.25/0.40 -> 0.253/0.361/0.472."""
    for e_set, e_real in ((0.1, 0.253), (0.25, 0.361), (0.4, 0.472)):
        assert ph.limit_force_restitution(e_set) == pytest.approx(e_real, abs=1e-3)


def test_restitution_floor_and_its_error():
    """LIGGGHTS refuses inputs <= 0.05, so no realised e at or below limit_force_restitution(0.05) ~ 0.214
    can be given; the law's own limit (input -> 0) is lower still (0.135)."""
    floor = ph.limit_force_restitution_floor()
    assert floor == ph.limit_force_restitution(ph.LIGGGHTS_MIN_RESTITUTION)
    assert 0.2 < floor < 0.22
    assert 0.135 < ph.limit_force_restitution(1e-6) < ph.limit_force_restitution(1e-3) < floor
    assert ph.limit_force_restitution(1e-3) == pytest.approx(0.153, abs=1e-3)
    assert ph.liggghts_restitution_input(floor + 1e-6) == pytest.approx(ph.LIGGGHTS_MIN_RESTITUTION, rel=1e-3)
    with pytest.raises(ValueError, match="below"):
        ph.liggghts_restitution_input(0.99 * floor)
    assert ph.liggghts_restitution_input(1.0) == 1.0


def test_deck_restitution_meanings():
    assert ph.deck_restitution(0.25, "liggghts_input") == 0.25
    assert ph.deck_restitution(0.25, "realised", limit_force=False) == 0.25
    assert ph.deck_restitution(0.25, "realised") == ph.liggghts_restitution_input(0.25)
    with pytest.raises(ValueError, match="meaning"):
        ph.deck_restitution(0.25, "edem")
