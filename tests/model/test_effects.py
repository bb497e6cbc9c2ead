"""The effect catalogue: plugin contract, deck rendering, and (marked liggghts) real runs on `tiny`."""

from __future__ import annotations

import math
import shutil

import pytest

from calib.errors import UserError
from calib.model import effects as E
from calib.model.presets import init_study
from calib.model.study import load
from calib.sim.deck import render
from calib.sim.spec import deck_context, make_spec


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("eff")
    init_study(d / "st", "tiny")
    return load(d / "st")


@pytest.mark.parametrize("name", E.CATALOGUE)
def test_plugin_contract(name):
    m = E.get_effect(name)
    assert m.NAME == name and isinstance(m.EXPLANATION, str) and "\n" not in m.EXPLANATION
    assert m.STRENGTH in m.PARAMS and isinstance(m.NESTED, bool)
    for d, lo, hi, unit in m.PARAMS.values():
        assert lo <= d <= hi and isinstance(unit, str)
    _, lo, hi, _ = m.PARAMS[m.STRENGTH]
    assert lo <= m.PROBE <= hi


def test_unknown_effect_is_a_user_error():
    with pytest.raises(UserError, match="unknown"):
        E.get_effect("magic")
    with pytest.raises(UserError, match="outside"):
        E.parse_effect_option("sintering=9")


def ctx(study, name, strength, cond=None):
    spec = make_spec(study, effects={name: E.params_with(name, strength)}, conditions=cond or {})
    return spec, deck_context(spec, "k")


def test_sintering_scales_cohesion_with_temperature(study):
    base = deck_context(make_spec(study), "k")
    _, warm = ctx(study, "sintering", 0.05, {"temperature_c": -2.0})
    _, cold = ctx(study, "sintering", 0.05, {"temperature_c": -18.0})
    assert warm["cohesion"][0] == pytest.approx(base["cohesion"][0] * math.exp(0.05 * 8))
    assert cold["cohesion"][0] == pytest.approx(base["cohesion"][0] * math.exp(-0.05 * 8))
    _, ref = ctx(study, "sintering", 0.05, {"temperature_c": -10.0})
    assert ref["cohesion"] == base["cohesion"]


def test_polydisperse_keeps_mean_volume(study):
    from calib.model.effects.polydisperse import radii

    R = 1.0
    rs = radii(R, 0.3)
    assert sum(r**3 for r in rs) / 3 == pytest.approx(R**3)
    assert rs[0] < rs[1] < rs[2]
    _, c = ctx(study, "polydisperse", 0.3)
    assert len(c["particle_templates"]) == 3
    seeds = [t["seed"] for t in c["particle_templates"]] + [c["distribution_seed"], c["insertion_seed"]]
    assert len(set(seeds)) == len(seeds)
    assert sum(t["fraction"] for t in c["particle_templates"]) == pytest.approx(1.0)


def test_clumps_same_volume_and_aspect(study):
    from calib.model.effects.clumps import geometry, union_volume

    r, s = geometry(1.0, 1.5)
    assert union_volume(r, s) == pytest.approx(4 / 3 * math.pi, rel=1e-6)
    assert (s + 2 * r) / (2 * r) == pytest.approx(1.5)
    _, c = ctx(study, "clumps", 1.5)
    assert c["multisphere"] and c["particle_templates"][0]["kind"] == "multisphere"


def test_membrane_adhesion_sets_only_snow_membrane(study):
    base = deck_context(make_spec(study), "k")
    _, c = ctx(study, "membrane_adhesion", 2.5e5)
    assert c["cohesion"][1] == c["cohesion"][3] == 2.5e5
    assert c["cohesion"][0] == base["cohesion"][0]


def test_thornton_ning_context_and_yield_check(study):
    spec, c = ctx(study, "thornton_ning", 0.23)
    assert c["normal_model"] == "thornton_ning" and c["cohesion_model"] == "off"
    se = [p for p in c["extra_properties"] if p["name"] == "surfaceEnergy"][0]
    assert len(se["values"]) == 9 and se["values"][0] == pytest.approx(0.46)  # W = 2 gamma, 3x3 pairs
    assert c["wall"]["normal_model"] == "hertz"  # walls keep Hertz + SJKR
    bad = E.params_with("thornton_ning", 0.23, yield_ratio=0.02)
    with pytest.raises(UserError, match="yield"):
        E.get_effect("thornton_ning").check(bad, spec)


