"""Study file validation (one-line UserErrors naming the field and the fix), derived numbers, presets,
init."""

from __future__ import annotations

import math

import pytest
from click.testing import CliRunner
from helpers import set_key

from calib.cli import main
from calib.errors import UserError
from calib.model import physics
from calib.model.presets import PRESETS, init_study, study_text
from calib.model.study import is_prime, load, next_prime, parse, parse_overrides, replicate_seed, seed_triplet


def _error(text: str) -> str:
    with pytest.raises(UserError) as info:
        parse(text, "study.toml")
    msg = str(info.value)
    assert "\n" not in msg, f"error is not one line: {msg!r}"
    assert msg.startswith("study.toml: "), msg
    return msg


def test_tiny_preset_is_valid(tiny_text):
    st = parse(tiny_text)
    assert st.name == "tiny"
    assert st.n_grains == 480


# ---- every bad input: one line, the field, the fix ------------------------------------------------

BAD = [
    # (description, edit, words the message must contain: the field and a hint of the fix)
    (
        "unknown key",
        lambda t: t.replace("porosity = 0.45", "porosity = 0.45\nporosty = 0.4"),
        ["[snow] porosty", "unknown key", "porosity"],
    ),
    (
        "unit suffix missing",
        lambda t: t.replace("grain_diameter_mm =", "grain_diameter ="),
        ["[snow] grain_diameter", "unknown key", "unit suffix"],
    ),
    (
        "unknown section",
        lambda t: t + "\n[simulaton]\nseed = 15485863\n",
        ["[simulaton]", "unknown section", "simulation"],
    ),
    ("wrong type", lambda t: set_key(t, "porosity", '"high"'), ["[snow] porosity", "must be a number"]),
    ("wrong type int", lambda t: set_key(t, "seed", "15485863.0"), ["[simulation] seed", "whole number"]),
    (
        "bool for number",
        lambda t: set_key(t, "poisson", "true", "snow"),
        ["[snow] poisson", "must be a number"],
    ),
    (
        "restitution above 1",
        lambda t: set_key(t, "high", "1.2", "parameters.X1"),
        ["[parameters.X1]", "high", "restitution", "(0, 1]"],
    ),
    (
        "restitution zero",
        lambda t: set_key(set_key(t, "low", "0.0", "parameters.X4"), "value", "0.0", "parameters.X4"),
        ["[parameters.X4]", "restitution", "(0, 1]"],
    ),
    (
        "negative friction",
        lambda t: set_key(t, "low", "-0.1", "parameters.X2"),
        ["[parameters.X2]", "low", "friction", "negative"],
    ),
    (
        "negative rolling",
        lambda t: set_key(t, "low", "-0.01", "parameters.X6"),
        ["[parameters.X6]", "low", "negative"],
    ),
    (
        "negative cohesion",
        lambda t: set_key(t, "low_J_m3", "-1.0", "parameters.X0"),
        ["[parameters.X0]", "low_J_m3", "negative"],
    ),
    (
        "low equals high",
        lambda t: set_key(t, "low", repr(parse(t).parameters["X2"].high), "parameters.X2"),
        ["[parameters.X2]", "low", "below high"],
    ),
    (
        "low above high",
        lambda t: set_key(t, "low_J_m3", "2e5", "parameters.X0"),
        ["[parameters.X0]", "low_J_m3", "below high_J_m3"],
    ),
    (
        "value outside range",
        lambda t: set_key(t, "value", "0.9", "parameters.X2"),
        ["[parameters.X2]", "value", "outside [low, high]"],
    ),
    (
        "missing parameter key",
        lambda t: t.replace("value_J_m3 = 100000.0\n", ""),
        ["[parameters.X0]", "missing value_J_m3"],
    ),
    (
        "unknown parameter",
        lambda t: t + "\n[parameters.X7]\nvalue = 1.0\nlow = 0.0\nhigh = 2.0\n",
        ["[parameters.X7]", "unknown parameter", "X0"],
    ),
    (
        "grains too large for the outlet",
        lambda t: set_key(t, "grain_diameter_mm", "1.5"),
        ["funnel_outlet_diameter_mm", "grain diameters wide", "at least 4"],
    ),
    (
        "time step fraction above 0.3",
        lambda t: set_key(t, "timestep_fraction", "0.35"),
        ["[simulation] timestep_fraction", "unstable", "0.3"],
    ),
    (
        "seed not prime",
        lambda t: set_key(t, "seed", "15485864"),
        ["[simulation] seed", "prime above 10000", "e.g. "],
    ),
    (
        "seed too small",
        lambda t: set_key(t, "seed", "9973"),
        ["[simulation] seed", "prime above 10000", "e.g. "],
    ),
    (
        "restitution of the funnel wall",
        lambda t: set_key(t, "restitution", "1.5", "funnel_wall"),
        ["[funnel_wall] restitution", "(0, 1]"],
    ),
    ("porosity", lambda t: set_key(t, "porosity", "1.0"), ["[snow] porosity", "(0, 1)"]),
    ("n_grains text", lambda t: set_key(t, "n_grains", '"many"'), ["[simulation] n_grains", '"auto"']),
    ("n_grains too few", lambda t: set_key(t, "n_grains", "3"), ["[simulation] n_grains", "at least 10"]),
    (
        "min time above max",
        lambda t: set_key(t, "min_time_s", "5.0"),
        ["[simulation] min_time_s", "max_time_s"],
    ),
    (
        "scaling convention",
        lambda t: set_key(t, "convention", '"froude2"'),
        ["[scaling] convention", "paper"],
    ),
    (
        "study name with a line break",
        lambda t: set_key(t, "name", '"x\\nshell rm -rf /"'),
        ["[study] name", "one line"],
    ),
    ("not TOML", lambda t: t.replace("[snow]", "[snow"), ["not valid TOML", "syntax"]),
    ("section missing", lambda t: t.replace("[target]", "[target_old]"), ["unknown section"]),
]


