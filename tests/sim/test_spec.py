"""RunSpec and its cache key: it changes with everything that determines a pile, and only with that."""

from __future__ import annotations

import dataclasses
import json
import shutil

import pytest
from helpers import set_key

from calib.errors import UserError
from calib.model import physics
from calib.model.seeds import design_seed, is_prime, seed_triplet
from calib.model.study import PARAM_KEYS, parse, replicate_seed
from calib.resources import data_dir
from calib.sim import runner
from calib.sim.spec import RunSpec, deck_context, make_spec

BUILD, TEMPLATE = "liggghts-3.8.0+repack1-3-abcdef012345", "0123456789ab"


@pytest.fixture
def spec(tiny_text):
    return make_spec(parse(tiny_text))


def test_make_spec_values(tiny_text, spec):
    st = parse(tiny_text)
    assert spec.values == {k: st.parameters[k].value for k in PARAM_KEYS}
    assert spec.seed == design_seed(15485863, spec.values, 0) and spec.np == 1
    assert spec.sim["n_grains"] == 480
    assert spec.sim["dt"] == pytest.approx(st.timestep)
    assert spec.material["density"] == pytest.approx(571.25)
    assert spec.material["radius"] == pytest.approx(1.65e-3)
    assert spec.apparatus["platform_diameter"] == pytest.approx(0.042)
    assert spec.timeout_s == 600.0
    assert make_spec(st, {"X2": 0.5}).values["X2"] == 0.5
    assert make_spec(st, replicate=2, seed_rule="replicate").seed == replicate_seed(15485863, 2)
    assert make_spec(st, seed_rule="replicate").seed == 15485863
    assert make_spec(st, np_override=2).np == 2


def test_round_trip(spec):
    back = RunSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert back == spec
    assert back.key(BUILD, TEMPLATE) == spec.key(BUILD, TEMPLATE)


@pytest.mark.parametrize("key", PARAM_KEYS)
def test_key_changes_with_each_parameter(tiny_text, spec, key):
    st = parse(tiny_text)
    p = st.parameters[key]
    other = make_spec(st, {key: (p.value + p.high) / 2})
    assert other.key(BUILD, TEMPLATE) != spec.key(BUILD, TEMPLATE)


def test_key_changes_with_seed_np_build_template(tiny_text, spec):
    st = parse(tiny_text)
    k = spec.key(BUILD, TEMPLATE)
    keys = {
        "seed": make_spec(st, seed=15485867).key(BUILD, TEMPLATE),
        "replicate": make_spec(st, replicate=1).key(BUILD, TEMPLATE),
        "np": make_spec(st, np_override=2).key(BUILD, TEMPLATE),
        "build": spec.key(BUILD + "x", TEMPLATE),
        "template": spec.key(BUILD, "0123456789ac"),
        "apparatus": make_spec(st, apparatus_overrides={"platform_diameter": 0.05}).key(BUILD, TEMPLATE),
        "effects": dataclasses.replace(spec, effects={"sintering": {"rate": 1.0}}).key(BUILD, TEMPLATE),
        "conditions": make_spec(st, conditions={"temperature_c": -10.0}).key(BUILD, TEMPLATE),
        "material": dataclasses.replace(spec, material={**spec.material, "E_snow": 27e6}).key(
            BUILD, TEMPLATE
        ),
        "sim": dataclasses.replace(spec, sim={**spec.sim, "max_steps": spec.sim["max_steps"] + 1}).key(
            BUILD, TEMPLATE
        ),
    }
    for what, other in keys.items():
        assert other != k, what
    assert len(set(keys.values())) == len(keys)


def test_key_ignores_timeout_and_name(spec):
    k = spec.key(BUILD, TEMPLATE)
    assert dataclasses.replace(spec, timeout_s=1.0).key(BUILD, TEMPLATE) == k
    assert dataclasses.replace(spec, study_name="renamed").key(BUILD, TEMPLATE) == k


