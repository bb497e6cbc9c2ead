"""RunSpec and its cache key: it changes with everything that determines a pile, and only with that."""

from __future__ import annotations

import dataclasses
import json
import shutil

import pytest

from calib.sim import runner
from calib.resources import data_dir
from calib.sim.spec import RunSpec, deck_context, make_spec
from calib.model.study import PARAM_KEYS, parse, replicate_seed

BUILD, TEMPLATE = "liggghts-3.8.0+repack1-3-abcdef012345", "0123456789ab"


@pytest.fixture
def spec(tiny_text):
    return make_spec(parse(tiny_text))


def test_make_spec_values(tiny_text, spec):
    st = parse(tiny_text)
    assert spec.values == {k: st.parameters[k].value for k in PARAM_KEYS}
    assert spec.seed == 15485863 and spec.np == 1
    assert spec.sim["n_grains"] == 480
    assert spec.sim["dt"] == pytest.approx(st.timestep)
    assert spec.material["density"] == pytest.approx(571.25)
    assert spec.material["radius"] == pytest.approx(1.65e-3)
    assert spec.apparatus["platform_diameter"] == pytest.approx(0.042)
    assert spec.timeout_s == 600.0
    assert make_spec(st, {"X2": 0.5}).values["X2"] == 0.5
    assert make_spec(st, replicate=2).seed == replicate_seed(15485863, 2)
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
        "material": dataclasses.replace(spec, material={**spec.material, "E_snow": 27e6}).key(BUILD, TEMPLATE),
        "sim": dataclasses.replace(spec, sim={**spec.sim, "max_steps": spec.sim["max_steps"] + 1}).key(BUILD, TEMPLATE),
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
