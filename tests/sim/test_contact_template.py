"""The contact law lives in templates/contact.j2; moving it there must not change one byte of the funnel deck.

tests/data/funnel_f3d2263/{tiny,small}.in are the funnel decks rendered at commit f3d2263 (before the
contact block moved out of funnel.in.j2). The whole deck was byte-identical when the block moved; this
test pins the lines the move touched (materials, pair style, wall model) so that other edits of the
deck (run structure, delete_atoms) do not break it.
"""

from __future__ import annotations

import re

import pytest
from helpers import DATA

from calib.model import presets
from calib.model.study import parse
from calib.sim.deck import render
from calib.sim.spec import deck_context, make_spec

_CONTACT = re.compile(
    r"^(fix m\d |fix \S+ all property/global |pair_style |pair_coeff |fix +\S+ all wall/gran )"
)


def _contact_lines(deck: str) -> list[str]:
    return [line for line in deck.splitlines() if _CONTACT.match(line)]


def _deck(preset: str, effect: str | None = None) -> str:
    from calib.model.effects import params_with

    st = parse(presets.study_text(preset, name=preset))
    effects = {effect: params_with(effect)} if effect else None
    return render("funnel.in.j2", deck_context(make_spec(st, effects=effects), "0123456789abcdef0123"))


@pytest.mark.parametrize(
    "preset,effect,n", [("tiny", None, 10), ("small", None, 10), ("tiny", "thornton_ning", 12)]
)
def test_contact_lines_identical_to_f3d2263(preset, effect, n):
    """n: m1..m6 (+ thornton_ning's two extra properties), pair_style, pair_coeff, mesh walls, plug."""
    name = f"{preset}_{effect}" if effect else preset
    lines = _contact_lines((DATA / "funnel_f3d2263" / f"{name}.in").read_text())
    assert len(lines) == n
    assert _contact_lines(_deck(preset, effect)) == lines


def test_contact_macros_render_same_law_for_other_type_counts():
    """The verification decks use 2 types: the macros write the same keywords with their own count."""
    from calib.sim.deck import environment

    tmpl = environment().from_string(
        '{% import "contact.j2" as c %}{{ c.materials(2, [1e7, 2e7], [0.3, 0.4], [0.5] * 4, [0.3] * 4, '
        '[0.1] * 4, [0.0] * 4, []) }}\n{{ c.pair("hertz", "sjkr", "epsd2", True, []) }}\n'
        'fix w all wall/gran {{ c.wall_model({"normal_model": "hertz", "cohesion_model": "sjkr"}, "epsd2") }}'
        ' primitive type 2 zplane 0.0{{ c.wall_limit({"limit_force": True}) }}'
    )
    text = tmpl.render()
    assert "coefficientRestitution peratomtypepair 2 0.5 0.5 0.5 0.5" in text
    assert (
        "pair_style      gran model hertz tangential history cohesion sjkr rolling_friction epsd2 "
        "limitForce on" in text
    )
    assert text.rstrip().endswith(
        "model hertz tangential history cohesion sjkr rolling_friction epsd2 "
        "primitive type 2 zplane 0.0 limitForce on"
    )