def test_key_is_stable_and_exact(spec):
    """Same numbers -> same key, in a fresh object; a change in the 15th digit is a different run."""
    again = RunSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again.key(BUILD, TEMPLATE) == spec.key(BUILD, TEMPLATE)
    v = dict(spec.values)
    v["X2"] = v["X2"] * (1 + 1e-15)
    assert dataclasses.replace(spec, values=v).key(BUILD, TEMPLATE) != spec.key(BUILD, TEMPLATE)
    assert len(spec.key(BUILD, TEMPLATE)) == 20


def test_deck_digest_follows_commands_not_comments(tmp_path, monkeypatch, spec):
    """The cache key follows the rendered deck: a comment edit keeps every run, a command edit does not."""
    from calib.sim import deck as deckmod

    a = tmp_path / "a"
    shutil.copytree(data_dir("templates"), a)
    d0 = runner.deck_digest(spec)
    monkeypatch.setattr(runner, "render", lambda name, ctx: deckmod.render(name, ctx, template_dir=a))
    assert runner.deck_digest(spec) == d0
    t = a / "funnel.in.j2"
    t.write_text(t.read_text() + "\n# only a comment\n")
    assert runner.deck_digest(spec) == d0
    t.write_text(t.read_text() + "\nrun 1\n")
    assert runner.deck_digest(spec) != d0
    v = dict(spec.values, X2=spec.values["X2"] + 0.01)
    monkeypatch.undo()
    assert runner.deck_digest(dataclasses.replace(spec, values=v)) != d0


def test_liggghts_build_string():
    if shutil.which("liggghts") is None:
        pytest.skip("no LIGGGHTS")
    b = runner.liggghts_build()
    assert b.startswith("liggghts-3.8") and len(b.rsplit("-", 1)[1]) == 12


def test_deck_context_pairs_and_seeds(spec):
    ctx = deck_context(spec, "k")
    v = spec.values
    assert ctx["restitution"][0] == v["X1"] and ctx["restitution"][1] == v["X4"] == ctx["restitution"][3]
    assert ctx["friction"][0] == v["X2"] and ctx["friction"][1] == v["X5"]
    assert ctx["rolling"][0] == v["X3"] and ctx["rolling"][1] == v["X6"]
    assert ctx["cohesion"][0] == v["X0"]
    seeds = [ctx["particle_templates"][0]["seed"], ctx["distribution_seed"], ctx["insertion_seed"]]
    assert len(set(seeds)) == 3 and min(seeds) > 10000
    # the fill region sits inside the funnel top and above the outlet
    assert ctx["fill"]["radius"] < spec.apparatus["funnel_top_diameter"] / 2
    assert ctx["fill"]["zlo"] > spec.apparatus["outlet_height"] + spec.apparatus["funnel_height"]
    assert ctx["box"]["zhi"] > ctx["fill"]["zhi"]


# ---- seeds of the classic route (#11 item 3) ------------------------------------------------------


def test_every_ccd_run_gets_its_own_seed(tiny_text):
    """A CCD's runs (non-centre rows all replicate 0, centre rows 0, 1, 2) each get their own primes,
    reproducibly; runs of the replicate rule share seeds across parameter sets as before."""
    from calib.stats import design as D

    st = parse(tiny_text)
    factors = ["X0", "X2", "X3"]
    coded = D.central_composite(factors, n_centre=3)
    ranges = {f: (st.parameters[f].low, st.parameters[f].high) for f in factors}
    actual = D.to_actual(coded, ranges)
    keys = coded[factors].round(9).apply(tuple, axis=1)
    rep = keys.groupby(keys).cumcount().to_numpy()
    specs = [
        make_spec(st, {f: float(actual.iloc[i][f]) for f in factors}, replicate=int(rep[i]))
        for i in range(len(coded))
    ]
    triplets = [seed_triplet(s.seed) for s in specs]
    flat = [p for t in triplets for p in t]
    assert len(set(flat)) == len(flat) == 3 * len(specs)
    assert all(is_prime(p) and 10000 < p < 2**31 - 1 for p in flat)
    again = [
        make_spec(st, {f: float(actual.iloc[i][f]) for f in factors}, replicate=int(rep[i])).seed
        for i in range(len(coded))
    ]
    assert again == [s.seed for s in specs]
    shared = {make_spec(st, {"X2": x}, seed_rule="replicate").seed for x in (0.3, 0.5, 0.7)}
    assert shared == {15485863}


