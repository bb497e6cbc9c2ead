"""The LIGGGHTS deck: only numbers and known keywords are rendered; study text cannot inject commands."""

from __future__ import annotations

import copy
import re

import jinja2
import pytest
from helpers import DATA, set_key

from calib.errors import UserError
from calib.model.study import parse
from calib.resources import data_dir
from calib.sim.spec import deck_context, make_spec
from calib.templating import DeckValueError, render
from calib.templating import integer as _int
from calib.templating import num as _num
from calib.templating import word as _word

EVIL = [
    "x\nshell rm -rf /",
    "x; shell rm -rf /",
    "${HOME}",
    "$(touch /tmp/pwned)",
    'a"b',
    "a'b",
    "a b",
    "shell",
    "x\r\nshell",
    "x\tshell",
    "#",
    "a&&b",
    "`id`",
]
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
_TEMPLATE = "\n".join((data_dir("templates") / name).read_text() for name in ("funnel.in.j2", "contact.j2"))


def _literal_tokens() -> set[str]:
    """Every token written literally in the template (outside {{ }} and {% %})."""
    text = re.sub(r"\{\{.*?\}\}|\{%.*?%\}|\{#.*?#\}", " ", _TEMPLATE, flags=re.S)
    return {t.strip('"') for t in text.split()}


# values that come from the context as words: models, file names, template ids
_CONTEXT_WORDS = {"hertz", "sjkr", "epsd2", "platform.stl", "funnel.stl", "pts1"}


@pytest.fixture
def ctx(tiny_text):
    st = parse(tiny_text)
    return deck_context(make_spec(st), "0123456789abcdef0123")


def test_every_rendered_token_is_a_number_or_known_word(ctx):
    deck = render("funnel.in.j2", ctx)
    known = _literal_tokens() | _CONTEXT_WORDS
    checked = 0
    for line in deck.splitlines():
        code = line.split("#", 1)[0] if not line.lstrip().startswith("print") else line
        for tok in code.split():
            tok = tok.strip('"')
            if not tok:
                continue
            checked += 1
            assert _NUMBER.match(tok) or tok in known, f"unexpected token {tok!r} in line {line!r}"
    assert checked > 300


def test_rendered_numbers_round_trip(ctx):
    deck = render("funnel.in.j2", ctx)
    m = re.search(r"^timestep\s+(\S+)$", deck, flags=re.M)
    assert float(m.group(1)) == ctx["dt"]  # repr: exact
    m = re.search(r"youngsModulus peratomtype (.*)$", deck, flags=re.M)
    assert [float(v) for v in m.group(1).split()] == ctx["E"]
    m = re.search(r"cohesionEnergyDensity peratomtypepair 3 (.*)$", deck, flags=re.M)
    vals = [float(v) for v in m.group(1).split()]
    assert vals == ctx["cohesion"] and len(vals) == 9 and vals[2] == 0.0
    assert f"particles_in_region {ctx['n_grains']} " in deck


def test_study_name_cannot_inject_a_command(tiny_text):
    """Through the study file a name with a line break is refused; any other text reaches the deck only as
    a sanitised word inside one comment line. The deck sanitiser is also checked on its own (defence in
    depth)."""
    from calib.errors import UserError

    base = parse(tiny_text)
    plain = render("funnel.in.j2", deck_context(make_spec(base.with_values(name="plain")), "k"))
    for evil in EVIL:
        toml_name = (
            evil.replace("\\", "\\\\")
            .replace('"', '\\"')
            .replace("\n", "\\n")
            .replace("\r", "\\r")
            .replace("\t", "\\t")
        )
        try:
            st = parse(set_key(tiny_text, "name", f'"{toml_name}"'))
            assert st.name == evil
        except UserError as err:
            assert "[study] name" in str(err) and any(c in evil for c in "\n\r\t"), err
            st = base
        for study in (st, base.with_values(name=evil)):  # the second bypasses validation
            deck = render("funnel.in.j2", deck_context(make_spec(study), "k"))
            lines = deck.split("\n")
            assert not any(ln.lstrip().startswith("shell") for ln in lines), evil
            study_lines = [ln for ln in lines if "Study:" in ln]
            assert len(study_lines) == 1 and study_lines[0].startswith("# Study: ")
            name_shown = study_lines[0].split()[2]
            assert re.fullmatch(r"[A-Za-z0-9_.\-]+", name_shown), name_shown
            assert "$" not in study_lines[0] and '"' not in study_lines[0] and "'" not in study_lines[0]
            # the deck equals the one with a harmless name, apart from that one comment line
            diff = [(a, b) for a, b in zip(plain.split("\n"), lines) if a != b]
            assert len(diff) <= 1 and len(plain.split("\n")) == len(lines)