@pytest.mark.parametrize("desc,edit,words", BAD, ids=[b[0] for b in BAD])
def test_bad_input_gives_one_line_error(tiny_text, desc, edit, words):
    bad = edit(tiny_text)
    assert bad != tiny_text, "the edit did not change the study"
    msg = _error(bad)
    for w in words:
        assert w in msg, f"{desc}: {w!r} not in {msg!r}"


@pytest.mark.parametrize("seed", ["15485864", "9973", "10000", "2"])
def test_seed_fix_is_accepted(tiny_text, seed):
    """The seed the error suggests is itself one LIGGGHTS accepts."""
    msg = _error(set_key(tiny_text, "seed", seed))
    suggested = int(msg.rsplit("e.g. ", 1)[1])
    assert suggested > 10000 and is_prime(suggested)
    assert parse(set_key(tiny_text, "seed", str(suggested))).simulation["seed"] == suggested


def test_missing_section_names_it(tiny_text):
    start = tiny_text.index("[target]")
    end = tiny_text.index("# The paper's seven")
    msg = _error(tiny_text[:start] + tiny_text[end:])
    assert "[target]" in msg and "missing" in msg and "snowcal init" in msg


@pytest.mark.parametrize(
    "item,words",
    [
        ("X9=1", ["--set X9=1", "X0"]),
        ("X2", ["--set X2", "KEY=VALUE"]),
        ("X2=abc", ["--set X2=abc", "not a number"]),
        ("X2=nan", ["--set X2=nan", "finite"]),
        ("X1=1.5", ["--set X1", "(0, 1]"]),
        ("X2=-0.2", ["--set X2", "negative"]),
    ],
)
def test_bad_set(item, words):
    with pytest.raises(UserError) as info:
        parse_overrides([item])
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_good_set():
    assert parse_overrides(["X0=1.3e5", "X0_J_m3=1.2e5", " X2 =0.3"]) == {"X0": 1.2e5, "X2": 0.3}


# ---- CLI: exit code 2, one line on stderr, nothing written ---------------------------------------


def _write_bad(tmp_path, tiny_text):
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "study.toml").write_text(set_key(tiny_text, "timestep_fraction", "0.5"))
    return folder


@pytest.mark.parametrize("args", [["simulate"], ["check"], ["export"], ["simulate", "--set", "X2=-1"]])
def test_cli_bad_study_exit_2_and_nothing_written(tmp_path, tiny_text, args):
    folder = _write_bad(tmp_path, tiny_text) if args[-1] != "X2=-1" else tmp_path / "good"
    if args[-1] == "X2=-1":
        init_study(folder, "tiny")
    before = sorted(p.name for p in folder.iterdir())
    res = CliRunner().invoke(main, [args[0], "--study", str(folder)] + args[1:])
    assert res.exit_code == 2, res.output
    err = res.stderr if hasattr(res, "stderr") else res.output
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert ("timestep_fraction" in lines[0]) or ("--set X2" in lines[0])
    assert sorted(p.name for p in folder.iterdir()) == before
    assert not (folder / "runs").exists()


def test_cli_missing_study(tmp_path):
    res = CliRunner().invoke(main, ["check", "--study", str(tmp_path / "nowhere")])
    assert res.exit_code == 2
    assert "snowcal init" in res.output


def test_init_refuses_overwrite(tmp_path):
    folder = tmp_path / "s"
    r = CliRunner().invoke(main, ["init", str(folder), "--preset", "tiny"])
    assert r.exit_code == 0, r.output
    path = folder / "study.toml"
    path.write_text(path.read_text().replace('name = "s"', 'name = "mine"'))
    r = CliRunner().invoke(main, ["init", str(folder), "--preset", "small"])
    assert r.exit_code == 2
    assert "already exists" in r.output and "--force" in r.output
    assert 'name = "mine"' in path.read_text()
    r = CliRunner().invoke(main, ["init", str(folder), "--preset", "small", "--force"])
    assert r.exit_code == 0, r.output
    assert 'name = "s"' in path.read_text() and "(small preset)" in path.read_text()