@pytest.mark.parametrize("name", E.CATALOGUE)
def test_every_effect_renders(study, name):
    m = E.get_effect(name)
    spec = make_spec(study, effects={name: E.params_with(name, m.PROBE)}, conditions={"temperature_c": -5.0})
    deck = render("funnel.in.j2", deck_context(spec, "k"))
    assert "pair_style" in deck


# ---- real runs --------------------------------------------------------------------------------

# thornton_ning as the pair style aborts this build at the first grain-STL contact, whatever the wall
# model (checked with Hertz walls, with and without rolling friction); a working build fails this test
# The Debian 3.8 build dies at the first grain-STL contact with a thornton_ning pair style, during the fill:
# seen as "Internal error (./src/tri_mesh_I.h:109)" and, with another seed, as a segfault in bin_atoms.
ENGINE_LIMIT = {
    "thornton_ning": (
        "Internal error (./src/tri_mesh_I.h:109)",
        "Segmentation fault (signal 11) in _ZN9LAMMPS_NS8Neighbor9bin_atomsEv",
    )
}


@pytest.mark.liggghts
@pytest.mark.parametrize("name", E.CATALOGUE)
def test_effect_runs_in_liggghts(study, name):
    if shutil.which("liggghts") is None:
        pytest.skip("LIGGGHTS not installed")
    from calib.sim.batch import run_batch

    m = E.get_effect(name)
    spec = make_spec(
        study,
        {"X0": 1.3e5},
        effects={name: E.params_with(name, m.PROBE)},
        conditions={"temperature_c": -5.0} if "temperature_c" in m.CONDITIONS else {},
    )
    r = run_batch([spec], study.root / "runs", jobs=1)[0]
    if name in ENGINE_LIMIT:
        assert r.status == "crashed" and any(m in r.reason for m in ENGINE_LIMIT[name]), (r.status, r.reason)
        assert r.steps == 0  # in the fill, before the first check
        return
    assert r.status == "ok", r.reason
    assert 0 < r.observables["mean_deg"] < 90


def test_sintering_declares_a_parameter_map_that_reproduces_its_changes(study):
    """sintering's base_map (X0 -> X0 exp(s (T - T_ref))) gives the same contact table as its changes, at
    every strength and temperature; effects that change grains or the contact law declare none."""
    from calib.validate.structural import parameter_derivative, structural_ok

    for s in (0.0, 0.02, 0.1, 0.3):
        for T in (-25.0, -10.0, -2.0):
            params = E.params_with("sintering", s, T_ref_C=-12.0)
            spec = make_spec(study, effects={"sintering": params}, conditions={"temperature_c": T})
            assert E.map_reproduces("sintering", params, spec)
    for name in ("polydisperse", "clumps", "thornton_ning", "membrane_adhesion"):
        assert E.get_effect(name).base_map is None
    # d X0 / d slope at the null = X0 (T - T_ref): proportional to (T - T_ref), so monotone in T
    temps = [-20.0, -14.0, -8.0, -3.0]
    d = []
    for T in temps:
        spec = make_spec(
            study, effects={"sintering": E.params_with("sintering", 0.0)}, conditions={"temperature_c": T}
        )
        assert structural_ok("sintering", spec)
        d.append(parameter_derivative("sintering", spec)["X0"])
    x0 = study.values()["X0"]
    assert d == pytest.approx([x0 * (T + 10.0) for T in temps], rel=1e-6)
    assert all(b > a for a, b in zip(d, d[1:]))


def test_a_map_does_not_stand_for_sintering_beside_an_effect_that_sets_the_membrane_pair(study):
    """With membrane_adhesion switched on, sintering's scaling of the membrane pair is no longer X0's."""
    from calib.validate.structural import structural_ok

    eff = {
        "membrane_adhesion": E.params_with("membrane_adhesion", 2.0e5),
        "sintering": E.params_with("sintering"),
    }
    spec = make_spec(study, effects=eff, conditions={"temperature_c": -3.0})
    assert not structural_ok("sintering", spec)