WORD_FIELDS = [
    "study_name",
    "run_key",
    "normal_model",
    "cohesion_model",
    "rolling_model",
    "platform_stl",
    "funnel_stl",
]


@pytest.mark.parametrize("field", WORD_FIELDS)
@pytest.mark.parametrize("evil", [e for e in EVIL if re.search(r"[^A-Za-z0-9_.\-/]", e)])
def test_word_fields_refuse_injection(ctx, field, evil):
    bad = dict(ctx)
    bad[field] = evil
    with pytest.raises(DeckValueError):
        render("funnel.in.j2", bad)


@pytest.mark.parametrize("where", ["template_id", "model_keyword", "extra_property"])
def test_nested_word_fields_refuse_injection(ctx, where):
    bad = copy.deepcopy(ctx)
    if where == "template_id":
        bad["particle_templates"][0]["id"] = "pts1\nshell rm -rf /"
    elif where == "model_keyword":
        bad["model_keywords"] = ["surfaceClose\nshell rm -rf /"]
    else:
        bad["extra_properties"] = [{"id": "x1", "name": "k", "kind": "scalar\nshell ls", "values": [1.0]}]
    with pytest.raises(DeckValueError):
        render("funnel.in.j2", bad)


@pytest.mark.parametrize(
    "field,value",
    [
        ("dt", "1e-6\nshell rm -rf /"),
        ("dt", float("nan")),
        ("dt", float("inf")),
        ("dt", True),
        ("dt", None),
        ("skin", "0.001"),
        ("n_grains", 480.5),
        ("n_grains", "480"),
        ("fill_steps", True),
        ("E", ["1e6", 2, 3]),
        ("outlet_z", [0.02]),
    ],
)
def test_numeric_fields_refuse_non_numbers(ctx, field, value):
    bad = dict(ctx)
    bad[field] = value
    with pytest.raises(DeckValueError):
        render("funnel.in.j2", bad)


def test_filters():
    assert _num(1) == "1.0" and float(_num(0.1 + 0.2)) == 0.1 + 0.2
    assert _int(7) == "7"
    assert _word("hertz") == "hertz"
    for bad in ("1 2", "a\nb", "$x", ""):
        with pytest.raises(DeckValueError):
            _word(bad)


# A missing value never renders: either StrictUndefined raises, or (for a value piped through a typed filter)
# the filter refuses the Undefined object. The latter message does not name the variable (reported).
_MISSING = (jinja2.UndefinedError, DeckValueError)


@pytest.mark.parametrize(
    "missing",
    ["dt", "box", "fill", "n_grains", "particle_templates", "vmax_tol", "limit_force", "multisphere"],
)
def test_strict_undefined(ctx, missing):
    bad = dict(ctx)
    del bad[missing]
    with pytest.raises(_MISSING):
        render("funnel.in.j2", bad)


def test_strict_undefined_attribute(ctx):
    bad = copy.deepcopy(ctx)
    del bad["box"]["zhi"]
    with pytest.raises(_MISSING):
        render("funnel.in.j2", bad)


def test_strict_undefined_unfiltered(tmp_path):
    """The environment itself is strict: an unfiltered undefined name raises UndefinedError."""
    (tmp_path / "t.in.j2").write_text("run {{ steps }}\n{% if flag %}x{% endif %}\n")
    with pytest.raises(jinja2.UndefinedError, match="steps"):
        render("t.in.j2", {"flag": True}, template_dir=tmp_path)
    with pytest.raises(jinja2.UndefinedError, match="flag"):
        render("t.in.j2", {"steps": 3}, template_dir=tmp_path)