def test_design_seed_stays_in_range_for_a_large_base():
    s = design_seed(2_000_000_011, {"X0": 1.0}, 3)
    assert design_seed(15485867, {"X0": 1.0}) != design_seed(15485863, {"X0": 1.0})
    assert is_prime(s) and 10000 < s and seed_triplet(s)[2] < 2**31 - 1


# ---- one owner of the derived run settings (#11 item 2) -------------------------------------------


def _seconds(spec):
    sim = spec.sim
    return {k: sim[f"{k}_steps"] * sim["dt"] for k in ("fill", "chunk", "min", "max")}


@pytest.mark.parametrize(
    "effect", [None, "polydisperse", "clumps", "sintering", "membrane_adhesion", "thornton_ning"]
)
def test_fill_time_and_cap_in_seconds_are_the_same_for_every_effect(tiny_text, effect):
    """Every effect keeps the study's fill time, check interval, minimum time and step cap in seconds
    (to one step); the time step follows the smallest sphere the effect leaves."""
    from calib.model import effects as E

    st = parse(tiny_text)
    eff = {effect: E.params_with(effect, E.get_effect(effect).PROBE)} if effect else {}
    spec = make_spec(st, effects=eff, conditions={"temperature_c": -5.0})
    sim = st.simulation
    want = {
        "fill": sim["fill_time_s"],
        "chunk": sim["check_interval_s"],
        "min": sim["min_time_s"],
        "max": sim["max_time_s"],
    }
    for k, t in _seconds(spec).items():
        assert t == pytest.approx(want[k], abs=spec.sim["dt"] * 1.0001), (effect, k)
        assert t >= want[k]
    ratio = spec.sim["min_radius"] / spec.material["radius"]
    assert spec.sim["dt"] == pytest.approx(st.timestep * ratio)
    ctx = deck_context(spec, "k")
    assert ctx["dt"] == spec.sim["dt"] and ctx["fill_steps"] == spec.sim["fill_steps"]
    assert ctx["max_steps"] == spec.sim["max_steps"]
    if effect == "polydisperse":
        assert ratio < 0.8 and len(ctx["particle_templates"]) == 3
        seeds = [t["seed"] for t in ctx["particle_templates"]] + [
            ctx["distribution_seed"],
            ctx["insertion_seed"],
        ]
        assert len(set(seeds)) == 5


def test_condition_radius_goes_through_the_one_owner(tiny_text):
    """A smaller grain (condition) and an effect together: the step is set once, from the smallest sphere."""
    from calib.model import effects as E
    from calib.sim.conditions import spec_for

    st = parse(tiny_text)
    small = spec_for(
        st, {"particle_diameter_mm": 0.45}, effects={"polydisperse": E.params_with("polydisperse", 0.25)}
    )
    R = 0.45e-3 * st.scaling["factor"] / 2
    assert small.material["radius"] == pytest.approx(R)
    assert small.sim["dt"] == pytest.approx(st.timestep * small.sim["min_radius"] / (st.grain_diameter / 2))
    assert _seconds(small)["max"] == pytest.approx(st.simulation["max_time_s"], abs=small.sim["dt"] * 1.0001)