def test_unknown_preset():
    with pytest.raises(UserError, match="unknown preset"):
        study_text("huge")


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_presets_load_and_validate(tmp_path, preset):
    path = init_study(tmp_path / preset, preset)
    st = load(path)
    assert st.name == preset
    assert st.n_grains >= 10
    assert 0 < st.simulation["timestep_fraction"] <= 0.3
    assert st.grain_diameter == pytest.approx(3.3e-3)
    assert is_prime(st.simulation["seed"]) and st.simulation["seed"] > 10000


def test_preset_sizes_ordered(tmp_path):
    n = {p: parse(study_text(p)).n_grains for p in PRESETS}
    assert n["tiny"] < n["small"] < n["paper"]
    assert 300 <= n["tiny"] <= 800  # seconds per pile in CI


# ---- derived numbers ---------------------------------------------------------------------------


def test_equivalent_density(tiny_text):
    st = parse(tiny_text)
    assert st.particle_density == pytest.approx(145 * 0.45 + 920 * 0.55)
    assert st.particle_density == pytest.approx(571.25, abs=1e-9)


def test_implied_porosity():
    assert physics.implied_porosity(145.0, 920.0) == pytest.approx(1 - 145 / 920)
    assert physics.implied_porosity(145.0, 920.0) == pytest.approx(0.8424, abs=1e-4)


def test_rayleigh_step(tiny_text):
    st = parse(tiny_text)
    R, rho, G, nu = 1.65e-3, 571.25, 10e6, 0.3
    expected = math.pi * R * math.sqrt(rho / G) / (0.1631 * nu + 0.8766)
    assert st.rayleigh_timestep == pytest.approx(expected, rel=1e-12)
    assert st.rayleigh_timestep == pytest.approx(4.233e-5, rel=1e-3)
    assert st.timestep == pytest.approx(0.2 * expected)


def test_n_grains_auto(tiny_text):
    st = parse(tiny_text)
    r = 7e-3 * 6 / 2
    cone = math.pi * r**2 * r * math.tan(math.radians(50)) / 3
    expected = math.ceil(cone * 0.6 / (math.pi * 3.3e-3**3 / 6) * 1.3)
    assert st.n_grains == expected == 480
    steeper = parse(set_key(tiny_text, "steepest_angle_deg", "60.0"))
    assert steeper.n_grains > st.n_grains
    fixed = parse(set_key(tiny_text, "n_grains", "123"))
    assert fixed.n_grains == 123


def test_si_conversion(tiny_text):
    st = parse(tiny_text)
    assert st.snow["shear_modulus"] == 10e6
    assert st.apparatus["platform_diameter"] == pytest.approx(7e-3)
    assert st.sim_length("platform_diameter") == pytest.approx(42e-3)
    assert st.simulation["stop_mean_speed"] == pytest.approx(5e-3)


def test_seeds():
    assert next_prime(10000) == 10007
    a, b, c = seed_triplet(15485863)
    assert a == 15485863 and a < b < c and all(is_prime(x) for x in (a, b, c))
    s1 = replicate_seed(15485863, 1)
    assert s1 > c and is_prime(s1)
    assert replicate_seed(15485863, 0) == 15485863
    # every replicate's three primes are disjoint from the others'
    used = [set(seed_triplet(replicate_seed(15485863, r))) for r in range(4)]
    assert len(set().union(*used)) == 12


def test_calibrated_values_take_precedence(tiny_text):
    st = parse(tiny_text + "\n[calibrated]\nX0_J_m3 = 1.1e5\nX2 = 0.35\n")
    assert st.values()["X0"] == 1.1e5 and st.values()["X2"] == 0.35
    assert st.values({"X2": 0.5})["X2"] == 0.5
    with pytest.raises(UserError, match=r"\[calibrated\] X1"):
        parse(tiny_text + "\n[calibrated]\nX1 = 0.0\n")


# --- [contact] restitution (#11) -------------------------------------------------------------------


def _realised(text: str) -> str:
    return text + '\n[contact]\nrestitution = "realised"\n'


def test_contact_restitution_defaults_to_liggghts_input(tiny_text):
    assert parse(tiny_text).contact == {"restitution": "liggghts_input"}
    assert parse(tiny_text + '\n[contact]\nrestitution = "liggghts_input"\n').contact["restitution"] == (
        "liggghts_input"
    )


def test_realised_below_the_floor_names_the_field(tiny_text):
    """The tiny preset's X1 range starts at 0.1: at or below the ~0.214 a limitForce
    collision can show."""
    msg = _error(_realised(tiny_text))
    assert "[parameters.X1] low" in msg and "realised" in msg
    assert f"{physics.limit_force_restitution_floor():.4f}" in msg


def test_realised_above_the_floor_is_accepted(tiny_text):
    text = _realised(tiny_text)
    for sec in ("parameters.X1", "parameters.X4"):
        text = set_key(text, "low", "0.22", section=sec)
    assert parse(text).contact["restitution"] == "realised"


def test_unknown_restitution_meaning(tiny_text):
    msg = _error(tiny_text + '\n[contact]\nrestitution = "edem"\n')
    assert "[contact] restitution" in msg and "realised" in msg
    assert "[contact] colour" in _error(tiny_text + '\n[contact]\ncolour = "red"\n')