def test_deck_has_no_shell_or_python_commands(ctx):
    deck = render("funnel.in.j2", ctx)
    for ln in deck.splitlines():
        first = ln.split()[0] if ln.split() else ""
        assert first not in ("shell", "python", "include", "read_restart"), ln


# ---- contact history across the checks (#11 item 1), with real LIGGGHTS ---------------------------

OLD_DECK = "funnel_f3d2263.in.j2"  # tests/data: the deck before the fix (delete_atoms compress yes)


def _instrument(deck: str) -> str:
    """Count, at every check, the grains whose atom ID is not the one they had when the outlet opened:
    `fix store/state 0 id` keeps each grain's ID from then on (per-atom, it travels with the grain)."""
    probe = (
        "unfix           plug\n"
        "fix             idcheck all store/state 0 id\n"
        "variable        idmoved atom abs(f_idcheck-id)>0.5\n"
        "compute         nidmoved all reduce sum v_idmoved\n"
        "variable        nidm equal c_nidmoved\n"
        "thermo_style    custom step time atoms v_nplat v_nfun c_tke c_rke v_vmax c_nidmoved\n"
    )
    assert deck.count("unfix           plug\n") == 1 and deck.count('print           "SNOWCAL check ') == 1
    deck = deck.replace("unfix           plug\n", probe)
    return deck.replace(
        'print           "SNOWCAL check ',
        'print           "SNOWCAL idcheck changed=${nidm}"\nprint           "SNOWCAL check ',
    )


def _ids_changed(study, template_dir, template, folder) -> list[int]:
    """Run the tiny pile's deck (instrumented) to just past the first checks; grains renumbered per check."""
    from calib.sim import runner

    spec = make_spec(study, seed_rule="replicate")
    folder.mkdir()
    runner.write_geometry(spec, folder)
    (folder / "in.deck").write_text(
        _instrument(render(template, deck_context(spec, "idcheck"), template_dir=template_dir))
    )
    rc, _, timed_out = runner.execute(spec, folder, runner.liggghts_binary())
    screen = (folder / "screen.txt").read_text(errors="replace")
    changed = [int(float(m)) for m in re.findall(r"^SNOWCAL idcheck changed=(\S+)", screen, flags=re.M)]
    assert changed, screen[-2000:]
    return changed


@pytest.fixture(scope="module")
def short_tiny(tmp_path_factory):
    """The tiny study cut at 0.4 s simulated (fill 0.2 s, then 5 checks of 0.04 s): a few seconds."""
    from calib.model.presets import init_study
    from calib.model.study import load

    folder = tmp_path_factory.mktemp("hist") / "tiny"
    init_study(folder, "tiny")
    toml = folder / "study.toml"
    text = set_key(toml.read_text(), "max_time_s", "0.4")
    toml.write_text(set_key(text, "min_time_s", "0.36"))
    return load(folder)


@pytest.mark.liggghts
def test_atom_ids_survive_every_check(short_tiny, tmp_path):
    """The deck keeps every grain's ID (hence its contact history, keyed by partner ID) across checks."""
    changed = _ids_changed(short_tiny, None, "funnel.in.j2", tmp_path / "new")
    assert len(changed) >= 4 and all(c == 0 for c in changed), changed


@pytest.mark.liggghts
def test_the_old_deck_renumbers_ids_at_checks(short_tiny, tmp_path):
    """The same probe on the deck of f3d2263 (`delete_atoms` with compress yes) sees grains renumbered:
    the test above can fail, and did on that deck."""
    changed = _ids_changed(short_tiny, DATA, OLD_DECK, tmp_path / "old")
    assert max(changed) > 10, changed


# ---- [numerics] neighbor_skin_diameters: a cost knob whose absence renders today's deck --------------

_FAST = "\n[numerics]\nneighbor_skin_diameters = 0.2\n"