def test_settings_that_cannot_hold_are_refused(tiny_text):
    """A fill shorter than the fall onto the outlet, two effects that both replace the grains: one line."""
    from calib.errors import UserError
    from calib.model import effects as E

    st = parse(set_key(tiny_text, "fill_time_s", "0.05"))
    with pytest.raises(
        UserError, match=r"^\[simulation\] fill_time_s: 0.05 s is shorter .* raise fill_time_s"
    ):
        make_spec(st)
    st = parse(tiny_text)
    both = {"polydisperse": E.params_with("polydisperse", 0.25), "clumps": E.params_with("clumps", 1.5)}
    with pytest.raises(UserError, match="both replace the grains"):
        make_spec(st, effects=both)


def test_time_step_above_the_limit_is_refused(tiny_text):
    from calib.errors import UserError
    from calib.sim.spec import check_settings

    st = parse(tiny_text)
    spec = make_spec(st)
    bad = dataclasses.replace(spec, sim={**spec.sim, "dt": spec.sim["dt"] * 3})
    with pytest.raises(UserError, match=r"^\[simulation\] timestep_fraction: .* lower timestep_fraction"):
        check_settings(st, bad)


def test_a_condition_whose_fill_cannot_finish_is_refused(tiny_text):
    """A 20 mm platform needs 2.6x the grains: their fill column is too tall to fall in the tiny study's
    0.2 s."""
    from calib.errors import UserError
    from calib.sim.conditions import spec_for

    st = parse(tiny_text)
    assert spec_for(st, {"platform_diameter_mm": 9.0}).sim["n_grains"] > 480  # still fits
    with pytest.raises(UserError, match=r"^\[simulation\] fill_time_s: 0.2 s is shorter than the 0.39\d s"):
        spec_for(st, {"platform_diameter_mm": 20.0})


def test_cli_refuses_unfinishable_fill_with_exit_2(tmp_path):
    from click.testing import CliRunner

    from calib.cli import main
    from calib.model.presets import init_study

    init_study(tmp_path / "S", "tiny")
    toml = tmp_path / "S" / "study.toml"
    toml.write_text(set_key(toml.read_text(), "fill_time_s", "0.05"))
    res = CliRunner().invoke(main, ["simulate", "--study", str(tmp_path / "S")])
    assert res.exit_code == 2, res.output
    assert "[simulation] fill_time_s" in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "S" / "runs").exists() or not any((tmp_path / "S" / "runs").iterdir())


# --- [contact] restitution (#11) -------------------------------------------------------------------


def _realised_text(tiny_text: str) -> str:
    text = tiny_text + '\n[contact]\nrestitution = "realised"\n'
    for sec in ("parameters.X1", "parameters.X4"):
        text = set_key(text, "low", "0.22", section=sec)
    return text


def test_default_restitution_keeps_the_key_and_the_deck(tiny_text, spec):
    """Recorded runs keep their keys: the default, absent or written out, adds nothing to the spec."""
    explicit = make_spec(parse(tiny_text + '\n[contact]\nrestitution = "liggghts_input"\n'))
    assert "restitution_meaning" not in spec.material
    assert explicit.key(BUILD, TEMPLATE) == spec.key(BUILD, TEMPLATE)
    assert deck_context(explicit, "k") == deck_context(spec, "k")
    assert deck_context(spec, "k")["restitution"][:3] == [spec.values["X1"], spec.values["X4"], 0.3]


def test_realised_restitution_changes_key_and_deck_input(tiny_text, spec):
    st = parse(_realised_text(tiny_text))
    real = make_spec(st)
    assert real.values == spec.values
    assert real.key(BUILD, TEMPLATE) != spec.key(BUILD, TEMPLATE)
    e = deck_context(real, "k")["restitution"]
    want = [physics.liggghts_restitution_input(x) for x in (real.values["X1"], real.values["X4"], 0.3)]
    assert e[:3] == pytest.approx(want, rel=1e-12)
    assert e[3] == e[1] and e[6] == e[2]


def test_realised_override_below_the_floor_is_refused(tiny_text):
    st = parse(_realised_text(tiny_text))
    with pytest.raises(UserError, match="X4"):
        make_spec(st, {"X4": 0.12})