def _skin_line(deck: str) -> str:
    return re.search(r"^neighbor\s+.*$", deck, flags=re.M).group(0)


def test_absent_or_reference_skin_renders_the_reference_deck(tiny_text):
    """No [numerics] (every recorded run) and an explicit 0.5 give the same spec, key and 0.5 d skin."""
    spec = make_spec(parse(tiny_text))
    assert "skin_diameters" not in spec.sim
    same = make_spec(parse(tiny_text + "\n[numerics]\nneighbor_skin_diameters = 0.5\n"))
    assert same.key_payload() == spec.key_payload()
    d = 2 * spec.material["radius"]
    assert (
        _skin_line(render("funnel.in.j2", deck_context(spec, "K"))) == f"neighbor        {_num(0.5 * d)} bin"
    )


def test_skin_field_changes_the_neighbor_line_alone(tiny_text):
    """A skin of 0.2 d changes the `neighbor` line and nothing else of the deck, and so the run key."""
    base, fast = make_spec(parse(tiny_text)), make_spec(parse(tiny_text + _FAST))
    a = render("funnel.in.j2", deck_context(base, "K")).splitlines()
    b = render("funnel.in.j2", deck_context(fast, "K")).splitlines()
    diff = [(x, y) for x, y in zip(a, b, strict=True) if x != y]
    d = 2 * base.material["radius"]
    assert diff == [(f"neighbor        {_num(0.5 * d)} bin", f"neighbor        {_num(0.2 * d)} bin")]
    assert base.key("build", "digest") != fast.key("build", "digest")


@pytest.mark.parametrize("bad", ["0.01", "1.5", '"fast"', "-0.2"])
def test_skin_out_of_range_is_refused(tiny_text, bad):
    with pytest.raises(UserError, match=r"\[numerics\] neighbor_skin_diameters"):
        parse(tiny_text + f"\n[numerics]\nneighbor_skin_diameters = {bad}\n")


def test_unknown_numerics_key_is_refused(tiny_text):
    with pytest.raises(UserError, match=r"\[numerics\] skin: unknown key"):
        parse(tiny_text + "\n[numerics]\nskin = 0.2\n")


# ---- [numerics] wall_segments: coarser wall polygons, opt-in, absent = the recorded runs' 64-gons -------

_WALLS = "\n[numerics]\nwall_segments = 24\n"


def test_absent_or_reference_wall_segments_keep_the_recorded_key(tiny_text):
    """No [numerics] and an explicit 64 give the same spec and key, and the deck has no wall note."""
    spec = make_spec(parse(tiny_text))
    assert "wall_segments" not in spec.sim
    same = make_spec(parse(tiny_text + "\n[numerics]\nwall_segments = 64\n"))
    assert same.key_payload() == spec.key_payload()
    assert "wall_segments" not in render("funnel.in.j2", deck_context(spec, "K"))


def test_wall_segments_field_changes_the_key_and_says_so_in_the_deck(tiny_text):
    """24 sides: a new run key; the deck's commands are unchanged (the STLs carry the polygons) and a
    comment says what the field means."""
    base, walls = make_spec(parse(tiny_text)), make_spec(parse(tiny_text + _WALLS))
    assert walls.sim["wall_segments"] == 24
    assert base.key("build", "digest") != walls.key("build", "digest")
    a = render("funnel.in.j2", deck_context(base, "K")).splitlines()
    b = render("funnel.in.j2", deck_context(walls, "K")).splitlines()
    added = [ln for ln in b if ln not in a]
    assert all(ln.startswith("#") for ln in added) and [ln for ln in b if ln in a] == a
    assert re.search(r"wall_segments: platform and funnel are 24-sided polygons", "\n".join(added))


@pytest.mark.parametrize("bad", ["8", "300", "24.0", '"24"', "true"])
def test_wall_segments_out_of_range_or_not_whole_is_refused(tiny_text, bad):
    with pytest.raises(UserError, match=r"\[numerics\] wall_segments"):
        parse(tiny_text + f"\n[numerics]\nwall_segments = {bad}\n")
